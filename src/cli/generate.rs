//! `snakefarm generate`: preset → `--config` TOML → flags, validated into a `GenerateConfig`, then the farm.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::Context as _;
use snakefarm::recording::writer::ImageEncoding;
use snakefarm::sim::contact;
use snakefarm::sim::farm::{self, FarmError, GenerateConfig, Preset, Shard};
use snakefarm::sim::rig::{CameraKind, CameraSpec};

use super::{GlobalArgs, Outcome, progress_bar, usage};

/// Simulate snake-robot episodes and write one MCAP file per episode into `--out`, plus `manifest.json`.
///
/// Settings are layered: the preset, then the `--config` TOML file (any subset of the keys that `manifest.json`
/// shows under "config"), then the flags below. The same settings and seed give byte-identical files whatever
/// `--jobs` is and however the run is sharded. Files are written under a temporary name and renamed when
/// complete; rerunning an interrupted command finishes only what is missing.
///
/// Domain randomisation (the `[randomisation]` section: appearance, camera, scene, physics) is off unless
/// asked for; each group's values are drawn per episode from the episode's seed and recorded in the episode's
/// metadata under `rand.*`. `--print-config` shows every range. More cameras (`[[cameras]]` or `--cameras`)
/// write their own topics, `/camera/<name>/image`.
#[derive(Debug, clap::Args)]
#[command(args_override_self = true)]
pub struct GenerateArgs {
    /// Output directory. Created if missing; if it holds a run already, it must be the same config and shard.
    /// Needed unless only `--print-config` or `--contact-sheet` is asked for.
    #[arg(long, short, required_unless_present_any = ["print_config", "contact_sheet"])]
    pub out: Option<PathBuf>,
    /// Starting point of the settings: `quick` (16 episodes × 600 frames), `paper` (48 × 3000 = 144,000
    /// frames at 20 fps, 128×128, as in the paper) or `randomised` (256 × 300 frames with every randomisation
    /// group on: a sim-to-real set).
    #[arg(long, value_enum, default_value = "quick")]
    pub preset: PresetArg,
    /// A TOML file with any subset of the settings (unknown keys are an error).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Episodes in the whole run (all shards together).
    #[arg(long, value_parser = super::values::episodes)]
    pub episodes: Option<u64>,
    /// Camera frames per episode.
    #[arg(long, value_parser = super::values::frames_per_episode)]
    pub frames_per_episode: Option<u64>,
    /// The run seed (an unsigned integer); each episode's seed is derived from it and the episode index.
    #[arg(long)]
    pub seed: Option<u64>,
    /// How camera frames are stored: `raw` (foxglove.RawImage rgb8, smallest in zstd chunks) or `png`
    /// (foxglove.CompressedImage).
    #[arg(long, value_enum)]
    pub image_encoding: Option<ImageEncodingArg>,
    /// Camera image width in pixels.
    #[arg(long, value_parser = super::values::at_least_one_u32)]
    pub width: Option<u32>,
    /// Camera image height in pixels.
    #[arg(long, value_parser = super::values::at_least_one_u32)]
    pub height: Option<u32>,
    /// Number of links of the snake.
    #[arg(long)]
    pub links: Option<u32>,
    /// Turn randomisation groups on, comma-separated: `appearance` (floor and wall colours and textures, robot
    /// colours, light, sensor noise and blur), `camera` (pose and field of view), `scene` (distractor objects),
    /// `physics` (friction, link mass, joint gains), or `all`. Their ranges come from the preset and `--config`.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub randomise: Vec<RandomiseArg>,
    /// The cameras, comma-separated kinds, each named after its kind: `overhead` (always needed; today's
    /// camera on /camera/image), `oblique` (across the arena), `head` (carried by the head).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub cameras: Vec<CameraArg>,
    /// Number of distractor objects per episode (turns the scene group on), e.g. `3` or a range `1..4`.
    #[arg(long, value_parser = parse_count_range)]
    pub distractors: Option<[u32; 2]>,
    /// Standard deviation of the per-frame camera shift in pixels (0: none); needs the camera group.
    #[arg(long)]
    pub camera_jitter_px: Option<f64>,
    /// Write a contact sheet to this PNG file: the first frame of each of the first 16 episodes in a 4-column
    /// grid, every camera side by side, to see what the randomisation ranges do. Without `--out` nothing else is
    /// generated.
    #[arg(long, value_name = "FILE")]
    pub contact_sheet: Option<PathBuf>,
    /// Worker threads (the rayon pool). Defaults to the number of CPUs. Does not change the output.
    #[arg(long, short, value_parser = super::values::at_least_one)]
    pub jobs: Option<usize>,
    /// This machine's shard: generate only the episodes i with i % shard-count == shard-index.
    #[arg(long, default_value_t = 0, requires = "shard_count")]
    pub shard_index: u64,
    /// Number of shards the run is split into (one per machine or job).
    #[arg(long, default_value_t = 1, value_parser = super::values::at_least_one_u64)]
    pub shard_count: u64,
    /// Print the resolved config as TOML to stdout and exit without generating.
    #[arg(long)]
    pub print_config: bool,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum PresetArg {
    Quick,
    Paper,
    Randomised,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RandomiseArg {
    Appearance,
    Camera,
    Scene,
    Physics,
    All,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CameraArg {
    Overhead,
    Oblique,
    Head,
}

/// `N` or `MIN..MAX` (inclusive).
fn parse_count_range(text: &str) -> Result<[u32; 2], String> {
    let parse = |t: &str| {
        t.trim()
            .parse::<u32>()
            .map_err(|e| format!("{t:?} is not a count: {e}"))
    };
    match text.split_once("..") {
        Some((lo, hi)) => Ok([parse(lo)?, parse(hi.trim_start_matches('='))?]),
        None => parse(text).map(|n| [n, n]),
    }
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ImageEncodingArg {
    Raw,
    Png,
}

/// Resolves preset, config file and flags into one config.
pub fn resolve_config(args: &GenerateArgs) -> anyhow::Result<GenerateConfig> {
    let preset = match args.preset {
        PresetArg::Quick => Preset::Quick,
        PresetArg::Paper => Preset::Paper,
        PresetArg::Randomised => Preset::Randomised,
    };
    let mut config = GenerateConfig::preset(preset);
    if let Some(path) = &args.config {
        config = layer_toml(&config, path).map_err(usage)?;
    }
    if let Some(v) = args.episodes {
        config.episodes = v;
    }
    if let Some(v) = args.frames_per_episode {
        config.frames_per_episode = v;
    }
    if let Some(v) = args.seed {
        config.seed = v;
    }
    if let Some(v) = args.image_encoding {
        config.mcap.image_encoding = match v {
            ImageEncodingArg::Raw => ImageEncoding::Raw,
            ImageEncodingArg::Png => ImageEncoding::Png,
        };
    }
    if let Some(v) = args.width {
        config.sim.camera.width_px = v;
    }
    if let Some(v) = args.height {
        config.sim.camera.height_px = v;
    }
    if let Some(v) = args.links {
        config.sim.snake.links = v;
    }
    let r = &mut config.randomisation;
    for group in &args.randomise {
        let all = *group == RandomiseArg::All;
        r.appearance.enabled |= all || *group == RandomiseArg::Appearance;
        r.camera.enabled |= all || *group == RandomiseArg::Camera;
        r.scene.enabled |= all || *group == RandomiseArg::Scene;
        r.physics.enabled |= all || *group == RandomiseArg::Physics;
    }
    if let Some(count) = args.distractors {
        r.scene.enabled = true;
        r.scene.count = count;
    }
    if let Some(v) = args.camera_jitter_px {
        r.camera.jitter_px = v;
    }
    if !args.cameras.is_empty() {
        config.cameras = args
            .cameras
            .iter()
            .map(|kind| match kind {
                CameraArg::Overhead => CameraSpec::of_kind("overhead", CameraKind::Overhead),
                CameraArg::Oblique => CameraSpec::of_kind("oblique", CameraKind::Oblique),
                CameraArg::Head => CameraSpec::of_kind("head", CameraKind::Head),
            })
            .collect();
    }
    config.validate().map_err(usage)?;
    Ok(config)
}

/// Deep-merges the tables of a TOML file over `base` and deserializes the result (unknown keys are errors).
fn layer_toml(base: &GenerateConfig, path: &Path) -> anyhow::Result<GenerateConfig> {
    let text = fs_err::read_to_string(path)?;
    let file: toml::Table =
        toml::from_str(&text).with_context(|| format!("invalid TOML in {}", path.display()))?;
    let mut merged = toml::Table::try_from(base).context("invariant: the config serializes")?;
    merge_tables(&mut merged, file);
    toml::Value::Table(merged)
        .try_into()
        .with_context(|| format!("invalid config in {}", path.display()))
}

fn merge_tables(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// The config as TOML with every section shown, also those left at their defaults (which the config's own
/// serialization leaves out so that old runs keep their bytes).
fn full_toml(config: &GenerateConfig) -> anyhow::Result<String> {
    let mut table = toml::Table::try_from(config).context("cannot render the config")?;
    if !table.contains_key("randomisation") {
        table.insert(
            "randomisation".to_owned(),
            toml::Value::try_from(&config.randomisation).context("cannot render the config")?,
        );
    }
    if !table.contains_key("cameras") {
        table.insert(
            "cameras".to_owned(),
            toml::Value::try_from(&config.cameras).context("cannot render the config")?,
        );
    }
    toml::to_string(&table).context("cannot render the config")
}

pub fn run(args: GenerateArgs, global: &GlobalArgs) -> anyhow::Result<Outcome> {
    let config = resolve_config(&args)?;
    if args.print_config {
        print!("{}", full_toml(&config)?);
        return Ok(Outcome::Ok);
    }
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from));
    if jobs == 0 {
        return Err(usage(anyhow::anyhow!("--jobs must be at least 1")));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .thread_name(|i| format!("farm-{i}"))
        .build()
        .context("cannot start the worker pool")?;
    if let Some(path) = &args.contact_sheet {
        let size = pool
            .install(|| contact::write_contact_sheet(&config, path))
            .with_context(|| format!("cannot write the contact sheet {}", path.display()))?;
        tracing::info!(
            path = %path.display(),
            episodes = size.episodes,
            width_px = size.width_px,
            height_px = size.height_px,
            "contact sheet written"
        );
    }
    let Some(out) = args.out.clone() else {
        return Ok(Outcome::Ok);
    };
    let shard = Shard {
        index: args.shard_index,
        count: args.shard_count,
    };
    shard.validate().map_err(usage)?;
    // A directory that cannot be written is a failure (exit 1) as in every verb, not a usage error.
    check_writable(&out)?;

    let shard_frames = shard.episodes(config.episodes).count() as u64 * config.frames_per_episode;
    let bar = progress_bar(global, shard_frames, "frames");
    bar.set_message("generating");
    tracing::info!(
        episodes = config.episodes,
        frames_per_episode = config.frames_per_episode,
        seed = config.seed,
        jobs,
        shard = %format!("{}/{}", shard.index, shard.count),
        out = %out.display(),
        "generate"
    );
    let cancel = AtomicBool::new(false);
    let started = Instant::now();
    let on_frames = |n: u64| bar.inc(n);
    let result = pool.install(|| farm::generate(&config, shard, &out, &on_frames, &cancel));
    bar.finish_and_clear();
    let summary = match result {
        Ok(summary) => summary,
        Err(err @ (FarmError::DifferentRun { .. } | FarmError::ForeignDirectory { .. })) => {
            return Err(usage(err));
        }
        Err(FarmError::Episodes {
            failed,
            total,
            first,
            all,
        }) => {
            for err in all {
                tracing::error!("{:#}", anyhow::Error::new(err));
            }
            return Err(
                anyhow::Error::new(*first).context(format!("{failed}/{total} episodes failed"))
            );
        }
        Err(err) => return Err(err.into()),
    };
    let secs = started.elapsed().as_secs_f64();
    tracing::info!(
        generated = summary.generated,
        skipped = summary.skipped,
        frames = summary.frames_generated,
        seconds = format!("{secs:.2}"),
        frames_per_s = format!("{:.0}", summary.frames_generated as f64 / secs.max(1e-9)),
        manifest = %summary.manifest.display(),
        "done"
    );
    Ok(Outcome::Ok)
}

/// Creates the output directory and checks a file can be created in it, so that a bad `--out` is reported as
/// such before any work.
fn check_writable(dir: &Path) -> anyhow::Result<()> {
    if dir.exists() && !dir.is_dir() {
        return Err(usage(anyhow::anyhow!(
            "--out {} exists and is not a directory",
            dir.display()
        )));
    }
    fs_err::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let probe = dir.join(".snakefarm-write-test");
    fs_err::write(&probe, b"").with_context(|| format!("cannot write {}", dir.display()))?;
    fs_err::remove_file(&probe)?;
    Ok(())
}
