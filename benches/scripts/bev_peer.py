"""Peer for benches/benches/bev.rs: the same per-frame BEV work for 50 tracks with OpenCV/numpy.

Per frame and track: undistort the ground point (the closed-form radial model), map it with
cv2.perspectiveTransform, run a 6-state constant-acceleration cv2.KalmanFilter (predict + correct),
speed from the velocity, heading with the angle bounce filter. No cuboids or states (those are
extra work on the Rust side), so the ratio flatters the peer.

Run: /work/main/.cache/venv/bin/python benches/scripts/bev_peer.py
"""
import math
import time

import cv2
import numpy as np

W, H, FPS, N = 1280, 720, 25.0, 50
ground_to_image = np.array([[900.0, 640.0, 0.0], [0.0, -90.0, 7000.0], [0.0, 1.0, 10.0]])
metres_to_sat = np.array([[10.0, 0.0, 500.0], [0.0, -10.0, 1000.0], [0.0, 0.0, 1.0]])
G = metres_to_sat @ np.linalg.inv(ground_to_image)
IOTA, K1 = 0.1, -0.05
CX, CY, DIAG = W / 2, H / 2, math.hypot(W, H)


def undistort(p):
    d = p - (CX, CY)
    r2 = (d ** 2).sum(axis=1, keepdims=True) / DIAG ** 2
    return (CX, CY) + d * (1 + K1 * r2)


def make_filter():
    kf = cv2.KalmanFilter(6, 2, 0, cv2.CV_64F)
    dt = 1 / FPS
    a = np.eye(6)
    for i in range(2):
        a[i, i + 2] = dt
        a[i, i + 4] = dt * dt / 2
        a[i + 2, i + 4] = dt
    kf.transitionMatrix = a
    kf.measurementMatrix = np.eye(2, 6)
    q = 0.5
    blk = np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2], [dt**3 / 6, dt**2 / 2, dt]])
    qm = np.zeros((6, 6))
    for ax in range(2):
        for i in range(3):
            for j in range(3):
                qm[ax + 2 * i, ax + 2 * j] = q * blk[i, j]
    kf.processNoiseCov = qm
    kf.measurementNoiseCov = np.eye(2) * 0.09
    kf.errorCovPost = np.diag([0.09, 0.09, 225, 225, 9, 9])
    return kf


def abf(prev, meas):
    if prev is None:
        return meas
    d = (meas - prev + 180) % 360 - 180
    w = (math.cos(4 * math.pi * (d + 180) / 360) + 1) / 2
    return (prev + w * d + 180) % 360 - 180


def main():
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(100, 1180, N), rng.uniform(300, 700, N)]
    filters = [make_filter() for _ in range(N)]
    headings = [None] * N
    frames = 2000
    t0 = time.perf_counter()
    for k in range(frames):
        obs = pts + (k % 100) * 0.5
        sat = cv2.perspectiveTransform(undistort(obs).reshape(-1, 1, 2), G).reshape(-1, 2) * IOTA
        for i, kf in enumerate(filters):
            kf.predict()
            s = kf.correct(sat[i].reshape(2, 1))
            vx, vy = s[2, 0], s[3, 0]
            speed = math.hypot(vx, vy)
            if speed > 1.0:
                headings[i] = abf(headings[i], math.degrees(math.atan2(-vy, vx)))
    dt = (time.perf_counter() - t0) / frames
    print(f"peer (OpenCV {cv2.__version__} KalmanFilter + perspectiveTransform, Python): {dt * 1e6:.1f} us per frame of {N} tracks")


if __name__ == "__main__":
    main()
