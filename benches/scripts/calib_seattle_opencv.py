#!/usr/bin/env python3
"""OpenCV reference for the Seattle manual-calibration test (traffic-calib tests/seattle.rs).

For every camera in shared/data/calib/seattle/points.json: convert (lat, lon) to local metres
about the points' centroid with the same Earth model as traffic_calib::LocalFrame (WGS84 radii of
curvature at the centroid latitude; x = east, y = -north), fit cv2.findHomography(pixels, metres,
method=0) (least squares + OpenCV's LM refinement), and print the in-sample median and RMS
residual in metres. The medians are recorded as constants in the Rust test.

Run: /work/main/.cache/venv/bin/python benches/scripts/calib_seattle_opencv.py
"""
import json
import math
import os

import cv2
import numpy as np

A = 6378137.0
E2 = 6.694379990141316e-3

HERE = os.path.dirname(os.path.abspath(__file__))
POINTS = os.path.join(HERE, "..", "..", "..", "shared", "data", "calib", "seattle", "points.json")


def local_metres(latlon):
    lat0 = sum(p[0] for p in latlon) / len(latlon)
    lon0 = sum(p[1] for p in latlon) / len(latlon)
    phi = math.radians(lat0)
    w = 1.0 - E2 * math.sin(phi) ** 2
    m = A * (1.0 - E2) / w ** 1.5
    n = A / math.sqrt(w)
    rad = math.pi / 180.0
    return np.array(
        [[(lon - lon0) * n * math.cos(phi) * rad, -(lat - lat0) * m * rad] for lat, lon in latlon],
        dtype=np.float64,
    )


def main():
    data = json.load(open(POINTS))
    out = {"opencv": cv2.__version__, "cameras": {}}
    for cam, c in sorted(data["cameras"].items()):
        px = np.array(c["pixels"], dtype=np.float64)
        metres = local_metres(c["latlon"])
        h, _ = cv2.findHomography(px, metres, 0)
        proj = cv2.perspectiveTransform(px.reshape(-1, 1, 2), h).reshape(-1, 2)
        err = np.linalg.norm(proj - metres, axis=1)
        out["cameras"][cam] = {
            "points": len(px),
            "median_m": float(np.median(err)),
            "rms_m": float(np.sqrt(np.mean(err ** 2))),
            "residuals_m": [round(float(e), 6) for e in err],
        }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
