#!/usr/bin/env python3
"""py-motmetrics on a MOTChallenge result file against a ground-truth file (IoU distance, 0.5).

Usage: track_motmetrics.py GT_TXT RESULT_TXT
Prints the metrics as JSON with py-motmetrics' key names, for comparison with traffic-track's
`metrics` module (which uses the same names through serde).
"""
import json
import sys

import motmetrics as mm

gt = mm.io.loadtxt(sys.argv[1], fmt="mot15-2D")
hyp = mm.io.loadtxt(sys.argv[2], fmt="mot15-2D")
acc = mm.utils.compare_to_groundtruth(gt, hyp, "iou", distth=0.5)
mh = mm.metrics.create()
names = [
    "num_frames", "idf1", "idp", "idr", "recall", "precision", "num_unique_objects",
    "mostly_tracked", "partially_tracked", "mostly_lost", "num_false_positives", "num_misses",
    "num_switches", "num_fragmentations", "mota", "motp", "num_transfer", "num_ascend",
    "num_migrate", "num_matches", "num_detections", "num_objects", "num_predictions",
    "idtp", "idfn", "idfp",
]
summary = mh.compute(acc, metrics=names, name="seq")
row = summary.loc["seq"]
print(json.dumps({k: (float(row[k]) if isinstance(row[k], float) else int(row[k])) for k in names}, indent=1))
