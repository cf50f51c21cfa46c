//! `snakefarm train --camera NAME` / `--image-feature KEY` on a dataset with several image features: it trains
//! on the one chosen (the report names it, and its numbers are that camera's), a dataset with several and no
//! `observation.image` needs the choice (the error lists them), one with a single image feature trains on it,
//! and `snakefarm run --camera` is checked against the cameras it generates.

use std::ffi::OsStr;
use std::path::Path;

use serde_json::Value;

use crate::common::{run, scratch};
use crate::train::{View, make_dataset_with};

/// `train` on `data` into `out` with `extra` flags: one quick dense epoch.
fn train(data: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args: Vec<&OsStr> = vec![
        "-q".as_ref(),
        "train".as_ref(),
        data.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ];
    args.extend(
        [
            "--epochs",
            "1",
            "--image-size",
            "64",
            "--latent",
            "8",
            "--batch-size",
            "16",
            "--horizons",
            "3",
            "--eval-frames",
            "200",
            "--jobs",
            "2",
        ]
        .iter()
        .map(OsStr::new),
    );
    args.extend(extra.iter().map(OsStr::new));
    run(args)
}

fn report(out: &std::process::Output) -> Value {
    assert!(
        out.status.success(),
        "exit {:?}\nstderr:\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is the report")
}

fn usage_error(out: &std::process::Output) -> String {
    assert_eq!(
        out.status.code(),
        Some(2),
        "a usage error; stdout: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn mean_image_mse(report: &Value) -> f64 {
    report["reconstruction_mse"]["mean_image_validation"]
        .as_f64()
        .expect("mean-image MSE")
}

#[test]
fn train_reads_the_camera_it_is_told_and_lists_the_choices() {
    let dir = scratch();
    let data = dir.path().join("ds");
    // `top` sees the moving disc, `blank` the empty floor in every frame.
    make_dataset_with(
        &data,
        &[
            ("observation.images.top", View::Disc),
            ("observation.images.blank", View::Blank),
        ],
    );

    let err = usage_error(&train(&data, &dir.path().join("m0"), &[]));
    assert!(
        err.contains(
            "no observation.image and 2 image features (observation.images.blank, observation.images.top)"
        ) && err.contains("--camera NAME"),
        "{err}"
    );
    let err = usage_error(&train(&data, &dir.path().join("m1"), &["--camera", "head"]));
    assert!(
        err.contains(
            "no image feature observation.images.head; the dataset's image features: \
             observation.images.blank, observation.images.top"
        ),
        "{err}"
    );
    let err = usage_error(&train(
        &data,
        &dir.path().join("m2"),
        &[
            "--camera",
            "top",
            "--image-feature",
            "observation.images.top",
        ],
    ));
    assert!(err.contains("cannot be used with"), "{err}");

    let top = report(&train(&data, &dir.path().join("top"), &["--camera", "top"]));
    assert_eq!(top["fit"]["image_feature"], "observation.images.top");
    let blank = report(&train(
        &data,
        &dir.path().join("blank"),
        &["--image-feature", "observation.images.blank"],
    ));
    assert_eq!(blank["fit"]["image_feature"], "observation.images.blank");
    // The numbers are the chosen camera's: the blank camera's frames are all the mean image, the disc's are
    // not (the disc covers ≈ 1.2 % of the frame, at a colour distance of ≈ 0.33 per channel).
    assert!(mean_image_mse(&blank) < 1e-9, "{}", mean_image_mse(&blank));
    assert!(mean_image_mse(&top) > 1e-4, "{}", mean_image_mse(&top));
    let md = std::fs::read_to_string(dir.path().join("top/report.md")).expect("report.md");
    assert!(md.contains("observation.images.top"), "{md}");
}

#[test]
fn a_dataset_with_one_image_feature_trains_on_it_by_default() {
    let dir = scratch();
    let data = dir.path().join("ds");
    make_dataset_with(&data, &[("observation.images.top", View::Disc)]);
    let r = report(&train(&data, &dir.path().join("m"), &[]));
    assert_eq!(r["fit"]["image_feature"], "observation.images.top");
    assert!(mean_image_mse(&r) > 1e-4, "{}", mean_image_mse(&r));
}

#[test]
fn run_refuses_a_camera_it_does_not_generate() {
    let dir = scratch();
    let out = dir.path().join("demo");
    let err = usage_error(&run([
        "-q",
        "run",
        "--out",
        out.to_str().expect("utf-8"),
        "--camera",
        "head",
    ]));
    assert!(
        err.contains("--camera head is not one of the cameras generated (overhead)"),
        "{err}"
    );
    assert!(!out.join("mcap").exists(), "nothing generated");
}
