//! Farm: a generation config → one MCAP file per episode in an output directory, episodes in parallel on the
//! caller's rayon pool, each written under a temporary name and renamed when complete, plus `manifest.json`.
//!
//! Every episode depends only on the config and its index, so the bytes of each file are the same whatever the
//! pool size and however the run is sharded. A rerun of the same config skips the episodes already on disk.

use std::collections::BTreeMap;
use std::io::{BufWriter, Read as _, Write as _};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use rand::{RngCore as _, SeedableRng as _};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::Digest as _;

use crate::recording::writer::{ChunkCompression, EpisodeWriter, McapOptions, WriteError};
use crate::schema::frame::FrameState;
use crate::schema::topics::metadata_keys;
use crate::sim::config::SimConfig;
use crate::sim::domain::RandomisationConfig;
use crate::sim::draws::EpisodeDraws;
use crate::sim::error::SimError;
use crate::sim::rig::{self, CameraSpec, default_cameras, is_default_cameras};
use crate::sim::views::EpisodeViews;

/// Name of the manifest in the output directory.
pub(crate) const MANIFEST_FILE: &str = "manifest.json";
/// Suffix of files being written; they get their final name only when complete.
const PARTIAL_SUFFIX: &str = ".partial";

/// The most episodes one run may have (a million 30-second episodes is 8,000 hours; the run's index list is
/// allocated up front).
pub const MAX_EPISODES: u64 = 1_000_000;
/// The most frames one episode may have (14 hours at 20 fps).
pub const MAX_FRAMES_PER_EPISODE: u64 = 1_000_000;
/// Frames between progress reports (and checks of the cancel flag).
const PROGRESS_EVERY: u64 = 50;

/// Everything that determines the bytes of a run's files. Written into every MCAP file and the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GenerateConfig {
    /// Episodes in the whole run (all shards together).
    pub episodes: u64,
    /// Camera frames per episode (frame 0 is the start pose).
    pub frames_per_episode: u64,
    /// The run seed; each episode's seed is derived from it and the episode index.
    pub seed: u64,
    /// The simulation: arena, snake, gait, physics, camera.
    pub sim: SimConfig,
    /// The MCAP container: image encoding, zstd level, chunk size.
    pub mcap: McapOptions,
    /// Domain randomisation, drawn per episode (every group off by default; not serialized then).
    #[serde(skip_serializing_if = "RandomisationConfig::is_default")]
    pub randomisation: RandomisationConfig,
    /// The cameras, each on its own topic (default: today's overhead camera only; not serialized then).
    #[serde(skip_serializing_if = "is_default_cameras_vec")]
    pub cameras: Vec<CameraSpec>,
}

// serde's skip_serializing_if hands over `&Vec<_>`.
#[allow(clippy::ptr_arg)]
fn is_default_cameras_vec(cameras: &Vec<CameraSpec>) -> bool {
    is_default_cameras(cameras)
}

impl Default for GenerateConfig {
    fn default() -> Self {
        Self::preset(Preset::Quick)
    }
}

/// Named starting points for a config.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// 16 episodes × 600 frames (30 s each) at 20 fps, 128×128: a quick run of a few seconds.
    Quick,
    /// The paper's 2 hours at 20 fps, 128×128: 48 episodes × 3000 frames = 144,000 frames.
    Paper,
    /// A sim-to-real set: 256 episodes × 300 frames (15 s) with every randomisation group on
    /// ([`RandomisationConfig::randomised`]): textures, colours, light, sensor noise and blur, camera pose and
    /// jitter, distractor objects, physics.
    Randomised,
}

impl GenerateConfig {
    /// The config of a preset.
    #[must_use]
    pub fn preset(preset: Preset) -> Self {
        let (episodes, frames_per_episode) = match preset {
            Preset::Quick => (16, 600),
            Preset::Paper => (48, 3000),
            Preset::Randomised => (256, 300),
        };
        let randomisation = match preset {
            Preset::Quick | Preset::Paper => RandomisationConfig::default(),
            Preset::Randomised => RandomisationConfig::randomised(),
        };
        Self {
            episodes,
            frames_per_episode,
            seed: 0,
            sim: SimConfig::default(),
            mcap: McapOptions::default(),
            randomisation,
            cameras: default_cameras(),
        }
    }

    /// Every problem with the config at once (checked before anything is allocated or written).
    pub fn validate(&self) -> Result<(), FarmError> {
        let mut problems = Vec::new();
        if !(1..=MAX_EPISODES).contains(&self.episodes) {
            problems.push(format!(
                "episodes: must be in 1..={MAX_EPISODES}, got {}",
                self.episodes
            ));
        }
        if !(1..=MAX_FRAMES_PER_EPISODE).contains(&self.frames_per_episode) {
            problems.push(format!(
                "frames_per_episode: must be in 1..={MAX_FRAMES_PER_EPISODE}, got {}",
                self.frames_per_episode
            ));
        }
        if !(1..=19).contains(&self.mcap.zstd_level) {
            problems.push(format!(
                "mcap.zstd_level: must be in 1..=19, got {}",
                self.mcap.zstd_level
            ));
        }
        if !(4096..=1 << 30).contains(&self.mcap.chunk_size_bytes) {
            problems.push(format!(
                "mcap.chunk_size_bytes: must be in 4096..=1073741824, got {}",
                self.mcap.chunk_size_bytes
            ));
        }
        match self.sim.validate() {
            Ok(()) => {}
            Err(SimError::InvalidConfig { problems: sim }) => {
                problems.extend(sim.iter().map(|p| format!("sim.{p}")));
            }
            Err(other) => problems.push(other.to_string()),
        }
        let mut more = Vec::new();
        self.randomisation.check(&mut more);
        rig::check(&self.cameras, &mut more);
        problems.extend(more.iter().map(ToString::to_string));
        if problems.is_empty() {
            Ok(())
        } else {
            Err(FarmError::InvalidConfig { problems })
        }
    }

    /// A short digest of the config (hex), part of every episode's stable id.
    #[must_use]
    pub fn digest(&self) -> String {
        let json = serde_json::to_vec(self).expect("invariant: the config serializes to JSON");
        hex::encode(&sha2::Sha256::digest(&json)[..4])
    }

    /// The seed of episode `episode_index`: stream `episode_index` of a ChaCha8 generator seeded with the run
    /// seed, so it depends on nothing but the two numbers.
    #[must_use]
    pub fn episode_seed(&self, episode_index: u64) -> u64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(episode_index);
        rng.next_u64()
    }

    /// The stable id of an episode: config digest, run seed and index, e.g. `1a2b3c4d-s7-e000003`.
    #[must_use]
    pub fn episode_uid(&self, episode_index: u64) -> String {
        format!("{}-s{}-e{episode_index:06}", self.digest(), self.seed)
    }

    /// Total frames of the run.
    #[must_use]
    pub fn total_frames(&self) -> u64 {
        self.episodes * self.frames_per_episode
    }
}

/// Which part of a run one machine generates: episodes `i` with `i % count == index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl Default for Shard {
    fn default() -> Self {
        Self { index: 0, count: 1 }
    }
}

impl Shard {
    /// Checks `index < count`.
    pub fn validate(self) -> Result<(), FarmError> {
        if self.count == 0 || self.index >= self.count {
            return Err(FarmError::InvalidShard {
                index: self.index,
                count: self.count,
            });
        }
        Ok(())
    }

    /// The episode indices of this shard, ascending.
    pub fn episodes(self, total: u64) -> impl Iterator<Item = u64> {
        (self.index..total).step_by(self.count as usize)
    }
}

/// Errors of the farm.
#[derive(Debug, thiserror::Error)]
pub enum FarmError {
    #[error("invalid generate config:\n  {}", problems.join("\n  "))]
    InvalidConfig { problems: Vec<String> },
    #[error("invalid shard {index}/{count}: need --shard-index < --shard-count")]
    InvalidShard { index: u64, count: u64 },
    #[error(
        "{dir} already holds a run with a different config or shard ({field} differs); use another --out or remove it"
    )]
    DifferentRun { dir: PathBuf, field: &'static str },
    #[error(
        "{dir} is not empty and holds no {MANIFEST_FILE}: refusing to mix snakefarm episodes with other files"
    )]
    ForeignDirectory { dir: PathBuf },
    #[error("cannot read manifest {path}")]
    BadManifest {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("I/O error")]
    Io(#[from] std::io::Error),
    #[error("simulation of episode {episode_index} failed")]
    Sim {
        episode_index: u64,
        #[source]
        source: SimError,
    },
    #[error("writing episode {episode_index} failed")]
    Write {
        episode_index: u64,
        #[source]
        source: WriteError,
    },
    #[error("{failed}/{total} episodes failed; first: {first}")]
    Episodes {
        failed: usize,
        total: usize,
        first: Box<FarmError>,
        all: Vec<FarmError>,
    },
    #[error("interrupted")]
    Interrupted,
    #[error("cannot encode the contact sheet {path} as PNG")]
    ContactSheet {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
}

/// One episode file as listed in the manifest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeEntry {
    pub episode_index: u64,
    pub episode_uid: String,
    pub episode_seed: u64,
    /// File name relative to the output directory.
    pub file: String,
    pub frames: u64,
    pub bytes: u64,
    pub sha256: String,
}

/// `manifest.json`: what was generated and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub snakefarm_version: String,
    /// `false` while the run is in progress or after it was interrupted.
    pub complete: bool,
    pub config: GenerateConfig,
    pub shard: Shard,
    /// Episodes and frames of this shard.
    pub episodes: u64,
    pub frames: u64,
    pub files: Vec<EpisodeEntry>,
}

/// What a run did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunSummary {
    /// Episodes written by this invocation.
    pub generated: u64,
    /// Episodes already complete on disk (resumed runs).
    pub skipped: u64,
    /// Frames written by this invocation.
    pub frames_generated: u64,
    pub manifest: PathBuf,
}

/// The file name of an episode.
#[must_use]
pub(crate) fn episode_file_name(episode_index: u64) -> String {
    format!("episode-{episode_index:06}.mcap")
}

/// Generates the episodes of `shard` into `out_dir` on the current rayon pool. `on_frames(n)` is called as
/// frames are written (for progress). Episodes whose file already exists are skipped; the manifest is
/// rewritten at the end. Setting `cancel` stops the workers at the next frame (partial files are removed).
pub fn generate(
    config: &GenerateConfig,
    shard: Shard,
    out_dir: &Path,
    on_frames: &(dyn Fn(u64) + Sync),
    cancel: &AtomicBool,
) -> Result<RunSummary, FarmError> {
    config.validate()?;
    shard.validate()?;
    prepare_dir(config, shard, out_dir)?;

    let indices: Vec<u64> = shard.episodes(config.episodes).collect();
    let pending: Vec<u64> = indices
        .iter()
        .copied()
        .filter(|&i| !out_dir.join(episode_file_name(i)).exists())
        .collect();
    let skipped = (indices.len() - pending.len()) as u64;
    if skipped > 0 {
        tracing::info!(
            skipped,
            pending = pending.len(),
            "resuming: episodes already complete are kept"
        );
    }

    let results: Vec<Result<(u64, Written), FarmError>> = pending
        .par_iter()
        // One task per episode, so that a thread that is done steals single episodes, not a whole leaf.
        .with_max_len(1)
        .map(|&episode_index| {
            let span = tracing::info_span!("episode", episode_index);
            let _enter = span.enter();
            write_episode(config, episode_index, out_dir, on_frames, cancel)
                .map(|written| (episode_index, written))
        })
        .collect();
    let total = results.len();
    let mut written = BTreeMap::new();
    let mut errors = Vec::new();
    for result in results {
        match result {
            Ok((index, w)) => {
                written.insert(index, w);
            }
            Err(e) => errors.push(e),
        }
    }
    if cancel.load(Ordering::Relaxed) {
        return Err(FarmError::Interrupted);
    }
    if !errors.is_empty() {
        let first = errors.remove(0);
        return Err(FarmError::Episodes {
            failed: errors.len() + 1,
            total,
            first: Box::new(first),
            all: errors,
        });
    }

    let files = indices
        .iter()
        .map(|&i| episode_entry(config, i, out_dir, written.remove(&i)))
        .collect::<Result<Vec<_>, _>>()?;
    let manifest = Manifest {
        snakefarm_version: env!("CARGO_PKG_VERSION").to_owned(),
        complete: true,
        config: config.clone(),
        shard,
        episodes: indices.len() as u64,
        frames: indices.len() as u64 * config.frames_per_episode,
        files,
    };
    let manifest_path = write_manifest(out_dir, &manifest)?;
    Ok(RunSummary {
        generated: pending.len() as u64,
        skipped,
        frames_generated: pending.len() as u64 * config.frames_per_episode,
        manifest: manifest_path,
    })
}

/// Whether `name` is a partial file `generate` itself writes (the manifest or an episode, before its rename).
fn is_own_partial(name: &str) -> bool {
    name.strip_suffix(PARTIAL_SUFFIX).is_some_and(|stem| {
        stem == MANIFEST_FILE
            || (stem.starts_with("episode-")
                && std::path::Path::new(stem)
                    .extension()
                    .is_some_and(|e| e.eq_ignore_ascii_case("mcap")))
    })
}

/// Creates the directory or checks that it holds the same run; removes leftovers of an interrupted run and
/// writes an incomplete manifest so that a later run with another config is refused.
fn prepare_dir(config: &GenerateConfig, shard: Shard, out_dir: &Path) -> Result<(), FarmError> {
    fs_err::create_dir_all(out_dir)?;
    let manifest_path = out_dir.join(MANIFEST_FILE);
    if manifest_path.exists() {
        let text = fs_err::read_to_string(&manifest_path)?;
        let existing: Manifest =
            serde_json::from_str(&text).map_err(|source| FarmError::BadManifest {
                path: manifest_path.clone(),
                source,
            })?;
        let field = if existing.config != *config {
            Some("config")
        } else if existing.shard != shard {
            Some("shard")
        } else {
            None
        };
        if let Some(field) = field {
            return Err(FarmError::DifferentRun {
                dir: out_dir.to_owned(),
                field,
            });
        }
    } else {
        // Our own leftovers (a manifest or episode cut off by a full disk or a kill before the first manifest
        // was renamed into place) do not make the directory foreign: they are removed below.
        for entry in fs_err::read_dir(out_dir)? {
            let name = entry?.file_name();
            if !name.to_str().is_some_and(is_own_partial) {
                return Err(FarmError::ForeignDirectory {
                    dir: out_dir.to_owned(),
                });
            }
        }
    }
    for entry in fs_err::read_dir(out_dir)? {
        let path = entry?.path();
        if path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.ends_with(PARTIAL_SUFFIX))
        {
            tracing::info!(path = %path.display(), "removing a partial file of an interrupted run");
            fs_err::remove_file(&path)?;
        }
    }
    if !manifest_path.exists() {
        write_manifest(
            out_dir,
            &Manifest {
                snakefarm_version: env!("CARGO_PKG_VERSION").to_owned(),
                complete: false,
                config: config.clone(),
                shard,
                episodes: 0,
                frames: 0,
                files: Vec::new(),
            },
        )?;
    }
    Ok(())
}

/// The metadata record of an episode: everything needed to reproduce it, and every value drawn for it.
fn episode_metadata(
    config: &GenerateConfig,
    episode_index: u64,
    draws: &EpisodeDraws,
) -> BTreeMap<String, String> {
    let config_json = serde_json::to_string(config).expect("invariant: the config serializes");
    let mut metadata = BTreeMap::from([
        (metadata_keys::CONFIG.to_owned(), config_json),
        (metadata_keys::RUN_SEED.to_owned(), config.seed.to_string()),
        (
            metadata_keys::EPISODE_SEED.to_owned(),
            config.episode_seed(episode_index).to_string(),
        ),
        (
            metadata_keys::EPISODE_INDEX.to_owned(),
            episode_index.to_string(),
        ),
        (
            metadata_keys::EPISODE_UID.to_owned(),
            config.episode_uid(episode_index),
        ),
        (metadata_keys::FPS.to_owned(), config.sim.fps.to_string()),
        (
            metadata_keys::CRATE_VERSION.to_owned(),
            env!("CARGO_PKG_VERSION").to_owned(),
        ),
    ]);
    metadata.extend(draws.metadata());
    metadata
}

/// The size and SHA-256 of an episode file, taken as it was written (no read back).
struct Written {
    bytes: u64,
    sha256: String,
}

/// A writer that counts and hashes (SHA-256) the bytes going through it, for a file written front to back
/// (the MCAP writer does not seek: `EpisodeWriter` buffers each chunk).
struct Hashing<W> {
    inner: W,
    hasher: sha2::Sha256,
    bytes: u64,
}

impl<W: std::io::Write> std::io::Write for Hashing<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// Simulates, renders and writes one episode to `<file>.partial`, syncs it, then renames it.
fn write_episode(
    config: &GenerateConfig,
    episode_index: u64,
    out_dir: &Path,
    on_frames: &(dyn Fn(u64) + Sync),
    cancel: &AtomicBool,
) -> Result<Written, FarmError> {
    let final_path = out_dir.join(episode_file_name(episode_index));
    let partial_path = out_dir.join(format!(
        "{}{PARTIAL_SUFFIX}",
        episode_file_name(episode_index)
    ));
    let result = (|| {
        let file = fs_err::File::create(&partial_path)?;
        let sim_err = |source| FarmError::Sim {
            episode_index,
            source,
        };
        let write_err = |source| FarmError::Write {
            episode_index,
            source,
        };
        let seed = config.episode_seed(episode_index);
        let draws = EpisodeDraws::draw(&config.sim, &config.randomisation, &config.cameras, seed);
        let mut views = EpisodeViews::new(&config.sim, &draws, seed).map_err(sim_err)?;
        let mut state = FrameState::default();
        views.episode.state_into(&mut state);
        // Sensor noise makes frames all but incompressible: zstd would cost as much CPU as the rest of the
        // frame to save a fraction of the bytes. Such an episode's first frame decides how its chunks are stored (a
        // run without noise is not even tested, so its bytes are today's).
        let first_frame = views.render_overhead(&state).to_vec();
        let noisy = draws.appearance.as_ref().is_some_and(|a| a.noise_std > 0.0);
        let chunks = if noisy {
            ChunkCompression::for_sample(&config.mcap, &first_frame)
        } else {
            ChunkCompression::Zstd
        };
        let mut writer = EpisodeWriter::with_chunks(
            mcap::write::NoSeek::new(Hashing {
                inner: BufWriter::with_capacity(256 * 1024, file),
                hasher: sha2::Sha256::new(),
                bytes: 0,
            }),
            &partial_path,
            &config.mcap,
            chunks,
            episode_metadata(config, episode_index, &draws),
            config.sim.camera.width_px,
            config.sim.camera.height_px,
            config.sim.snake.links.saturating_sub(1) as usize,
        )
        .map_err(write_err)?;
        let extra: Vec<usize> = views
            .extra_cameras()
            .iter()
            .map(|spec| writer.add_camera(&spec.topic(), &spec.frame_id()))
            .collect::<Result<_, _>>()
            .map_err(write_err)?;
        for frame in 0..config.frames_per_episode {
            if frame > 0 {
                views.episode.advance_frame();
                views.episode.state_into(&mut state);
                writer
                    .write_frame(&state, views.render_overhead(&state))
                    .map_err(write_err)?;
            } else {
                writer
                    .write_frame(&state, &first_frame)
                    .map_err(write_err)?;
            }
            for (view, &camera) in extra.iter().enumerate() {
                writer
                    .write_camera_image(
                        camera,
                        state.frame_index,
                        state.sim_time_ns,
                        views.render_extra(view, &state),
                    )
                    .map_err(write_err)?;
            }
            if (frame + 1) % PROGRESS_EVERY == 0 {
                on_frames(PROGRESS_EVERY);
                if cancel.load(Ordering::Relaxed) {
                    return Err(FarmError::Interrupted);
                }
            }
        }
        on_frames(config.frames_per_episode % PROGRESS_EVERY);
        let hashing = writer
            .finish()
            .map_err(|source| FarmError::Write {
                episode_index,
                source,
            })?
            .into_inner();
        let written = Written {
            bytes: hashing.bytes,
            sha256: hex::encode(hashing.hasher.finalize()),
        };
        let file = hashing
            .inner
            .into_inner()
            .map_err(std::io::IntoInnerError::into_error)?;
        file.sync_all()?;
        drop(file);
        fs_err::rename(&partial_path, &final_path)?;
        sync_dir(out_dir)?;
        Ok(written)
    })();
    if result.is_err() {
        // Nothing half-written stays behind; a failure to remove it is not worth hiding the real error.
        let _ = std::fs::remove_file(&partial_path);
    }
    result
}

/// The manifest entry of a complete episode file (size and sha256 read back from disk).
fn episode_entry(
    config: &GenerateConfig,
    episode_index: u64,
    out_dir: &Path,
    written: Option<Written>,
) -> Result<EpisodeEntry, FarmError> {
    let file = episode_file_name(episode_index);
    let Written { bytes, sha256 } = match written {
        Some(w) => w,
        None => read_back(&out_dir.join(&file))?,
    };
    Ok(EpisodeEntry {
        episode_index,
        episode_uid: config.episode_uid(episode_index),
        episode_seed: config.episode_seed(episode_index),
        file,
        frames: config.frames_per_episode,
        bytes,
        sha256,
    })
}

/// The size and SHA-256 of an episode file already on disk (one a resumed run kept).
fn read_back(path: &Path) -> Result<Written, FarmError> {
    let mut reader = fs_err::File::open(path)?;
    let mut hasher = sha2::Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut bytes = 0u64;
    loop {
        let n = reader.read(&mut buf)?;
        if n == 0 {
            break;
        }
        bytes += n as u64;
        hasher.update(&buf[..n]);
    }
    Ok(Written {
        bytes,
        sha256: hex::encode(hasher.finalize()),
    })
}

/// Writes `manifest.json` atomically (temporary name, sync, rename).
fn write_manifest(out_dir: &Path, manifest: &Manifest) -> Result<PathBuf, FarmError> {
    let path = out_dir.join(MANIFEST_FILE);
    let partial = out_dir.join(format!("{MANIFEST_FILE}{PARTIAL_SUFFIX}"));
    let mut file = fs_err::File::create(&partial)?;
    let mut json = serde_json::to_vec_pretty(manifest).expect("invariant: the manifest serializes");
    json.push(b'\n');
    file.write_all(&json)?;
    file.sync_all()?;
    drop(file);
    fs_err::rename(&partial, &path)?;
    sync_dir(out_dir)?;
    Ok(path)
}

/// Makes renames in `dir` durable.
fn sync_dir(dir: &Path) -> Result<(), FarmError> {
    fs_err::File::open(dir)?.sync_all()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_episodes() {
        let total = 10;
        let mut all: Vec<u64> = (0..3)
            .flat_map(|index| Shard { index, count: 3 }.episodes(total))
            .collect();
        all.sort_unstable();
        assert_eq!(all, (0..total).collect::<Vec<_>>());
        assert!(Shard { index: 3, count: 3 }.validate().is_err());
        assert!(Shard { index: 0, count: 0 }.validate().is_err());
    }

    #[test]
    fn episode_seeds_depend_on_run_seed_and_index_only() {
        let a = GenerateConfig::default();
        let mut b = a.clone();
        b.episodes = 1000;
        assert_eq!(a.episode_seed(3), b.episode_seed(3));
        assert_ne!(a.episode_seed(3), a.episode_seed(4));
        b.seed = 1;
        assert_ne!(a.episode_seed(3), b.episode_seed(3));
    }

    #[test]
    fn validation_lists_every_problem() {
        let mut config = GenerateConfig {
            episodes: 0,
            frames_per_episode: 0,
            ..GenerateConfig::default()
        };
        config.mcap.zstd_level = 0;
        let Err(FarmError::InvalidConfig { problems }) = config.validate() else {
            panic!("expected an invalid config");
        };
        assert_eq!(problems.len(), 3, "{problems:?}");
        assert!(problems[0].starts_with("episodes"));
    }
}
