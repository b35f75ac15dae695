//! Bad inputs to `auto_calibrate` end in clear, typed errors, never a panic or a silent result.

use image::{Rgb, RgbImage};
use traffic_calib::auto::{AutoCalibError, AutoCalibOptions, CameraInput, Gate, auto_calibrate};
use traffic_testkit::satellite_texture;

fn options() -> AutoCalibOptions {
    AutoCalibOptions::builder().build().unwrap()
}

#[test]
fn blank_and_uniform_images_are_refused_as_textureless() {
    let sat = satellite_texture(256, 256, 1);
    for value in [0u8, 128, 255] {
        let flat = RgbImage::from_pixel(200, 150, Rgb([value; 3]));
        let err = auto_calibrate(CameraInput::Background(&flat), &sat, &options()).unwrap_err();
        match err {
            AutoCalibError::NoTexture { what, std_dev, .. } => {
                assert_eq!(what, "camera background");
                assert_eq!(std_dev, 0.0);
            }
            other => panic!("expected NoTexture, got {other}"),
        }
        let msg = auto_calibrate(CameraInput::Background(&sat), &flat, &options())
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("satellite image") && msg.contains("no texture"),
            "{msg}"
        );
    }
}

#[test]
fn tiny_images_are_refused_with_their_size() {
    let sat = satellite_texture(256, 256, 2);
    let tiny = satellite_texture(40, 30, 3);
    let err = auto_calibrate(CameraInput::Background(&tiny), &sat, &options()).unwrap_err();
    assert!(
        matches!(
            err,
            AutoCalibError::ImageTooSmall {
                width: 40,
                height: 30,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("40×30"));
}

#[test]
fn empty_frame_list_is_refused() {
    let sat = satellite_texture(128, 128, 4);
    let err = auto_calibrate(CameraInput::Frames(&[]), &sat, &options()).unwrap_err();
    assert!(matches!(err, AutoCalibError::NoFrames));
}

#[test]
fn images_of_different_places_are_refused_by_a_gate() {
    // Two unrelated textures: plenty of keypoints, no consistent geometry.
    let sat = satellite_texture(320, 320, 10);
    let other = satellite_texture(320, 240, 99);
    let err = auto_calibrate(CameraInput::Background(&other), &sat, &options()).unwrap_err();
    match &err {
        AutoCalibError::GateFailed {
            gate,
            measured,
            required,
            ..
        } => {
            assert!(
                matches!(gate, Gate::MinInliers | Gate::InlierRatio | Gate::Spread),
                "{err}"
            );
            assert!(measured < required, "{err}");
        }
        AutoCalibError::TooFewMatches { .. } => {}
        other => panic!("expected a refusal by a gate, got {other}"),
    }
}
