//! `snakefarm train` end to end through the real binary, on a small dataset written here in the `hf` layout
//! (`data/{split}-00000-of-00001.parquet`: frames with PNG images and poses): a bright disc (the "head")
//! moving smoothly over a grey floor. The report's baselines are recomputed from
//! `codes.parquet`, and `model.safetensors` is read back with the safetensors crate.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, BinaryArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch,
    StringArray, StructArray,
};
use arrow_schema::{DataType, Field, Fields, Schema};
use parquet::arrow::ArrowWriter;
use snakefarm::layout::columns as col;

const SIZE: u32 = 64;
const EPISODES: usize = 6;
const FRAMES: usize = 80;

fn fsl(values: Vec<f32>, width: i32) -> ArrayRef {
    let item = Arc::new(Field::new("item", DataType::Float32, false));
    Arc::new(
        FixedSizeListArray::try_new(item, width, Arc::new(Float32Array::from(values)), None)
            .expect("fsl"),
    )
}

fn write_parquet(path: &Path, batch: &RecordBatch) {
    fs_err::create_dir_all(path.parent().expect("parent")).expect("mkdir");
    let file = fs_err::File::create(path).expect("create").into_parts().0;
    let mut w = ArrowWriter::try_new(file, batch.schema(), None).expect("writer");
    w.write(batch).expect("write");
    w.close().expect("close");
}

/// Head position (metres, arena ±1.5 m) of episode e at frame t: a slow circle with an episode-specific phase.
fn head(e: usize, t: usize) -> (f32, f32) {
    let phase = e as f32 * 1.1 + t as f32 * 0.04;
    (
        1.1 * phase.cos() * (1.0 - 0.05 * e as f32),
        1.1 * phase.sin(),
    )
}

/// What a test camera shows.
#[derive(Debug, Clone, Copy)]
pub(crate) enum View {
    /// The bright disc (the "head") over a grey floor.
    Disc,
    /// The grey floor alone: every frame the same.
    Blank,
    /// The disc over a floor of the episode's own colour, with a stripe whose place is the episode's too
    /// (a scene drawn per episode, as `generate --randomise` does).
    DiscOnEpisodeFloor,
}

fn png(view: View, episode: usize, px: f32, py: f32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(SIZE, SIZE, |i, j| {
        let d2 = (i as f32 - px).powi(2) + (j as f32 - py).powi(2);
        match view {
            View::Disc | View::DiscOnEpisodeFloor if d2 < 16.0 => image::Rgb([250, 40, 40]),
            View::DiscOnEpisodeFloor if (i as usize).abs_diff(9 * episode + 5) < 3 => {
                image::Rgb([30, 200, 230])
            }
            View::DiscOnEpisodeFloor => {
                let e = episode as u8;
                image::Rgb([60 + 25 * e, 170 - 20 * e, 90 + 15 * e])
            }
            _ => image::Rgb([120, 120, 120]),
        }
    });
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .expect("png");
    png
}

fn make_dataset(root: &Path) {
    make_dataset_with(root, &[(col::IMAGE, View::Disc)]);
}

fn image_array(pngs: &[Vec<u8>]) -> StructArray {
    let image_fields = Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ]);
    StructArray::new(
        image_fields,
        vec![
            Arc::new(BinaryArray::from_iter_values(pngs.iter())) as ArrayRef,
            Arc::new(StringArray::from(vec![None::<&str>; pngs.len()])),
        ],
        None,
    )
}

/// The `hf` dataset with one image column per camera (column name, what it shows), in the order given.
pub(crate) fn make_dataset_with(root: &Path, cameras: &[(&str, View)]) {
    let mut index = 0i64;
    for (split, episodes) in [("train", 0..4), ("validation", 4..EPISODES)] {
        let (mut eps, mut frames, mut heads, mut links, mut actions) =
            (vec![], vec![], vec![], vec![], vec![]);
        let mut pngs: Vec<Vec<Vec<u8>>> = vec![Vec::new(); cameras.len()];
        let mut indices = vec![];
        for e in episodes {
            for t in 0..FRAMES {
                let (x, y) = head(e, t);
                let (px, py) = (
                    (x / 1.5 + 1.0) * 0.5 * SIZE as f32,
                    (y / 1.5 + 1.0) * 0.5 * SIZE as f32,
                );
                for (out, &(_, view)) in pngs.iter_mut().zip(cameras) {
                    out.push(png(view, e, px, py));
                }
                eps.push(e as i64);
                frames.push(t as i64);
                indices.push(index);
                index += 1;
                heads.extend([x, y, 0.3]);
                let (tx, ty) = head(e, t.saturating_sub(3));
                links.extend([x, y, 0.3, tx, ty, 0.1]);
                actions.extend([0.04, e as f32 * 0.1]);
            }
        }
        let images: Vec<StructArray> = pngs.iter().map(|p| image_array(p)).collect();
        let list =
            |n| DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, false)), n);
        let mut fields: Vec<Field> = cameras
            .iter()
            .zip(&images)
            .map(|(&(name, _), image)| Field::new(name, image.data_type().clone(), false))
            .collect();
        fields.extend([
            Field::new(col::HEAD_POSE, list(3), false),
            Field::new(col::LINK_POSES, list(6), false),
            Field::new(col::ACTION, list(2), false),
            Field::new(col::EPISODE_INDEX, DataType::Int64, false),
            Field::new(col::FRAME_INDEX, DataType::Int64, false),
            Field::new(col::INDEX, DataType::Int64, false),
        ]);
        let mut columns: Vec<ArrayRef> = images
            .into_iter()
            .map(|i| Arc::new(i) as ArrayRef)
            .collect();
        columns.extend([
            fsl(heads, 3),
            fsl(links, 6),
            fsl(actions, 2),
            Arc::new(Int64Array::from(eps)) as ArrayRef,
            Arc::new(Int64Array::from(frames)),
            Arc::new(Int64Array::from(indices)),
        ]);
        let batch =
            RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).expect("frames batch");
        write_parquet(
            &root.join(format!("data/{split}-00000-of-00001.parquet")),
            &batch,
        );
    }
}

fn read_codes(path: &Path) -> Vec<RecordBatch> {
    let file = fs_err::File::open(path)
        .expect("codes.parquet")
        .into_parts()
        .0;
    parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .expect("reader")
        .build()
        .expect("build")
        .collect::<Result<Vec<_>, _>>()
        .expect("batches")
}

#[test]
fn train_writes_a_report_that_matches_recomputation() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (data, out) = (dir.path().join("ds"), dir.path().join("model"));
    make_dataset(&data);
    let run = || {
        Command::new(env!("CARGO_BIN_EXE_snakefarm"))
            .args(["-q", "train"])
            .arg(&data)
            .arg("--out")
            .arg(&out)
            .args([
                "--epochs",
                "2",
                "--image-size",
                "64",
                "--latent",
                "8",
                "--batch-size",
                "16",
                "--horizons",
                "3,20",
                "--jobs",
                "2",
            ])
            .output()
            .expect("run snakefarm")
    };
    let output = run();
    assert!(
        output.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&fs_err::read(out.join("report.json")).expect("report.json"))
            .expect("json");
    // stdout carries the same report.
    let stdout: serde_json::Value =
        serde_json::from_slice(&output.stdout).expect("stdout is the report");
    assert_eq!(stdout, report);
    for key in ["prediction", "probe", "dynamics", "reconstruction_mse"] {
        assert!(report.get(key).is_some(), "report.json lacks {key}");
    }
    for key in ["head_position_r2", "link_poses_r2"] {
        assert!(
            report["probe"][key].as_f64().is_some_and(f64::is_finite),
            "probe.{key}"
        );
    }
    for key in ["one_step_r2", "ten_step_r2"] {
        assert!(
            report["dynamics"][key].as_f64().is_some_and(f64::is_finite),
            "dynamics.{key}"
        );
    }
    let (train_mse, val_mse) = (
        report["reconstruction_mse"]["train"].as_f64().expect("mse"),
        report["reconstruction_mse"]["validation"]
            .as_f64()
            .expect("mse"),
    );
    assert!(
        train_mse > 0.0 && train_mse < 0.25 && val_mse > 0.0 && val_mse < 0.25,
        "{train_mse} {val_mse}"
    );
    assert_eq!(report["epochs"].as_array().expect("epochs").len(), 2);
    assert_eq!(
        report["fit"]["image_feature"], "observation.image",
        "the default image feature"
    );

    // Recompute the current-position and room-centre baselines from codes.parquet's head columns.
    let batches = read_codes(&out.join("codes.parquet"));
    let (mut train_xy, mut val_rows) = (Vec::new(), Vec::new());
    let mut total = 0;
    for b in &batches {
        let ep: Int64Array = column(b, col::EPISODE_INDEX);
        let split: StringArray = column(b, "split");
        let x: Float32Array = column(b, "head_x_m");
        let y: Float32Array = column(b, "head_y_m");
        let code: FixedSizeListArray = column(b, "code");
        assert_eq!(code.value_length(), 8);
        total += b.num_rows();
        for r in 0..b.num_rows() {
            if split.value(r) == "train" {
                train_xy.push((x.value(r), y.value(r)));
            } else {
                val_rows.push((ep.value(r), x.value(r), y.value(r)));
            }
        }
    }
    assert_eq!(total, EPISODES * FRAMES);
    let (lo_x, hi_x) = train_xy
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |a, p| {
            (a.0.min(p.0), a.1.max(p.0))
        });
    let (lo_y, hi_y) = train_xy
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |a, p| {
            (a.0.min(p.1), a.1.max(p.1))
        });
    let centre = (0.5 * (lo_x + hi_x), 0.5 * (lo_y + hi_y));
    let window = report["predictor"]["window"].as_u64().expect("window") as usize;
    for row in report["prediction"].as_array().expect("rows") {
        let k = row["horizon_frames"].as_u64().expect("k") as usize;
        let (mut cur, mut room, mut n) = (0.0f64, 0.0f64, 0usize);
        for e in [4i64, 5] {
            let pts: Vec<(f32, f32)> = val_rows
                .iter()
                .filter(|r| r.0 == e)
                .map(|r| (r.1, r.2))
                .collect();
            for t in window - 1..pts.len() - k {
                let target = pts[t + k];
                cur += f64::from(pts[t].0 - target.0).hypot(f64::from(pts[t].1 - target.1));
                room += f64::from(centre.0 - target.0).hypot(f64::from(centre.1 - target.1));
                n += 1;
            }
        }
        assert_eq!(row["samples"].as_u64(), Some(n as u64));
        let close = |a: f64, b: f64| (a - b).abs() < 1e-3 * b.max(1.0);
        assert!(
            close(
                row["current_position_cm"].as_f64().expect("cm"),
                100.0 * cur / n as f64
            ),
            "k={k}: {row}"
        );
        assert!(
            close(
                row["room_centre_cm"].as_f64().expect("cm"),
                100.0 * room / n as f64
            ),
            "k={k}: {row}"
        );
        assert!(row["model_cm"].as_f64().is_some_and(f64::is_finite));
    }

    // The weights load with the safetensors crate under the PyTorch peer's names and layouts.
    let bytes = fs_err::read(out.join("model.safetensors")).expect("weights");
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("safetensors");
    assert_eq!(
        st.tensor("encoder.conv.0.weight").expect("conv").shape(),
        &[16, 3, 4, 4]
    );
    assert_eq!(
        st.tensor("encoder.fc.weight").expect("fc").shape(),
        &[8, 128]
    );
    assert_eq!(
        st.tensor("decoder.deconv.15.weight").expect("last").shape(),
        &[16, 3, 4, 4]
    );
    assert_eq!(
        st.tensor("decoder.deconv.15.bias").expect("bias").shape(),
        &[3]
    );
    for plot in [
        "loss.png",
        "reconstructions.png",
        "trajectory.png",
        "embedding.png",
        "distances.png",
    ] {
        assert!(image::open(out.join(plot)).is_ok(), "{plot}");
    }

    // A second run resumes from the finished checkpoint: no more training, the same report numbers.
    let again = run();
    assert!(
        again.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&again.stderr)
    );
    let report2: serde_json::Value = serde_json::from_slice(&again.stdout).expect("json");
    assert_eq!(report2["epochs"], report["epochs"]);
    assert_eq!(report2["reconstruction_mse"], report["reconstruction_mse"]);
}

#[test]
fn keypoint_bottleneck_finds_the_moving_disc() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (data, out) = (dir.path().join("ds"), dir.path().join("model"));
    make_dataset(&data);
    let report = train_keypoints(&data, &out, &[]);
    assert!(report["fit"]["model"]["keypoints"]["count"].as_u64() == Some(12));
    assert_eq!(
        report["fit"]["model"]["keypoints"]["foreground_softmax"].as_bool(),
        Some(true),
        "the default keypoint softmax runs over the robot's cells"
    );
    // The code is linear in image positions: a linear probe reads the disc's position off it on the
    // validation episodes (the dense network gets nowhere near this in a few epochs).
    let r2 = report["probe"]["head_position_r2"].as_f64().expect("r2");
    assert!(r2 > 0.9, "head-position probe R² {r2}");
    let bytes = fs_err::read(out.join("model.safetensors")).expect("weights");
    let tensors = safetensors::SafeTensors::deserialize(&bytes).expect("safetensors");
    for (name, shape) in [
        ("encoder.conv.0.weight", vec![64, 3, 4, 4]),
        ("encoder.input_background", vec![3, 64, 64]),
        ("encoder.keypoints.weight", vec![12, 64, 1, 1]),
        ("encoder.keypoints.log_temperature", vec![1]),
        ("encoder.fc.weight", vec![25, 24]),
        ("decoder.fc.weight", vec![24, 25]),
        ("decoder.deconv.0.weight", vec![12, 32, 4, 4]),
        ("decoder.background", vec![3, 64, 64]),
    ] {
        assert_eq!(
            tensors.tensor(name).expect(name).shape(),
            shape.as_slice(),
            "{name}"
        );
    }
}

/// Column `name` of `b` as an array of type `A`.
fn column<A: Array + Clone + 'static>(b: &RecordBatch, name: &str) -> A {
    b.column_by_name(name)
        .unwrap_or_else(|| panic!("no column {name}"))
        .as_any()
        .downcast_ref::<A>()
        .unwrap_or_else(|| panic!("column {name} is not a {}", std::any::type_name::<A>()))
        .clone()
}

/// `train --bottleneck keypoints` on `data` with `extra` flags: the report.
fn train_keypoints(data: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let output = Command::new(env!("CARGO_BIN_EXE_snakefarm"))
        .args(["-q", "train"])
        .arg(data)
        .arg("--out")
        .arg(out)
        .args([
            "--bottleneck",
            "keypoints",
            "--epochs",
            "6",
            "--image-size",
            "64",
            "--batch-size",
            "16",
            "--horizons",
            "3",
            "--jobs",
            "2",
        ])
        .args(extra)
        .output()
        .expect("run snakefarm");
    assert!(
        output.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&fs_err::read(out.join("report.json")).expect("report.json"))
        .expect("json")
}

#[test]
fn episode_backgrounds_let_the_keypoints_find_the_disc_on_floors_drawn_per_episode() {
    // Every episode has its own floor colour and stripe: the training frames' median is no episode's
    // floor, and the validation episodes' floors are not among the training ones.
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("ds");
    make_dataset_with(&data, &[(col::IMAGE, View::DiscOnEpisodeFloor)]);
    let episode = train_keypoints(
        &data,
        &dir.path().join("episode"),
        &["--background", "episode"],
    );
    assert_eq!(episode["fit"]["background"].as_str(), Some("episode"));
    let dataset = train_keypoints(&data, &dir.path().join("dataset"), &[]);
    assert!(
        dataset["fit"].get("background").is_none(),
        "the default is left out of the config, as before the option existed"
    );
    let r2 = |report: &serde_json::Value| {
        report["probe"]["head_position_r2"]
            .as_f64()
            .expect("head_position_r2")
    };
    let (seen_against_episode, seen_against_dataset) = (r2(&episode), r2(&dataset));
    assert!(
        seen_against_episode > 0.9,
        "against each episode's own floor, the probe reads the disc: R² {seen_against_episode}"
    );
    assert!(
        seen_against_dataset < seen_against_episode - 0.2,
        "against the training frames' median floor it does not (R² {seen_against_dataset}, against \
         {seen_against_episode} with episode backgrounds)"
    );
}
