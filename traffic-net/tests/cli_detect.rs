//! `traffic-net detect` end to end on bus.jpg: text and JSON output, model from the environment,
//! and the error when no model is given.
#![cfg(feature = "onnx")]

use std::process::Command;

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared");

fn model() -> String {
    format!("{SHARED}/models/yolox_nano.onnx")
}

fn bus() -> String {
    format!("{SHARED}/data/images/bus.jpg")
}

fn traffic_net() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_traffic-net"));
    cmd.env_remove("TRAFFIC_NET_MODEL");
    cmd
}

fn iou(a: &[f64], b: &[f64]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let area = |r: &[f64]| (r[2] - r[0]) * (r[3] - r[1]);
    inter / (area(a) + area(b) - inter)
}

#[test]
fn json_output_matches_the_reference_on_bus() {
    let out = traffic_net()
        .args(["detect", "--model", &model(), "--json", &bus()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let docs: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(docs.len(), 1);
    let doc = &docs[0];
    assert_eq!(doc["image"], bus());
    let dets = doc["detections"].as_array().unwrap();
    // Reference (Python onnxruntime + OpenCV): bus 0.90852 and persons 0.85455, 0.80632, 0.68666.
    let reference = [
        ("bus", 5, 0.90852, [13.08, 231.069, 801.308, 735.122]),
        ("person", 0, 0.85455, [50.424, 394.208, 214.463, 898.42]),
        ("person", 0, 0.80632, [219.341, 402.582, 347.06, 855.483]),
        ("person", 0, 0.68666, [685.775, 450.582, 810.34, 874.188]),
    ];
    assert_eq!(dets.len(), reference.len(), "{stdout}");
    for (d, (class, id, score, bbox)) in dets.iter().zip(reference) {
        assert_eq!(d["class"], class);
        assert_eq!(d["class_id"], id);
        assert!((d["score"].as_f64().unwrap() - score).abs() < 0.03, "{d}");
        let b: Vec<f64> = d["box_xyxy"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert!(iou(&b, &bbox) > 0.9, "{d}");
    }
    assert_eq!(dets[1]["road_user"], "pedestrian");
}

#[test]
fn text_output_with_model_from_the_environment() {
    let out = traffic_net()
        .env("TRAFFIC_NET_MODEL", model())
        .args(["detect", &bus()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = stdout.lines().collect();
    assert!(
        lines[0].ends_with("bus.jpg (810x1080): 4 detections"),
        "{stdout}"
    );
    assert!(lines[1].trim_start().starts_with("bus "), "{stdout}");
    assert!(
        lines[2].trim_start().starts_with("pedestrian (person)"),
        "{stdout}"
    );
}

#[test]
fn missing_model_and_unreadable_image_fail_clearly() {
    let out = traffic_net().args(["detect", &bus()]).output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("--model") && stderr.contains("TRAFFIC_NET_MODEL"),
        "{stderr}"
    );

    let out = traffic_net()
        .args(["detect", "--model", &model(), "/nonexistent/frame.jpg"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/frame.jpg"), "{stderr}");
}
