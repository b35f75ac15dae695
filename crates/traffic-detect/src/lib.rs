//! Road-user detection: boxes, the road-user taxonomy and an ONNX (YOLO-family) detector.
