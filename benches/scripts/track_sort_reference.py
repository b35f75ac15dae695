#!/usr/bin/env python3
"""Reference SORT (Bewley et al. 2016) in numpy + scipy, for side-by-side checks and timing.

Written from the published algorithm (and the behaviour of the authors' sort.py, which the
MOTChallenge `sort_reference.txt` files were made with): a 7-state constant-velocity Kalman filter
on (cx, cy, area, aspect), IoU association solved with scipy's linear_sum_assignment, tracks
reported once they have `min_hits` consecutive hits (or during the first `min_hits` frames) and
dropped after `max_age` frames without a detection. The Kalman update uses the Joseph form, as
filterpy does, so numbers agree with the reference output to rounding.

Usage:
  track_sort_reference.py DET_TXT [--out RESULT_TXT] [--repeat N]
Prints frames, seconds and frames/s of the tracking loop (file parsing excluded) as JSON.
"""
import argparse
import json
import sys
import time

import numpy as np
from scipy.optimize import linear_sum_assignment

F = np.eye(7)
F[0, 4] = F[1, 5] = F[2, 6] = 1.0
H = np.zeros((4, 7))
H[0, 0] = H[1, 1] = H[2, 2] = H[3, 3] = 1.0
R = np.diag([1.0, 1.0, 10.0, 10.0])
Q = np.diag([1.0, 1.0, 1.0, 1.0, 0.01, 0.01, 1e-4])
P0 = np.diag([10.0, 10.0, 10.0, 10.0, 1e4, 1e4, 1e4])
I7 = np.eye(7)


def box_to_z(b):
    w = b[2] - b[0]
    h = b[3] - b[1]
    return np.array([b[0] + w / 2.0, b[1] + h / 2.0, w * h, w / float(h)])


def x_to_box(x):
    w = np.sqrt(x[2] * x[3])
    h = x[2] / w
    return np.array([x[0] - w / 2.0, x[1] - h / 2.0, x[0] + w / 2.0, x[1] + h / 2.0])


class Track:
    def __init__(self, box, tid):
        self.x = np.zeros(7)
        self.x[:4] = box_to_z(box)
        self.P = P0.copy()
        self.id = tid
        self.time_since_update = 0
        self.hit_streak = 0

    def predict(self):
        # Reference quirk: a velocity that would make the area non-positive is zeroed first.
        if self.x[6] + self.x[2] <= 0:
            self.x[6] = 0.0
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + Q
        if self.time_since_update > 0:
            self.hit_streak = 0
        self.time_since_update += 1
        return x_to_box(self.x)

    def update(self, box):
        self.time_since_update = 0
        self.hit_streak += 1
        y = box_to_z(box) - H @ self.x
        pht = self.P @ H.T
        s = H @ pht + R
        k = pht @ np.linalg.inv(s)
        self.x = self.x + k @ y
        ikh = I7 - k @ H
        self.P = ikh @ self.P @ ikh.T + k @ R @ k.T


def iou_matrix(dets, trks):
    d = dets[:, None, :]
    t = trks[None, :, :]
    w = np.maximum(0.0, np.minimum(d[..., 2], t[..., 2]) - np.maximum(d[..., 0], t[..., 0]))
    h = np.maximum(0.0, np.minimum(d[..., 3], t[..., 3]) - np.maximum(d[..., 1], t[..., 1]))
    inter = w * h
    area_d = (d[..., 2] - d[..., 0]) * (d[..., 3] - d[..., 1])
    area_t = (t[..., 2] - t[..., 0]) * (t[..., 3] - t[..., 1])
    return inter / (area_d + area_t - inter)


def associate(dets, trks, iou_threshold):
    if len(trks) == 0 or len(dets) == 0:
        return [], list(range(len(dets))), list(range(len(trks)))
    iou = iou_matrix(dets, trks)
    above = (iou > iou_threshold).astype(np.int32)
    if above.sum(1).max() == 1 and above.sum(0).max() == 1:
        pairs = list(zip(*np.where(above)))
    else:
        rows, cols = linear_sum_assignment(-iou)
        pairs = list(zip(rows, cols))
    matched_d = {p[0] for p in pairs}
    matched_t = {p[1] for p in pairs}
    un_d = [d for d in range(len(dets)) if d not in matched_d]
    un_t = [t for t in range(len(trks)) if t not in matched_t]
    matches = []
    for d, t in pairs:
        if iou[d, t] < iou_threshold:
            un_d.append(d)
            un_t.append(t)
        else:
            matches.append((d, t))
    return matches, un_d, un_t


class Sort:
    def __init__(self, max_age=1, min_hits=3, iou_threshold=0.3):
        self.max_age = max_age
        self.min_hits = min_hits
        self.iou_threshold = iou_threshold
        self.tracks = []
        self.frame_count = 0
        self.next_id = 1

    def update(self, dets):
        self.frame_count += 1
        predicted = []
        keep = []
        for trk in self.tracks:
            box = trk.predict()
            if not np.any(np.isnan(box)):
                keep.append(trk)
                predicted.append(box)
        self.tracks = keep
        trks = np.array(predicted).reshape(-1, 4)
        matches, un_d, _ = associate(dets, trks, self.iou_threshold)
        for d, t in matches:
            self.tracks[t].update(dets[d])
        for d in un_d:
            self.tracks.append(Track(dets[d], self.next_id))
            self.next_id += 1
        out = []
        survivors = []
        for trk in self.tracks:
            if trk.time_since_update < 1 and (
                trk.hit_streak >= self.min_hits or self.frame_count <= self.min_hits
            ):
                out.append((trk.id, x_to_box(trk.x)))
            if trk.time_since_update <= self.max_age:
                survivors.append(trk)
        self.tracks = survivors
        return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("det")
    ap.add_argument("--out")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    seq = np.loadtxt(args.det, delimiter=",")
    n_frames = int(seq[:, 0].max())
    frames = []
    for f in range(1, n_frames + 1):
        d = seq[seq[:, 0] == f, 2:6].copy()
        d[:, 2:4] += d[:, 0:2]
        frames.append(d)
    best = None
    lines = []
    for _ in range(args.repeat):
        tracker = Sort()
        lines = []
        t0 = time.perf_counter()
        for f, d in enumerate(frames, start=1):
            for tid, b in tracker.update(d):
                lines.append((f, tid, b))
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    if args.out:
        with open(args.out, "w") as fh:
            for f, tid, b in lines:
                fh.write("%d,%d,%.2f,%.2f,%.2f,%.2f,1,-1,-1,-1\n" % (f, tid, b[0], b[1], b[2] - b[0], b[3] - b[1]))
    json.dump({"det": args.det, "frames": n_frames, "seconds": best, "fps": n_frames / best}, sys.stdout)
    print()


if __name__ == "__main__":
    main()
