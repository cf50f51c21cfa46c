//! `snakefarm generate`: preset → `--config` TOML → flags, validated into a `GenerateConfig`, then the farm.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::Context as _;
use snakefarm::recording::writer::ImageEncoding;
use snakefarm::sim::farm::{self, FarmError, GenerateConfig, Preset, Shard};

use super::{GlobalArgs, Outcome, progress_bar, usage};

/// Simulate snake-robot episodes and write one MCAP file per episode into `--out`, plus `manifest.json`.
///
/// Settings are layered: the preset, then the `--config` TOML file (any subset of the keys that `manifest.json`
/// shows under "config"), then the flags below. The same settings and seed give byte-identical files whatever
/// `--jobs` is and however the run is sharded. Files are written under a temporary name and renamed when
/// complete; rerunning an interrupted command finishes only what is missing.
#[derive(Debug, clap::Args)]
#[command(args_override_self = true)]
pub struct GenerateArgs {
    /// Output directory. Created if missing; if it holds a run already, it must be the same config and shard.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Starting point of the settings: `quick` (16 episodes × 600 frames) or `paper` (48 × 3000 = 144,000
    /// frames at 20 fps, 128×128, as in the paper).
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

pub fn run(args: GenerateArgs, global: &GlobalArgs) -> anyhow::Result<Outcome> {
    let config = resolve_config(&args)?;
    if args.print_config {
        print!(
            "{}",
            toml::to_string(&config).context("cannot render the config")?
        );
        return Ok(Outcome::Ok);
    }
    let shard = Shard {
        index: args.shard_index,
        count: args.shard_count,
    };
    shard.validate().map_err(usage)?;
    // A directory that cannot be written is a failure (exit 1) as in every verb, not a usage error.
    check_writable(&args.out)?;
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

    let shard_frames = shard.episodes(config.episodes).count() as u64 * config.frames_per_episode;
    let bar = progress_bar(global, shard_frames, "frames");
    bar.set_message("generating");
    tracing::info!(
        episodes = config.episodes,
        frames_per_episode = config.frames_per_episode,
        seed = config.seed,
        jobs,
        shard = %format!("{}/{}", shard.index, shard.count),
        out = %args.out.display(),
        "generate"
    );
    let cancel = AtomicBool::new(false);
    let started = Instant::now();
    let on_frames = |n: u64| bar.inc(n);
    let result = pool.install(|| farm::generate(&config, shard, &args.out, &on_frames, &cancel));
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
    fs_err::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let probe = dir.join(".snakefarm-write-test");
    fs_err::write(&probe, b"").with_context(|| format!("cannot write {}", dir.display()))?;
    fs_err::remove_file(&probe)?;
    Ok(())
}
