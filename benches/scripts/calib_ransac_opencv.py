#!/usr/bin/env python3
"""Side-by-side RANSAC comparison: traffic_calib::ransac_homography vs cv2.findHomography
(RANSAC and USAC_MAGSAC) on the same 500 synthetic pairs at 30 % and 70 % outliers.

The pairs come from SplitMix64 (reimplemented bit for bit from
traffic-calib/examples/ransac_compare.rs): inliers = G·p + N(0, 1 px) per coordinate,
outliers uniform over the target. Error = mean |H_est(p) − G(p)| over the true inliers, averaged over 10 datasets (seeds 2024–2033).
Time = median wall time of one call over all datasets. Threshold 3 px for all; one OpenCV thread.

Run (from the repo root, after `cargo build --release -p traffic-calib --example ransac_compare`):
  /work/main/.cache/venv/bin/python benches/scripts/calib_ransac_opencv.py [ours.json]
Without an argument the script runs target/calib/release/examples/ransac_compare itself
(or $RANSAC_COMPARE_BIN).
"""
import json
import math
import os
import subprocess
import sys
import time

import cv2
import numpy as np

MASK = (1 << 64) - 1
TRUTH = np.array([[0.9, -0.25, 120.0], [0.08, 1.3, -40.0], [1e-4, 9e-4, 1.0]])


class SplitMix64:
    def __init__(self, seed):
        self.state = seed & MASK

    def next_u64(self):
        self.state = (self.state + 0x9E3779B97F4A7C15) & MASK
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
        return z ^ (z >> 31)

    def uniform(self):
        return (self.next_u64() >> 11) * (1.0 / (1 << 53))

    def normal(self):
        u1 = max(self.uniform(), 1e-300)
        u2 = self.uniform()
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def apply(h, p):
    v = h @ np.array([p[0], p[1], 1.0])
    return v[:2] / v[2]


def pairs(outlier_fraction, seed):
    rng = SplitMix64(seed)
    n = 500
    n_out = int(round(n * outlier_fraction))
    src, dst, inlier = [], [], []
    for i in range(n):
        p = (rng.uniform() * 1280.0, rng.uniform() * 720.0)
        src.append(p)
        if i < n_out:
            dst.append((rng.uniform() * 1500.0, rng.uniform() * 1500.0))
            inlier.append(False)
        else:
            q = apply(TRUTH, p)
            a, b = rng.normal(), rng.normal()
            dst.append((q[0] + a, q[1] + b))
            inlier.append(True)
    return np.array(src), np.array(dst), np.array(inlier)


def transfer_error(h, src, inlier):
    pts = src[inlier]
    est = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), h).reshape(-1, 2)
    exact = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), TRUTH).reshape(-1, 2)
    return float(np.mean(np.linalg.norm(est - exact, axis=1)))


DATASETS = 10  # seeds 2024.. ; errors averaged over them (one noise draw can favour either side)


def time_opencv(method, fraction, repeats):
    times, errors, recalls = [], [], []
    per_dataset = max(1, repeats // DATASETS)
    for seed in range(2024, 2024 + DATASETS):
        src, dst, inlier = pairs(fraction, seed)
        for _ in range(per_dataset):
            t = time.perf_counter()
            h, mask = cv2.findHomography(src, dst, method, 3.0)
            times.append((time.perf_counter() - t) * 1e3)
        errors.append(transfer_error(h, src, inlier))
        recalls.append(float(np.mean(mask.ravel()[inlier] > 0)))
    return {
        "median_time_ms": float(np.median(times)),
        "mean_transfer_error_px": float(np.mean(errors)),
        "inlier_recall": float(np.mean(recalls)),
    }


def main():
    cv2.setNumThreads(1)
    repeats = 200
    if len(sys.argv) > 1:
        ours = json.load(open(sys.argv[1]))
    else:
        binary = os.environ.get(
            "RANSAC_COMPARE_BIN", "target/calib/release/examples/ransac_compare"
        )
        ours = json.loads(subprocess.check_output([binary, str(repeats)]))
    print(f"OpenCV {cv2.__version__}, 500 pairs, 1 px noise, threshold 3 px, {DATASETS} datasets, "
          f"median time of {repeats} calls, mean error over the datasets")
    header = f"{'case':<12} {'method':<12} {'time ms':>9} {'error px':>9} {'recall':>7}"
    print(header)
    summary = {}
    for name, fraction in [("outliers_30", 0.3), ("outliers_70", 0.7)]:
        rows = {
            "ours": ours[name],
            "cv2.RANSAC": time_opencv(cv2.RANSAC, fraction, repeats),
            "USAC_MAGSAC": time_opencv(cv2.USAC_MAGSAC, fraction, repeats),
        }
        for method, r in rows.items():
            print(
                f"{name:<12} {method:<12} {r['median_time_ms']:>9.4f} "
                f"{r['mean_transfer_error_px']:>9.4f} {r['inlier_recall']:>7.3f}"
            )
        for peer in ("cv2.RANSAC", "USAC_MAGSAC"):
            t = rows["ours"]["median_time_ms"] / rows[peer]["median_time_ms"]
            e = rows["ours"]["mean_transfer_error_px"] / rows[peer]["mean_transfer_error_px"]
            print(f"{name:<12} ours/{peer:<11} time x{t:.3f}  error x{e:.3f}")
            summary[f"{name}/{peer}"] = {"time_ratio": t, "error_ratio": e}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
