#!/usr/bin/env python3
"""Python peer of benches/benches/detect.rs: YOLOX-Nano with onnxruntime, OpenCV letterbox and a
numpy grid decode + per-class NMS, exactly the reference pipeline of
../shared/data/detect/yolox_nano_reference.json.

Run from the repository root, in the same session as the criterion bench:

    .cache/venv/bin/python benches/scripts/detect_python.py [--repeats 200]

Prints median milliseconds per stage (letterbox of bus.jpg and of a 1920x1080 frame, inference,
decode+NMS, end to end) and the detections on bus.jpg, so the numbers and results can be set side
by side with `cargo bench -p benches --bench detect`.
"""
import argparse
import json
import os
import time

import cv2
import numpy as np
import onnxruntime as ort

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SHARED = os.path.join(ROOT, "..", "shared")
SIZE = 416


def letterbox(img_bgr):
    h, w = img_bgr.shape[:2]
    r = min(SIZE / h, SIZE / w)
    resized = cv2.resize(img_bgr, (int(w * r), int(h * r)), interpolation=cv2.INTER_LINEAR)
    padded = np.full((SIZE, SIZE, 3), 114, dtype=np.uint8)
    padded[: resized.shape[0], : resized.shape[1]] = resized
    tensor = np.ascontiguousarray(padded.transpose(2, 0, 1)[None], dtype=np.float32)
    return tensor, r


def make_grid():
    grids, strides = [], []
    for s in (8, 16, 32):
        n = SIZE // s
        ys, xs = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        grids.append(np.stack((xs, ys), 2).reshape(-1, 2))
        strides.append(np.full((n * n, 1), s))
    return np.concatenate(grids).astype(np.float32), np.concatenate(strides).astype(np.float32)


GRID, STRIDES = make_grid()


def nms(boxes, scores, thr):
    x1, y1, x2, y2 = boxes.T
    areas = (x2 - x1) * (y2 - y1)
    order = scores.argsort()[::-1]
    keep = []
    while order.size > 0:
        i = order[0]
        keep.append(i)
        xx1 = np.maximum(x1[i], x1[order[1:]])
        yy1 = np.maximum(y1[i], y1[order[1:]])
        xx2 = np.minimum(x2[i], x2[order[1:]])
        yy2 = np.minimum(y2[i], y2[order[1:]])
        inter = np.maximum(0.0, xx2 - xx1) * np.maximum(0.0, yy2 - yy1)
        iou = inter / (areas[i] + areas[order[1:]] - inter)
        order = order[1:][iou <= thr]
    return keep


def decode(out, r, score_thr=0.3, nms_thr=0.45):
    p = out[0]
    xy = (p[:, :2] + GRID) * STRIDES
    wh = np.exp(p[:, 2:4]) * STRIDES
    boxes = np.concatenate((xy - wh / 2, xy + wh / 2), 1) / r
    scores = p[:, 4:5] * p[:, 5:]
    dets = []
    for c in range(scores.shape[1]):
        s = scores[:, c]
        m = s > score_thr
        if not m.any():
            continue
        b, sc = boxes[m], s[m]
        for i in nms(b, sc, nms_thr):
            dets.append((c, float(sc[i]), b[i].tolist()))
    dets.sort(key=lambda d: -d[1])
    return dets


def median_ms(fn, repeats):
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args()
    sess = ort.InferenceSession(os.path.join(SHARED, "models", "yolox_nano.onnx"), providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    bus = cv2.imread(os.path.join(SHARED, "data", "images", "bus.jpg"))
    tiles = np.tile(bus, (2, 3, 1))[:1080, :1920]
    frame = np.ascontiguousarray(tiles)

    tensor, r = letterbox(bus)
    out = sess.run(None, {name: tensor})[0]
    results = {
        "letterbox_1920x1080_ms": median_ms(lambda: letterbox(frame), args.repeats),
        "letterbox_bus_ms": median_ms(lambda: letterbox(bus), args.repeats),
        "decode_nms_ms": median_ms(lambda: decode(out, r), args.repeats),
        "inference_ms": median_ms(lambda: sess.run(None, {name: tensor}), args.repeats),
        "end_to_end_bus_ms": median_ms(lambda: decode(sess.run(None, {name: letterbox(bus)[0]})[0], r), args.repeats),
    }
    results["pre_post_fraction_of_inference"] = (results["letterbox_bus_ms"] + results["decode_nms_ms"]) / results["inference_ms"]
    print(json.dumps(results, indent=1))
    for c, s, b in decode(out, r):
        print(f"class {c:2d} score {s:.5f} box {[round(v, 3) for v in b]}")


if __name__ == "__main__":
    main()
