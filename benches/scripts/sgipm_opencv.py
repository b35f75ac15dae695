#!/usr/bin/env python3
"""OpenCV side of the SG-IPM comparison: AffineFeature(SIFT) (ASIFT) on both images, FLANN
k-NN with Lowe's ratio test, findHomography(USAC_MAGSAC).

Runs on the pair `cargo bench -p benches --bench sgipm` writes to target/sgipm_bench/ (or any
camera/satellite pair given on the command line). With a truth file it also counts the correct
inliers (true transfer error < 3 px, distinct pairs), the same count the Rust bench prints.

    .cache/venv/bin/python benches/scripts/sgipm_opencv.py [camera.png satellite.png [truth.json]]
"""
import json
import os
import sys
import time

import cv2
import numpy as np


def main():
    root = os.path.join(os.path.dirname(__file__), "..", "..", "target", "sgipm_bench")
    args = sys.argv[1:]
    cam_path = args[0] if len(args) > 0 else os.path.join(root, "camera.png")
    sat_path = args[1] if len(args) > 1 else os.path.join(root, "satellite.png")
    truth_path = args[2] if len(args) > 2 else os.path.join(root, "truth.json")
    cam = cv2.imread(cam_path, cv2.IMREAD_GRAYSCALE)
    sat = cv2.imread(sat_path, cv2.IMREAD_GRAYSCALE)
    if cam is None or sat is None:
        sys.exit(f"cannot read {cam_path} or {sat_path}")
    truth = None
    if os.path.exists(truth_path):
        with open(truth_path) as f:
            truth = np.array(json.load(f)["camera_to_satellite"], dtype=np.float64)
        # truth.json is in continuous pixel coordinates (pixel i covers [i, i+1)); OpenCV's
        # keypoints put pixel centres at integers: G_cv = T(-1/2) G T(+1/2).
        shift = lambda d: np.array([[1.0, 0.0, d], [0.0, 1.0, d], [0.0, 0.0, 1.0]])
        truth = shift(-0.5) @ truth @ shift(0.5)

    t0 = time.perf_counter()
    af = cv2.AffineFeature.create(cv2.SIFT.create())
    k1, d1 = af.detectAndCompute(cam, None)
    t1 = time.perf_counter()
    k2, d2 = af.detectAndCompute(sat, None)
    t2 = time.perf_counter()
    flann = cv2.FlannBasedMatcher(dict(algorithm=1, trees=5), dict(checks=50))
    knn = flann.knnMatch(d1, d2, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
    t3 = time.perf_counter()
    src = np.float64([k1[m.queryIdx].pt for m in good]).reshape(-1, 1, 2)
    dst = np.float64([k2[m.trainIdx].pt for m in good]).reshape(-1, 1, 2)
    H, mask = (None, None)
    if len(good) >= 4:
        H, mask = cv2.findHomography(src, dst, cv2.USAC_MAGSAC, 3.0)
    t4 = time.perf_counter()
    mask = np.zeros(len(good), bool) if mask is None else mask.ravel().astype(bool)

    inl_src, inl_dst = src[mask].reshape(-1, 2), dst[mask].reshape(-1, 2)
    distinct = {(round(a[0] * 2), round(a[1] * 2), round(b[0] * 2), round(b[1] * 2))
                for a, b in zip(inl_src, inl_dst)}
    out = {
        "opencv": cv2.__version__,
        "threads": cv2.getNumThreads(),
        "camera_keypoints": len(k1),
        "satellite_keypoints": len(k2),
        "tentative_matches": len(good),
        "inliers": int(mask.sum()),
        "distinct_inliers": len(distinct),
        "inlier_ratio": float(mask.sum()) / max(len(good), 1),
        "time_asift_camera_s": t1 - t0,
        "time_asift_satellite_s": t2 - t1,
        "time_match_s": t3 - t2,
        "time_magsac_s": t4 - t3,
        "time_total_s": t4 - t0,
    }
    if truth is not None and len(inl_src):
        p = np.c_[inl_src, np.ones(len(inl_src))] @ truth.T
        err = np.linalg.norm(p[:, :2] / p[:, 2:] - inl_dst, axis=1)
        ok = {(round(a[0] * 2), round(a[1] * 2), round(b[0] * 2), round(b[1] * 2))
              for a, b, e in zip(inl_src, inl_dst, err) if e < 3.0}
        out["correct_inliers"] = len(ok)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
