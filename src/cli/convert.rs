//! `snakefarm convert`: MCAP logs → a Parquet/Arrow dataset (report as JSON on stdout).

use std::path::PathBuf;

use anyhow::Context as _;
use snakefarm::convert::TimeSource;
use snakefarm::convert::mapping::{HorizonsSpec, Mapping};
use snakefarm::convert::{self, ConvertConfig, Profile, TopicMap, config};
use snakefarm::recording::rosbag2;

use super::{GlobalArgs, Outcome, usage};

/// Arguments of `snakefarm convert`.
#[derive(Debug, clap::Args)]
pub struct ConvertArgs {
    /// MCAP files, or directories whose `*.mcap` files are all converted, each its own recording. A rosbag2
    /// bag directory (one with a `metadata.yaml`) is one recording: its files are read in the order the
    /// `metadata.yaml` lists them, as one set of episodes.
    #[arg(required_unless_present = "print_mapping")]
    pub inputs: Vec<PathBuf>,
    /// The dataset directory to create. It must not exist; it appears only when the dataset is complete.
    #[arg(long, required_unless_present = "print_mapping")]
    pub out: Option<PathBuf>,
    /// Layout: `lerobot` (LeRobot v3.0 + card), `hf` (data/{split}-NNNNN-of-NNNNN.parquet only), or `arrow`
    /// (the LeRobot layout with Arrow IPC files).
    #[arg(long, value_enum, default_value = "lerobot")]
    pub profile: ProfileArg,
    /// Fraction of episodes that go to the validation split (by a hash of the episode uid).
    #[arg(long, default_value_t = 0.1, value_parser = super::values::fraction)]
    pub validation_fraction: f64,
    /// Camera topic: foxglove RawImage or CompressedImage (png, jpeg), or ROS sensor_msgs/Image (rgb8, bgr8,
    /// rgba8, bgra8, mono8, mono16; mono16 keeps its high byte) or sensor_msgs/CompressedImage (png, jpeg).
    /// Giving this or --pose-topic switches from our episode topics to a foreign log: then only the topics you
    /// name are used.
    #[arg(long)]
    pub image_topic: Option<String>,
    /// Head pose topic: foxglove PoseInFrame, PosesInFrame, FrameTransform or FrameTransforms, or ROS
    /// geometry_msgs/PoseStamped, PoseWithCovarianceStamped, TransformStamped, nav_msgs/Odometry or
    /// tf2_msgs/TFMessage. Planar x, y and the yaw of the quaternion are taken. With `/tf`, the transforms of
    /// `/tf_static` count too (a static one holds until `/tf` gives that frame).
    #[arg(long)]
    pub pose_topic: Option<String>,
    /// With a transform pose topic (FrameTransform(s), TFMessage): the child frame id to follow. Default: the
    /// first transform of each message.
    #[arg(long)]
    pub pose_child_frame: Option<String>,
    /// Link poses topic (PosesInFrame, or ROS geometry_msgs/PoseArray) of a foreign log.
    #[arg(long)]
    pub link_poses_topic: Option<String>,
    /// Joint states topic (JointStates, or ROS sensor_msgs/JointState: its `position`) of a foreign log.
    #[arg(long, visible_alias = "joints-topic")]
    pub joint_states_topic: Option<String>,
    /// With a sensor_msgs/JointState topic: the joints to take, comma separated, in this order, by the
    /// message's `name` (default: every joint in message order). Messages that carry only some of them
    /// update those (several publishers on one topic); frames before every named joint has a value are
    /// dropped and counted as `no_state`; a name that no message of the topic carries is an error.
    #[arg(long, value_delimiter = ',', value_name = "NAMES")]
    pub joint_names: Vec<String>,
    /// Command topic: its messages become `action`. A snakefarm.GaitCommand gives the gait's eight fields;
    /// any other message (ROS geometry_msgs/Twist on `/cmd_vel`, another protobuf or JSON message) is
    /// flattened like a --numeric-topic, its field paths written as the names of `action`.
    #[arg(long)]
    pub command_topic: Option<String>,
    /// A numeric topic (any protobuf, JSON or ROS message): every numeric field of its messages becomes one
    /// element of the float32 column `observation.<topic>` (`/imu/data` → `observation.imu.data`), joined like
    /// the pose. ROS messages are flattened in schema order (a std_msgs/Header is left out). Repeatable; works
    /// with our episodes, with --image-topic/--pose-topic and with --topics.
    #[arg(long = "numeric-topic", value_name = "TOPIC")]
    pub numeric_topics: Vec<String>,
    /// A TOML file with the topic mapping (keys: image, pose, pose_child_frame, link_poses, joint_states,
    /// `joint_names = ["a", "b"]`, command, `numeric = ["/a", "/b"]`, and `[[cameras]]` tables of `name` and
    /// `topic` for several cameras, one of them on `image`).
    #[arg(long, conflicts_with_all = ["image_topic", "pose_topic"])]
    pub topics: Option<PathBuf>,
    /// Frames per second of the output grid. Default: the fps in our episode metadata, else 20.
    #[arg(long, value_parser = super::values::at_least_one_u32)]
    pub fps: Option<u32>,
    /// Which clock messages are joined on: `log_time` (the MCAP record's, when the recorder received it) or
    /// `header_stamp` (the ROS message's header.stamp, when the sensor took it; a TFMessage's followed
    /// transform's). Messages without a header (protobuf, JSON, geometry_msgs/Twist, …) keep their log time.
    #[arg(long, value_enum, default_value = "log_time")]
    pub time_source: TimeSourceArg,
    /// How old (in milliseconds) a pose may be at a frame and still be joined. Default: one frame period.
    #[arg(long, value_parser = super::values::non_negative_f64)]
    pub tolerance_ms: Option<f64>,
    /// Horizons in frames, comma separated: each adds a `target.head_position.h{k}` column (head x, y k frames
    /// ahead). Frames without such a future are not written (counted as `no_future`).
    #[arg(long, value_delimiter = ',')]
    pub horizons: Vec<u32>,
    /// Cut each recording into episodes of this many seconds, dropping a gap of the largest horizon between
    /// consecutive episodes so that no target crosses into the next one.
    #[arg(long, value_parser = super::values::positive_f64)]
    pub episode_seconds: Option<f64>,
    /// Data files are closed before they pass this many megabytes (MiB).
    #[arg(long, default_value_t = 100, value_parser = super::values::at_least_one_u64)]
    pub max_file_mb: u64,
    /// Close a Parquet row group once it holds this many bytes of column data, the episode going on in the
    /// next row group of its file (default 64 MiB: the writer holds one row group in memory). For tests.
    #[arg(long, hide = true, value_parser = super::values::at_least_one_u64)]
    pub row_group_bytes: Option<u64>,
    /// The task text written to meta/tasks.parquet. Default: the mapping's `task`, else "crawl to the
    /// waypoints" for our episodes and "unspecified" for a mapping.
    #[arg(long)]
    pub task: Option<String>,
    /// zstd level of the Parquet pages (1 is pyarrow's default).
    #[arg(long, default_value_t = 1, value_parser = super::values::zstd_level)]
    pub zstd_level: i32,
    /// Also compress the PNG bytes with zstd at this level. Default: store them as they are (PNG is compressed
    /// already; zstd over it costs most of the Parquet encode time and saves ≈ 27 % on the peer's scene).
    #[arg(long, value_parser = super::values::zstd_level)]
    pub image_zstd_level: Option<i32>,
    /// Also write the columns `episode_uid` (the episode's stable id) and `sim_time_ns` (the source frame's log
    /// time) in every frame. Off by default: meta/episodes has the uid, and LeRobot's merge refuses a dataset
    /// whose features differ from the other's. Always on for `--profile hf` (it has no meta/episodes).
    #[arg(long)]
    pub frame_provenance: bool,
    /// A feature mapping (TOML; every key in docs/mapping.md): image topics → `observation.images.<name>`,
    /// numeric fields (ROS field paths, JointState names, TF child frames, protobuf/JSON fields) →
    /// `observation.state`, `action` or any `observation.*`, an action derived from the next state or its
    /// delta, the fps, tolerances, time source, task and how recordings are cut into episodes. A directory
    /// input (a rosbag2 bag) is one recording. The flags --fps, --tolerance-ms, --horizons, --episode-seconds,
    /// --episode-gap, --min-episode-seconds and --task override the file's keys.
    #[arg(long, conflicts_with_all = ["topics", "image_topic", "pose_topic", "pose_child_frame",
        "link_poses_topic", "joint_states_topic", "command_topic", "numeric_topics", "joint_names", "preset"])]
    pub mapping: Option<PathBuf>,
    /// A built-in mapping. `snake` (the default): our own episodes, converted by the snake converter exactly
    /// as without this flag; `--print-mapping` shows it as a mapping file.
    #[arg(long, value_enum)]
    pub preset: Option<PresetArg>,
    /// Print the resolved mapping (the --mapping file with the flags applied, or the snake preset's equivalent
    /// mapping) as TOML and exit. A printed mapping converts to the same dataset.
    #[arg(long)]
    pub print_mapping: bool,
    /// With --mapping: cut episodes where no mapped message arrives for longer than this many seconds
    /// (`[episodes] gap_s`).
    #[arg(long, value_parser = super::values::positive_f64, requires = "mapping")]
    pub episode_gap: Option<f64>,
    /// With --mapping: drop episodes shorter than this many seconds, counted in the report as
    /// `short_episodes` (`[episodes] min_seconds`).
    #[arg(long, value_parser = super::values::non_negative_f64, requires = "mapping")]
    pub min_episode_seconds: Option<f64>,
    /// Worker threads (input files are converted in parallel). Default: the number of CPUs.
    #[arg(long, short = 'j', value_parser = super::values::at_least_one)]
    pub jobs: Option<usize>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum PresetArg {
    Snake,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum TimeSourceArg {
    #[value(name = "log_time")]
    LogTime,
    #[value(name = "header_stamp")]
    HeaderStamp,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ProfileArg {
    Lerobot,
    Hf,
    Arrow,
}

/// The recordings: files as given, directories searched recursively for `*.mcap` files as `inspect` does,
/// except that a rosbag2 bag directory (with a `metadata.yaml`) is one recording, kept as the directory (its
/// files are listed, and checked, here).
fn expand_inputs(inputs: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    // A bag directory is one recording: kept as the directory, its files listed (and checked) here.
    let mut bag_whole = |dir: &std::path::Path, out: &mut Vec<PathBuf>| -> anyhow::Result<bool> {
        if !rosbag2::is_bag(dir) {
            return Ok(false);
        }
        rosbag2::bag_files(dir).map_err(usage)?;
        out.push(dir.to_owned());
        Ok(true)
    };
    let mut out = Vec::new();
    for p in inputs {
        super::require_input(p)?;
        if p.is_dir() {
            super::inspect::walk_mcap(p, &mut out, &mut bag_whole)?;
        } else {
            out.push(p.clone());
        }
    }
    if out.is_empty() {
        return Err(usage(anyhow::anyhow!("no MCAP files found")));
    }
    out.sort();
    out.dedup();
    // A file given on its own that is also part of a bag given as a directory would be read twice.
    let bags: Vec<PathBuf> = out.iter().filter(|p| p.is_dir()).cloned().collect();
    if let Some(f) = out
        .iter()
        .find(|f| f.is_file() && f.parent().is_some_and(|d| bags.iter().any(|b| b == d)))
    {
        return Err(usage(anyhow::anyhow!(
            "{} is part of the rosbag2 bag {} given too",
            f.display(),
            f.parent()
                .map_or_else(String::new, |d| d.display().to_string())
        )));
    }
    Ok(out)
}

impl ConvertArgs {
    /// The validated library config: the snake converter's, or with --mapping the mapping's.
    pub fn to_config(&self) -> anyhow::Result<ConvertConfig> {
        let cfg = self.snake_config()?;
        match &self.mapping {
            None => Ok(cfg),
            Some(path) => self.mapped_config(cfg, path),
        }
    }

    /// The resolved mapping as TOML (`--print-mapping`).
    pub fn mapping_toml(cfg: &ConvertConfig) -> String {
        if let Some(m) = &cfg.mapping {
            return m.to_toml();
        }
        let mut m = Mapping::snake(&cfg.topics);
        if m.snake_topics().as_ref() != Some(&cfg.topics) {
            // A `--topics` file whose cameras are not in name order, or whose grid camera is neither the one
            // on /camera/image nor the first: a mapping holds the cameras in name order and no grid.
            tracing::warn!(
                "the printed mapping puts the cameras in name order on the grid of {}; the --topics file's order or grid camera differ",
                m.snake_topics()
                    .map_or_else(|| cfg.topics.image.clone(), |t| t.image)
            );
        }
        m.fps = cfg.fps;
        m.task = Some(cfg.task.clone());
        m.time = (cfg.time_source == TimeSource::HeaderStamp).then_some(TimeSource::HeaderStamp);
        m.tolerance_ms = cfg.tolerance_ms;
        m.episodes.seconds = cfg.episode_seconds;
        if !cfg.horizons.is_empty() {
            m.horizons = Some(HorizonsSpec {
                of: convert::mapping::SNAKE_HORIZONS_OF.to_owned(),
                frames: cfg.horizons.clone(),
            });
        }
        m.to_toml()
    }

    /// `cfg` with the mapping file at `path` (and the flags that override its keys) applied.
    fn mapped_config(
        &self,
        mut cfg: ConvertConfig,
        path: &std::path::Path,
    ) -> anyhow::Result<ConvertConfig> {
        let text = fs_err::read_to_string(path).map_err(usage)?;
        let mut m = Mapping::parse(path, &text).map_err(usage)?;
        let horizons = |m: &Mapping| {
            let mut h = m
                .horizons
                .as_ref()
                .map(|h| h.frames.clone())
                .unwrap_or_default();
            h.sort_unstable();
            h.dedup();
            h
        };
        if let Some(topics) = m.snake_topics().filter(|_| m.is_snake()) {
            topics.check_numeric().map_err(usage)?;
            cfg.topics = topics;
            if m.time == Some(TimeSource::HeaderStamp) {
                cfg.time_source = TimeSource::HeaderStamp;
            }
            cfg.fps = self.fps.or(m.fps);
            cfg.tolerance_ms = self.tolerance_ms.or(m.tolerance_ms);
            cfg.episode_seconds = self.episode_seconds.or(m.episodes.seconds);
            if self.horizons.is_empty() {
                cfg.horizons = horizons(&m);
            }
            cfg.task = self
                .task
                .clone()
                .or(m.task)
                .unwrap_or_else(|| config::DEFAULT_TASK.to_owned());
            return Ok(cfg);
        }
        m.fps = Some(self.fps.or(m.fps).unwrap_or(config::DEFAULT_FPS));
        if matches!(self.time_source, TimeSourceArg::HeaderStamp) {
            m.time = Some(TimeSource::HeaderStamp);
        }
        if self.tolerance_ms.is_some() {
            m.tolerance_ms = self.tolerance_ms;
        }
        let e = &mut m.episodes;
        e.seconds = self.episode_seconds.or(e.seconds);
        e.gap_s = self.episode_gap.or(e.gap_s);
        e.min_seconds = self.min_episode_seconds.or(e.min_seconds);
        if self.task.is_some() {
            m.task.clone_from(&self.task);
            m.task_topic = None;
        }
        if !self.horizons.is_empty() {
            m.horizons = Some(HorizonsSpec {
                of: m
                    .horizons
                    .take()
                    .map_or_else(|| "observation.state".to_owned(), |h| h.of),
                frames: self.horizons.clone(),
            });
        }
        m.check().map_err(|(key, what)| {
            usage(anyhow::anyhow!(
                "{} (with the flags applied): {key}: {what}",
                path.display()
            ))
        })?;
        cfg.fps = m.fps;
        cfg.tolerance_ms = m.tolerance_ms;
        cfg.horizons = horizons(&m);
        cfg.episode_seconds = m.episodes.seconds;
        cfg.task = m
            .task
            .clone()
            .unwrap_or_else(|| convert::mapping::DEFAULT_MAPPED_TASK.to_owned());
        cfg.mapping = Some(m);
        Ok(cfg)
    }

    /// The snake converter's config (our episodes, --topics, --image-topic, …).
    fn snake_config(&self) -> anyhow::Result<ConvertConfig> {
        if !(0.0..1.0).contains(&self.validation_fraction) {
            return Err(usage(anyhow::anyhow!(
                "--validation-fraction must be in [0, 1)"
            )));
        }
        if self.fps == Some(0) {
            return Err(usage(anyhow::anyhow!("--fps must be positive")));
        }
        if self
            .episode_seconds
            .is_some_and(|s| s <= 0.0 || !s.is_finite())
        {
            return Err(usage(anyhow::anyhow!("--episode-seconds must be positive")));
        }
        let mut topics = if let Some(path) = &self.topics {
            let text = fs_err::read_to_string(path)?;
            toml::from_str::<TopicMap>(&text)
                .map_err(|e| usage(anyhow::anyhow!("{}: {e}", path.display())))?
        } else if self.image_topic.is_some() || self.pose_topic.is_some() {
            let ours = TopicMap::snakefarm();
            TopicMap {
                image: self.image_topic.clone().unwrap_or(ours.image),
                pose: self.pose_topic.clone().unwrap_or(ours.pose),
                pose_child_frame: self.pose_child_frame.clone(),
                link_poses: self.link_poses_topic.clone(),
                joint_states: self.joint_states_topic.clone(),
                joint_names: Vec::new(),
                command: self.command_topic.clone(),
                numeric: Vec::new(),
                cameras: Vec::new(),
            }
        } else {
            TopicMap::snakefarm()
        };
        for t in &self.numeric_topics {
            if !topics.numeric.contains(t) {
                topics.numeric.push(t.clone());
            }
        }
        if !self.joint_names.is_empty() {
            topics.joint_names.clone_from(&self.joint_names);
        }
        if !topics.joint_names.is_empty() && topics.joint_states.is_none() {
            return Err(usage(anyhow::anyhow!(
                "--joint-names (joint_names) needs a joint states topic (--joint-states-topic, joint_states)"
            )));
        }
        if let Some(dup) = topics
            .joint_names
            .iter()
            .enumerate()
            .find(|(i, n)| n.is_empty() || topics.joint_names[..*i].contains(n))
        {
            return Err(usage(anyhow::anyhow!(
                "--joint-names: {:?} is empty or given twice",
                dup.1
            )));
        }
        topics.check_numeric().map_err(usage)?;
        topics
            .check_cameras()
            .map_err(|e| usage(anyhow::anyhow!("{e}")))?;
        // --print-mapping needs no input; given one, it shows that input's cameras.
        let inputs = if self.print_mapping && self.inputs.is_empty() {
            Vec::new()
        } else {
            expand_inputs(&self.inputs)?
        };
        // Our episodes from a run with several cameras: one `observation.images.<name>` column each.
        if topics == TopicMap::snakefarm()
            && let Some(first) = inputs.first()
        {
            topics.cameras = convert::detect_cameras(first);
        }
        let mut horizons = self.horizons.clone();
        horizons.sort_unstable();
        horizons.dedup();
        Ok(ConvertConfig {
            inputs,
            out: self.out.clone().unwrap_or_default(),
            profile: match self.profile {
                ProfileArg::Lerobot => Profile::Lerobot,
                ProfileArg::Hf => Profile::Hf,
                ProfileArg::Arrow => Profile::Arrow,
            },
            topics,
            fps: self.fps,
            time_source: match self.time_source {
                TimeSourceArg::LogTime => TimeSource::LogTime,
                TimeSourceArg::HeaderStamp => TimeSource::HeaderStamp,
            },
            tolerance_ms: self.tolerance_ms,
            horizons,
            episode_seconds: self.episode_seconds,
            validation_fraction: self.validation_fraction,
            max_file_bytes: self.max_file_mb.max(1) * 1024 * 1024,
            task: self
                .task
                .clone()
                .unwrap_or_else(|| config::DEFAULT_TASK.to_owned()),
            zstd_level: self.zstd_level,
            image_zstd_level: self.image_zstd_level,
            frame_provenance: self.frame_provenance,
            row_group_bytes: self.row_group_bytes,
            mapping: None,
        })
    }
}

pub fn run(args: ConvertArgs, global: &GlobalArgs) -> anyhow::Result<Outcome> {
    let cfg = args.to_config()?;
    if args.print_mapping {
        print!("{}", ConvertArgs::mapping_toml(&cfg));
        return Ok(Outcome::Ok);
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.jobs.unwrap_or(0))
        .build()
        .context("cannot start the worker pool")?;
    let bar = super::progress_bar(global, 0, "frames");
    bar.set_length(0);
    bar.set_message("convert");
    let on_rows = |n: u64| bar.inc(n);
    let report = pool.install(|| convert::convert(&cfg, &on_rows));
    bar.finish_and_clear();
    let report = match report {
        Err(e @ convert::ConvertError::BadDataset { .. }) => return Err(usage(e)),
        other => other.with_context(|| format!("converting into {}", cfg.out.display()))?,
    };
    super::emit(global, &serde_json::to_string_pretty(&report)?);
    let c = &report.counts;
    tracing::info!(
        frames = report.frames,
        episodes = report.episodes,
        resampled = c.resampled,
        no_state = c.no_state,
        no_future = c.no_future,
        in_gap = c.in_gap,
        held = c.held,
        "wrote {}",
        report.out.display()
    );
    if report.data_dropped() {
        for (path, d) in &report.damaged_inputs {
            tracing::warn!(
                "{path}: damaged at byte offset {}: {}; read past it ({} damaged spans, {} messages lost)",
                d.offset,
                d.error,
                d.spans.len(),
                d.messages_dropped + d.messages_unaccounted
            );
        }
        if c.no_state > 0 {
            let by_topic: Vec<String> = report
                .no_state_by_topic
                .iter()
                .map(|(topic, n)| format!("{topic}: {n}"))
                .collect();
            tracing::warn!(
                "{} frames had no state value (pose, joints, numeric, …) within the tolerance and were dropped ({})",
                c.no_state,
                by_topic.join(", ")
            );
        }
        return Ok(Outcome::DataDropped);
    }
    Ok(Outcome::Ok)
}
