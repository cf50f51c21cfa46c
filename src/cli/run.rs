//! `snakefarm run`: the whole pipeline as the sequence of verbs a user would type — generate → convert → check →
//! train — each logged as its command line so that any step can be rerun by hand.

use std::ffi::{OsStr, OsString};
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::Parser as _;

use super::generate::{CameraArg, RandomiseArg};
use super::train::BottleneckArg;
use super::{Cli, GlobalArgs, Outcome};

/// Run the whole job end to end on a preset: generate episodes, convert them into a dataset, check it, train the
/// autoencoder and the predictor, and write the report. Prints where the dataset, the report and the pictures
/// are (JSON on stdout). A stage whose output is already complete is not redone, so an interrupted run resumes.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Directory for everything: `mcap/` (episodes), `dataset/` (the converted dataset), `model/` (weights,
    /// codes, report, plots).
    #[arg(long, default_value = "demo")]
    pub out: PathBuf,
    /// `quick`: 16 episodes × 30 s, the 64×64 network, a few minutes on 2 cores. `paper`: the paper's 144,000
    /// frames at 128×128 and the 128×128 network (about half an hour on 2 cores; docs/experiments.md).
    #[arg(long, value_enum, default_value = "quick")]
    pub preset: RunPreset,
    /// Training epochs (default: 8 for quick, 1 for paper: an epoch of the paper preset is 129,000 frames at
    /// 128×128, ≈ 10 minutes on 2 cores, and its code is best after the first; more epochs teach the decoder
    /// to draw the robot's shape at the code's expense, docs/experiments.md).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Decoder-only epochs after --epochs (`train --refit-decoder-epochs`): the code stays as it is and the
    /// decoder learns to paint the robot from it (default: 4 for quick, 1 for paper; 0 = none).
    #[arg(long)]
    pub refit_decoder_epochs: Option<usize>,
    /// The run seed of the episodes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads for every stage. Defaults to the number of CPUs.
    #[arg(long, short, value_parser = super::values::at_least_one)]
    pub jobs: Option<usize>,
    /// The autoencoder's bottleneck (see `snakefarm train --help`): `keypoints` by default, whose code a
    /// linear probe reads the robot's pose from; `dense` is the paper's network as it was.
    #[arg(long, value_enum, default_value = "keypoints")]
    pub bottleneck: BottleneckArg,
    /// Randomisation groups for `generate`, comma-separated (see `snakefarm generate --help`); none by default.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub randomise: Vec<RandomiseArg>,
    /// The cameras `generate` renders, comma-separated kinds (see `snakefarm generate --help`); default: the
    /// overhead camera alone. With several, each becomes `observation.images.<name>` in the dataset.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub cameras: Vec<CameraArg>,
    /// The camera `train` learns from (`train --camera`). Default: the only camera, or `overhead` when
    /// --cameras names several.
    #[arg(long, value_enum)]
    pub camera: Option<CameraArg>,
}

/// The name a value-enum argument is typed as.
fn arg_name(v: &impl clap::ValueEnum) -> String {
    v.to_possible_value()
        .expect("invariant: no skipped variants")
        .get_name()
        .to_owned()
}

fn arg_list<T: clap::ValueEnum>(values: &[T]) -> String {
    values.iter().map(arg_name).collect::<Vec<_>>().join(",")
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RunPreset {
    Quick,
    Paper,
}

pub fn run(args: RunArgs, global: &GlobalArgs) -> anyhow::Result<Outcome> {
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
        .to_string();
    let (preset, image_size, epochs, refit) = match args.preset {
        RunPreset::Quick => (
            "quick",
            "64",
            args.epochs.unwrap_or(8),
            args.refit_decoder_epochs.unwrap_or(4),
        ),
        RunPreset::Paper => (
            "paper",
            "128",
            args.epochs.unwrap_or(1),
            args.refit_decoder_epochs.unwrap_or(1),
        ),
    };
    let mcap_dir = args.out.join("mcap");
    let dataset_dir = args.out.join("dataset");
    let model_dir = args.out.join("model");
    let mut outcome = Outcome::Ok;

    // Several cameras: one `observation.images.<name>` each, and train is told which; one camera is
    // `observation.image`, which train reads by default.
    let generated = if args.cameras.is_empty() {
        vec![CameraArg::Overhead]
    } else {
        args.cameras.clone()
    };
    if let Some(c) = args.camera
        && !generated.contains(&c)
    {
        return Err(super::usage(anyhow::anyhow!(
            "--camera {} is not one of the cameras generated ({}); add it to --cameras",
            arg_name(&c),
            arg_list(&generated)
        )));
    }
    let camera =
        (generated.len() > 1).then(|| arg_name(&args.camera.unwrap_or(CameraArg::Overhead)));
    let seed = args.seed.to_string();
    let (randomise, cameras) = (arg_list(&args.randomise), arg_list(&args.cameras));
    let mut generate: Vec<&OsStr> = vec![
        "generate".as_ref(),
        "--out".as_ref(),
        mcap_dir.as_os_str(),
        "--preset".as_ref(),
        preset.as_ref(),
        "--seed".as_ref(),
        seed.as_ref(),
        "--jobs".as_ref(),
        jobs.as_ref(),
    ];
    if !args.randomise.is_empty() {
        generate.extend([OsStr::new("--randomise"), OsStr::new(&randomise)]);
    }
    if !args.cameras.is_empty() {
        generate.extend([OsStr::new("--cameras"), OsStr::new(&cameras)]);
    }
    outcome = worst(outcome, stage(global, &generate)?);
    if dataset_dir.join("manifest.json").exists() {
        tracing::info!(dataset = %dataset_dir.display(), "the dataset is already there; not converting again");
    } else {
        outcome = worst(
            outcome,
            stage(
                global,
                &[
                    "convert".as_ref(),
                    mcap_dir.as_os_str(),
                    "--out".as_ref(),
                    dataset_dir.as_os_str(),
                    "--jobs".as_ref(),
                    jobs.as_ref(),
                ],
            )?,
        );
    }
    let checked = stage(global, &["check".as_ref(), dataset_dir.as_os_str()])?;
    if checked == Outcome::Failure {
        anyhow::bail!(
            "the dataset {} does not pass `snakefarm check`",
            dataset_dir.display()
        );
    }
    let (epochs, refit_epochs) = (epochs.to_string(), refit.to_string());
    let bottleneck = match args.bottleneck {
        BottleneckArg::Dense => "dense",
        BottleneckArg::Keypoints => "keypoints",
    };
    let mut train: Vec<&OsStr> = vec![
        "train".as_ref(),
        dataset_dir.as_os_str(),
        "--out".as_ref(),
        model_dir.as_os_str(),
        "--epochs".as_ref(),
        epochs.as_ref(),
        "--image-size".as_ref(),
        image_size.as_ref(),
        "--bottleneck".as_ref(),
        bottleneck.as_ref(),
        "--jobs".as_ref(),
        jobs.as_ref(),
    ];
    if refit > 0 {
        train.extend([
            OsStr::new("--refit-decoder-epochs"),
            OsStr::new(&refit_epochs),
        ]);
    }
    if let Some(camera) = &camera {
        train.extend([OsStr::new("--camera"), OsStr::new(camera)]);
    }
    outcome = worst(outcome, stage(global, &train)?);

    let summary = serde_json::json!({
        "mcap": mcap_dir,
        "dataset": dataset_dir,
        "model": model_dir.join("model.safetensors"),
        "report": model_dir.join("report.md"),
        "report_json": model_dir.join("report.json"),
        "plots": png_files(&model_dir)?,
    });
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(outcome)
}

/// Runs one verb exactly as if it had been typed after `snakefarm`, with the same `-v`/`-q`.
fn stage(global: &GlobalArgs, args: &[&std::ffi::OsStr]) -> anyhow::Result<Outcome> {
    let mut argv: Vec<OsString> = vec!["snakefarm".into()];
    if global.quiet {
        argv.push("-q".into());
    }
    argv.extend(std::iter::repeat_n("-v".into(), global.verbose.into()));
    if global.timings {
        argv.push("--timings".into());
    }
    argv.extend(args.iter().map(|a| (*a).to_owned()));
    let line = argv
        .iter()
        .map(|a| a.to_string_lossy())
        .collect::<Vec<_>>()
        .join(" ");
    tracing::info!("$ {line}");
    let mut cli =
        Cli::try_parse_from(&argv).expect("invariant: the pipeline's own command lines parse");
    cli.global.inner_stage = true;
    super::run(cli).with_context(|| format!("stage failed: {line}"))
}

/// The more severe of two outcomes (data dropped beats ok).
fn worst(a: Outcome, b: Outcome) -> Outcome {
    match (a, b) {
        (Outcome::Ok, other) | (other, Outcome::Ok) => other,
        (a, _) => a,
    }
}

fn png_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out: Vec<PathBuf> = fs_err::read_dir(dir)?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    out.sort();
    Ok(out)
}
