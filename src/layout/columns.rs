//! Layout, columns: the frame table's column names, Arrow types and the frame layout (which optional columns a
//! dataset has), the `meta/episodes` and `meta/tasks` column names, and the rule `timestamp = frame_index / fps`.
//! Shared by the converter (writer), `check`, `merge`, the dataset reader and the trainer; every column is listed
//! with its Arrow type in `docs/dataset-format.md`.

/// The camera frame: `struct<bytes: binary, path: string>` holding a PNG (Hugging Face `Image`).
pub const IMAGE: &str = "observation.image";
/// Head x, y, yaw followed by the joint angles: `fixed_size_list<float32>[3 + J]`.
pub const STATE: &str = "observation.state";
/// Head x, y (metres, world frame) and yaw (radians): `fixed_size_list<float32>[3]`.
pub const HEAD_POSE: &str = "observation.head_pose";
/// Joint angles in radians, head joint first: `fixed_size_list<float32>[J]`.
pub const JOINT_POSITIONS: &str = "observation.joint_positions";
/// Every link's x, y, yaw, head first, flattened: `fixed_size_list<float32>[3 L]`.
pub const LINK_POSES: &str = "observation.link_poses";
/// The gait command being followed: `fixed_size_list<float32>[K]`.
pub const ACTION: &str = "action";
/// Seconds since the start of the episode: `float32`, exactly `frame_index / fps`.
pub const TIMESTAMP: &str = "timestamp";
/// Frame number within the episode, from 0: `int64`.
pub const FRAME_INDEX: &str = "frame_index";
/// Episode number within the dataset, 0..E-1, train episodes first: `int64`.
pub const EPISODE_INDEX: &str = "episode_index";
/// Row number over the whole dataset, contiguous: `int64`.
pub const INDEX: &str = "index";
/// Index into `meta/tasks.parquet`: `int64`.
pub const TASK_INDEX: &str = "task_index";
/// The episode's stable id (what the split hash is computed from): `string`.
pub const EPISODE_UID: &str = "episode_uid";
/// Log time of the source frame in the MCAP file, nanoseconds: `int64`.
pub const SIM_TIME_NS: &str = "sim_time_ns";

/// Prefix of the horizon target columns: `target.head_position.h{k}` is the head x, y (metres) `k` frames ahead.
pub const TARGET_HEAD_POSITION_PREFIX: &str = "target.head_position.h";
/// Parquet/Arrow schema metadata key that makes Hugging Face `datasets` decode the image column.
pub const HUGGINGFACE_METADATA_KEY: &str = "huggingface";
/// Parquet key-value metadata key (and `manifest.json` field) holding the converter's config as JSON.
pub const CONFIG_METADATA_KEY: &str = "snakefarm.convert";

/// Columns of `meta/episodes/chunk-000/file-000.parquet`.
pub mod episodes {
    pub const EPISODE_INDEX: &str = "episode_index";
    pub const LENGTH: &str = "length";
    pub const TASKS: &str = "tasks";
    pub const DATASET_FROM_INDEX: &str = "dataset_from_index";
    pub const DATASET_TO_INDEX: &str = "dataset_to_index";
    pub const DATA_CHUNK_INDEX: &str = "data/chunk_index";
    pub const DATA_FILE_INDEX: &str = "data/file_index";
    pub const META_CHUNK_INDEX: &str = "meta/episodes/chunk_index";
    pub const META_FILE_INDEX: &str = "meta/episodes/file_index";
    pub const SPLIT: &str = "split";
    pub const EPISODE_UID: &str = "episode_uid";
    pub const SEED: &str = "seed";
    pub const SOURCE: &str = "source";
}

/// Columns of `meta/tasks.parquet`.
pub mod tasks {
    pub const TASK_INDEX: &str = "task_index";
    pub const TASK: &str = "task";
}

/// The name of the horizon target column for `k` frames ahead.
#[must_use]
pub fn target_column(horizon_frames: u32) -> String {
    format!("{TARGET_HEAD_POSITION_PREFIX}{horizon_frames}")
}

/// The column of a numeric topic (`--numeric-topic`): `observation.` + the topic without its leading `/`, every
/// other `/` turned into `.` (`/imu/data` → `observation.imu.data`).
#[must_use]
pub fn numeric_column(topic: &str) -> String {
    format!(
        "observation.{}",
        topic.strip_prefix('/').unwrap_or(topic).replace('/', ".")
    )
}

/// One numeric topic's column: `fixed_size_list<float32>[names.len()]`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct NumericColumn {
    /// The column name ([`numeric_column`] of the topic).
    pub column: String,
    /// The flattened field paths of the messages, one per element (`linear_acceleration.x`, `covariance[0]`).
    pub names: Vec<String>,
}

/// What a dataset's frame table holds besides the columns every dataset has. The converter fills it from the
/// first file; `check` and `merge` compare it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FrameLayout {
    pub image_height_px: u32,
    pub image_width_px: u32,
    /// Joint angles (our episodes); `None` for logs without joint states.
    pub joint_count: Option<usize>,
    /// Links in `observation.link_poses` (our episodes).
    pub link_count: Option<usize>,
    /// Length of `action` (our gait command); `None` when there is no command topic.
    pub action_len: Option<usize>,
    /// The element names of `action` when its topic is not a `snakefarm.GaitCommand` (a ROS, JSON or other
    /// protobuf command flattened like a numeric topic); empty for the gait command's [`ACTION_NAMES`].
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub action_names: Vec<String>,
    /// Horizons in frames, ascending, each giving a `target.head_position.h{k}` column.
    pub horizons: Vec<u32>,
    /// Numeric topics the user named, in the order given; each column comes after `action`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub numeric: Vec<NumericColumn>,
    /// Whether the frames end with `episode_uid` and `sim_time_ns` (`convert --frame-provenance`, and every
    /// `hf` dataset). Written only when false: datasets made before it was optional have both columns.
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub frame_provenance: bool,
    /// A mapped dataset's own features (`convert --mapping`): when present the frame table holds exactly these
    /// image and float columns (then the fields above are unused: zero, `None`, empty).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mapped: Option<MappedFeatures>,
    /// Our episodes from a run with several cameras: one `observation.images.<name>` column per camera, in
    /// this order, in place of `observation.image` (whose size is then the gridded camera's, above).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<ImageColumn>,
}

/// The column of camera `name` in a dataset with several: `observation.images.<name>`.
#[must_use]
pub fn camera_column(name: &str) -> String {
    format!("{IMAGES_PREFIX}{name}")
}

/// Prefix of the image columns of a dataset with several cameras (and of a mapped dataset's).
pub const IMAGES_PREFIX: &str = "observation.images.";

fn yes() -> bool {
    true
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if passes a reference
fn is_true(b: &bool) -> bool {
    *b
}

/// The features of a dataset converted through a mapping, in column order: the images, then the vectors.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct MappedFeatures {
    pub images: Vec<ImageColumn>,
    /// `fixed_size_list<float32>[names.len()]` columns (`observation.state`, `action`, …) with element names.
    pub vectors: Vec<NumericColumn>,
}

/// One image column (`observation.images.<name>`): PNG frames of one size.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ImageColumn {
    pub column: String,
    pub height_px: u32,
    pub width_px: u32,
}

impl FrameLayout {
    /// Length of `observation.state`: head x, y, yaw and the joint angles.
    #[must_use]
    pub fn state_len(&self) -> usize {
        3 + self.joint_count.unwrap_or(0)
    }

    /// The image columns (name, height, width) in schema order: `observation.image` for our episodes, one
    /// `observation.images.<name>` per camera with several.
    #[must_use]
    pub fn image_columns(&self) -> Vec<(String, u32, u32)> {
        let of = |images: &[ImageColumn]| {
            images
                .iter()
                .map(|i| (i.column.clone(), i.height_px, i.width_px))
                .collect()
        };
        match &self.mapped {
            Some(m) => of(&m.images),
            None if !self.cameras.is_empty() => of(&self.cameras),
            None => vec![(IMAGE.to_owned(), self.image_height_px, self.image_width_px)],
        }
    }

    /// Whether `column` is one of the image columns.
    #[must_use]
    pub fn is_image(&self, column: &str) -> bool {
        self.image_columns().iter().any(|(c, _, _)| c == column)
    }

    /// The value of the `huggingface` schema metadata key: every image column as an `Image` feature.
    #[must_use]
    pub fn huggingface_metadata(&self) -> String {
        if self.mapped.is_none() && self.cameras.is_empty() {
            return huggingface_metadata();
        }
        let features: serde_json::Map<String, serde_json::Value> = self
            .image_columns()
            .into_iter()
            .map(|(c, _, _)| (c, serde_json::json!({"_type": "Image"})))
            .collect();
        serde_json::json!({"info": {"features": features}}).to_string()
    }

    /// The float vector columns (name, length, names of the elements) in schema order.
    #[must_use]
    pub fn float_columns(&self) -> Vec<(String, usize, Vec<String>)> {
        if let Some(m) = &self.mapped {
            return m
                .vectors
                .iter()
                .map(|v| (v.column.clone(), v.names.len(), v.names.clone()))
                .collect();
        }
        let joints: Vec<String> = (0..self.joint_count.unwrap_or(0))
            .map(|i| format!("joint_{i}"))
            .collect();
        let mut state = vec!["x_m".to_owned(), "y_m".to_owned(), "yaw_rad".to_owned()];
        state.extend(joints.iter().cloned());
        let mut out = vec![
            (STATE.to_owned(), self.state_len(), state),
            (
                HEAD_POSE.to_owned(),
                3,
                vec!["x_m".into(), "y_m".into(), "yaw_rad".into()],
            ),
        ];
        if let Some(j) = self.joint_count {
            out.push((JOINT_POSITIONS.to_owned(), j, joints));
        }
        if let Some(l) = self.link_count {
            let names = (0..l)
                .flat_map(|i| {
                    [
                        format!("link_{i}.x_m"),
                        format!("link_{i}.y_m"),
                        format!("link_{i}.yaw_rad"),
                    ]
                })
                .collect();
            out.push((LINK_POSES.to_owned(), 3 * l, names));
        }
        if let Some(k) = self.action_len {
            let names = if self.action_names.is_empty() {
                ACTION_NAMES
                    .iter()
                    .take(k)
                    .map(|s| (*s).to_owned())
                    .collect()
            } else {
                self.action_names.clone()
            };
            out.push((ACTION.to_owned(), k, names));
        }
        for n in &self.numeric {
            out.push((n.column.clone(), n.names.len(), n.names.clone()));
        }
        for &h in &self.horizons {
            out.push((target_column(h), 2, vec!["x_m".into(), "y_m".into()]));
        }
        out
    }

    /// The Arrow schema of the frame table, with the `huggingface` metadata naming only the image column.
    #[must_use]
    pub fn arrow_schema(&self) -> arrow_schema::Schema {
        use arrow_schema::{DataType, Field, Schema};
        // Nullable, as `datasets` compares the whole field (nullability included) with its `Image` field.
        let mut fields: Vec<Field> = self
            .image_columns()
            .into_iter()
            .map(|(c, _, _)| Field::new(c, image_type(), true))
            .collect();
        for (name, len, _) in self.float_columns() {
            fields.push(Field::new(name, float_list_type(len), false));
        }
        for (name, ty) in [
            (TIMESTAMP, DataType::Float32),
            (FRAME_INDEX, DataType::Int64),
            (EPISODE_INDEX, DataType::Int64),
            (INDEX, DataType::Int64),
            (TASK_INDEX, DataType::Int64),
        ] {
            fields.push(Field::new(name, ty, false));
        }
        if self.frame_provenance {
            fields.push(Field::new(EPISODE_UID, DataType::Utf8, false));
            fields.push(Field::new(SIM_TIME_NS, DataType::Int64, false));
        }
        let metadata = std::collections::HashMap::from([(
            HUGGINGFACE_METADATA_KEY.to_owned(),
            self.huggingface_metadata(),
        )]);
        Schema::new_with_metadata(fields, metadata)
    }
}

/// `frame_index / fps` as LeRobot computes it (float64 division, then float32): the `timestamp` column.
#[must_use]
pub fn timestamp_s(frame_index: i64, fps: u32) -> f32 {
    (frame_index as f64 / f64::from(fps)) as f32
}

/// The flat `f32` values and the list size of a `fixed_size_list<float32>` column (the slice the array's
/// offset and length select).
#[must_use]
pub fn float_list_values(list: &arrow_array::FixedSizeListArray) -> (&[f32], usize) {
    use arrow_array::Array as _;
    use arrow_array::cast::AsArray as _;
    let dim = list.value_length() as usize;
    let values = list
        .values()
        .as_primitive::<arrow_array::types::Float32Type>();
    let start = list.offset() * dim;
    (&values.values()[start..start + list.len() * dim], dim)
}

/// Names of the `action` elements (the fields of `snakefarm.GaitCommand` after its timestamp).
pub const ACTION_NAMES: [&str; 8] = [
    "amplitude_rad",
    "angular_frequency_rad_per_s",
    "phase_lag_rad",
    "offset_rad",
    "target_x_m",
    "target_y_m",
    "waypoint_index",
    "heading_error_rad",
];

/// The value of the `huggingface` schema metadata key: only the image column (datasets 3.6 breaks on more).
#[must_use]
pub fn huggingface_metadata() -> String {
    serde_json::json!({"info": {"features": {IMAGE: {"_type": "Image"}}}}).to_string()
}

/// `struct<bytes: binary, path: string>`, the Hugging Face `Image` storage type.
#[must_use]
pub fn image_type() -> arrow_schema::DataType {
    use arrow_schema::{DataType, Field};
    DataType::Struct(
        vec![
            Field::new("bytes", DataType::Binary, true),
            Field::new("path", DataType::Utf8, true),
        ]
        .into(),
    )
}

/// `fixed_size_list<float32>[len]` with a nullable `item` (what pyarrow writes).
#[must_use]
pub fn float_list_type(len: usize) -> arrow_schema::DataType {
    use arrow_schema::{DataType, Field};
    DataType::FixedSizeList(
        std::sync::Arc::new(Field::new("item", DataType::Float32, true)),
        i32::try_from(len).expect("invariant: vector columns are short"),
    )
}
