//! train (report): the numbers of one training run — reconstruction, prediction against baselines and the
//! paper's figures, probes, dynamics, neighbourhood, throughput — as `report.json` (stable keys other tools read)
//! and `report.md` (the same struct rendered for people).

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use super::eval::{Dynamics, Neighbourhood, Probe};
use super::fit::FitConfig;
use super::foreground::ReconstructionQuality;
use super::predictor::PredictorConfig;

/// The paper's reported errors (Greer, CS 331B) at 3 frames ahead: LSTM, room centre, current position.
pub(crate) const PAPER_MODEL_CM: f64 = 30.0;
pub(crate) const PAPER_ROOM_CENTRE_CM: f64 = 208.0;
pub(crate) const PAPER_CURRENT_POSITION_CM: f64 = 90.0;

/// Prediction error at one horizon on the validation split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictionRow {
    pub horizon_frames: usize,
    pub horizon_s: f64,
    pub samples: usize,
    pub model_cm: f64,
    /// The paper's predictor: an LSTM over the same window of codes and the gait commands (see
    /// [`super::lstm`]).
    pub lstm_cm: f64,
    pub room_centre_cm: f64,
    pub current_position_cm: f64,
    pub constant_velocity_cm: f64,
    /// `linear` (ridge map from the window of codes) or `linear + mlp` (with an MLP on its residual), chosen on
    /// held-out training episodes.
    #[serde(default)]
    pub predictor: String,
    /// The ridge penalty of the linear part, relative to each input's variance, chosen on held-out training
    /// episodes.
    #[serde(default)]
    pub ridge: f64,
    /// The paper's figures (only reported for its horizon, 3 frames).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper_model_cm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper_room_centre_cm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper_current_position_cm: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReconstructionMse {
    pub train: f64,
    pub validation: f64,
    /// MSE of the mean training image on validation (a trivial baseline).
    pub mean_image_validation: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Throughput {
    /// Training samples per second over all epochs of this run (forward + backward + Adam, data included).
    pub train_samples_per_s: f64,
    pub threads: usize,
    pub params: usize,
    pub macs_per_sample: usize,
}

/// `report.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub prediction: Vec<PredictionRow>,
    pub probe: Probe,
    pub dynamics: Dynamics,
    pub neighbourhood: Neighbourhood,
    pub reconstruction_mse: ReconstructionMse,
    /// Whether the reconstructions show the robot (validation split).
    pub reconstruction: ReconstructionQuality,
    pub throughput: Throughput,
    pub frames: SplitSizes,
    pub fit: FitConfig,
    pub predictor: PredictorConfig,
    /// Per epoch: train loss, eval-mode MSE on both splits.
    pub epochs: Vec<EpochSummary>,
    /// Plots written next to the report (relative names).
    pub plots: Vec<String>,
    /// Whether the plots carry text (a TTF font was found at run time).
    pub plot_text: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitSizes {
    pub train: usize,
    pub validation: usize,
    pub train_episodes: usize,
    pub validation_episodes: usize,
    pub fps: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochSummary {
    pub epoch: usize,
    pub train_loss: f64,
    pub train_mse: f64,
    pub validation_mse: f64,
    pub samples_per_s: f64,
}

impl Report {
    /// One sentence per horizon where the better of the two predictors loses to the room centre or the current
    /// position: by how much, and, where the linear probe's error on the present head is larger than the
    /// current position's, why (the code places the head less precisely than the head moves in k frames).
    /// Constant velocity differences two true positions: a bound on knowing the pose, said once.
    #[must_use]
    pub(crate) fn shortfalls(&self) -> Vec<String> {
        let mut out = Vec::new();
        for p in &self.prediction {
            let (who, best) = if p.lstm_cm < p.model_cm {
                ("the LSTM", p.lstm_cm)
            } else {
                ("the model", p.model_cm)
            };
            if !best.is_finite() {
                continue;
            }
            for (name, baseline) in [
                ("room centre", p.room_centre_cm),
                ("current position", p.current_position_cm),
            ] {
                if baseline >= best {
                    continue;
                }
                let mut line = format!(
                    "At k = {} the better predictor ({who}, {best:.1} cm) falls short of the {name} ({baseline:.1} cm) by {:.1} cm.",
                    p.horizon_frames,
                    best - baseline
                );
                if name == "current position" && self.probe.head_position_cm > baseline {
                    let _ = write!(
                        line,
                        " Why: the code places the present head only to within {:.1} cm (the linear probe's mean \
                         error), more than the head moves in {:.2} s ({baseline:.1} cm, what the current position's \
                         error measures).",
                        self.probe.head_position_cm, p.horizon_s
                    );
                }
                out.push(line);
            }
        }
        if self
            .prediction
            .iter()
            .any(|p| p.constant_velocity_cm < p.model_cm.min(p.lstm_cm))
        {
            out.push(
                "Constant velocity extrapolates the true positions of the last two frames, which no predictor \
                 here sees: a bound on what knowing the pose exactly gives, not a competitor."
                    .to_string(),
            );
        }
        out
    }

    /// `report.md`.
    #[must_use]
    pub(crate) fn markdown(&self) -> String {
        let mut s = String::new();
        let f = &self.frames;
        let _ = writeln!(s, "# snakefarm train report\n");
        let _ = writeln!(
            s,
            "Model: {}² input, widths {:?}, {}, code {}, {} parameters, {:.1} M multiply-adds per sample. \
             Trained {} on {} frames ({} episodes) of `{}`; evaluated on {} validation frames ({} episodes). \
             Throughput {:.0} samples/s on {} threads.\n",
            self.fit.model.image_size,
            self.fit.model.widths,
            self.fit.model.keypoints.as_ref().map_or_else(
                || "dense bottleneck".to_string(),
                |k| {
                    format!(
                        "keypoint bottleneck ({} keypoints, σ {}, softmax over {})",
                        k.count,
                        k.sigma,
                        if k.foreground_softmax {
                            "the robot's cells"
                        } else {
                            "the whole grid"
                        }
                    )
                }
            ),
            self.fit.model.latent,
            self.throughput.params,
            self.throughput.macs_per_sample as f64 / 1e6,
            if self.fit.refit_decoder_epochs > 0 {
                format!(
                    "{} epochs, then {} of the decoder alone (the encoder frozen; robot pixels weighted {})",
                    self.fit.epochs,
                    self.fit.refit_decoder_epochs,
                    self.fit.refit_foreground_weight
                )
            } else {
                format!("{} epochs", self.fit.epochs)
            },
            f.train,
            f.train_episodes,
            self.fit.image_feature,
            f.validation,
            f.validation_episodes,
            self.throughput.train_samples_per_s,
            self.throughput.threads,
        );
        let r = &self.reconstruction_mse;
        let _ = writeln!(
            s,
            "## Reconstruction\n\nEval-mode MSE: train {:.6}, validation {:.6} (mean training image: {:.6}).\n",
            r.train, r.validation, r.mean_image_validation
        );
        let q = &self.reconstruction;
        let _ = writeln!(
            s,
            "Over the robot's pixels (those where the input or the reconstruction differs from the empty arena by \
             more than {} in some colour): MSE {:.5}, against {:.5} for the mean training image (ratio {:.3}); \
             the robot as drawn overlaps the robot as seen with an IoU of {:.3}.\n",
            q.threshold,
            q.foreground_mse,
            q.foreground_mse_mean_image,
            q.foreground_mse / q.foreground_mse_mean_image,
            q.robot_iou
        );
        let _ = writeln!(
            s,
            "## Head position k frames ahead (validation, mean error in cm)\n"
        );
        let _ = writeln!(
            s,
            "| k | seconds | samples | model (codes only) | LSTM (codes + commands) | room centre | current position | constant velocity | paper: model / centre / current |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
        for p in &self.prediction {
            let paper = match (
                p.paper_model_cm,
                p.paper_room_centre_cm,
                p.paper_current_position_cm,
            ) {
                (Some(a), Some(b), Some(c)) => format!("{a:.0} / {b:.0} / {c:.0}"),
                _ => "—".into(),
            };
            let _ = writeln!(
                s,
                "| {} | {:.2} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {paper} |",
                p.horizon_frames,
                p.horizon_s,
                p.samples,
                p.model_cm,
                p.lstm_cm,
                p.room_centre_cm,
                p.current_position_cm,
                p.constant_velocity_cm
            );
        }
        let _ = writeln!(
            s,
            "\nThe predictor reads a window of {} codes of the frozen encoder and never sees the pose: a ridge map \
             (its penalty chosen on held-out training episodes), plus an MLP on its residual where that predicted held-out training episodes better (here: {}). \
             The baselines use the true pose. The paper's ≈ 90 cm for the current position at 0.15 s implies a \
             head speed of ≈ 6 m/s; this snake moves at tens of cm/s, so at k = 3 the current position is a hard \
             baseline (a few cm, below one pixel at 128²).\n",
            self.predictor.window,
            self.prediction
                .iter()
                .map(|p| format!(
                    "k = {}: {}, ridge {:e}",
                    p.horizon_frames, p.predictor, p.ridge
                ))
                .collect::<Vec<_>>()
                .join(", ")
        );
        for line in self.shortfalls() {
            let _ = writeln!(s, "- {line}");
        }
        let _ = writeln!(s);
        let p = &self.probe;
        let _ = writeln!(
            s,
            "## Expressive: linear probes (fit on train, scored on validation)\n\n\
             | target | R² | mean error (cm) |\n|---|---|---|\n| head position | {:.4} | {:.1} |\n| every link position | {:.4} | {:.1} |\n",
            p.head_position_r2, p.head_position_cm, p.link_poses_r2, p.link_positions_cm
        );
        let d = &self.dynamics;
        let _ = writeln!(
            s,
            "## Simple dynamics: z(t+1) = A z(t) + B u(t) + c\n\nOne-step R² {:.4} (persistence z(t+1) = z(t): {:.4}); \
             10-step roll-out R² {:.4}.\n",
            d.one_step_r2, d.one_step_persistence_r2, d.ten_step_r2
        );
        let n = &self.neighbourhood;
        let _ = writeln!(
            s,
            "## Neighbourhood\n\nFor {} validation frames, the nearest training frame in code space has a mean link \
             distance of {:.1} cm; random pairs {:.1} cm (ratio {:.3}).\n",
            n.queries, n.nearest_neighbour_cm, n.random_pair_cm, n.ratio
        );
        let _ = writeln!(
            s,
            "## Epochs\n\n| epoch | train loss | train MSE | validation MSE | samples/s |\n|---|---|---|---|---|"
        );
        for e in &self.epochs {
            let _ = writeln!(
                s,
                "| {} | {:.6} | {:.6} | {:.6} | {:.0} |",
                e.epoch, e.train_loss, e.train_mse, e.validation_mse, e.samples_per_s
            );
        }
        let _ = writeln!(s, "\n## Plots\n");
        for p in &self.plots {
            let _ = writeln!(s, "![{p}]({p})");
        }
        if !self.plot_text {
            let _ = writeln!(
                s,
                "\n(No TrueType font was found on this machine, so the plots carry no text: axes are described here.)"
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(k: usize, model: f64, lstm: f64, current: f64, velocity: f64) -> PredictionRow {
        PredictionRow {
            horizon_frames: k,
            horizon_s: k as f64 / 20.0,
            samples: 100,
            model_cm: model,
            lstm_cm: lstm,
            room_centre_cm: 132.0,
            current_position_cm: current,
            constant_velocity_cm: velocity,
            predictor: "linear".into(),
            ridge: 1e-6,
            paper_model_cm: None,
            paper_room_centre_cm: None,
            paper_current_position_cm: None,
        }
    }

    #[test]
    fn the_report_says_where_the_predictors_lose_to_a_baseline_by_how_much_and_why() {
        // A real report (the paper preset's), with the rows and the probe's error set by hand.
        let mut report: Report =
            serde_json::from_str(include_str!("../../docs/figures/paper-preset-report.json"))
                .expect("the kept report parses");
        report.probe.head_position_cm = 11.2;
        report.prediction = vec![
            // Loses to the current position, which is under the probe's error: by how much, and why.
            row(3, 8.4, 14.1, 4.2, 1.1),
            // Beats both: no line, but constant velocity is better (the bound's line, once).
            row(20, 19.4, 17.0, 27.3, 14.5),
            // Loses to the current position, which is over the probe's error: by how much, no why.
            row(40, 60.0, 70.0, 51.1, 38.5),
        ];
        let lines = report.shortfalls();
        assert_eq!(lines.len(), 3, "{lines:#?}");
        assert!(
            lines[0].starts_with(
                "At k = 3 the better predictor (the model, 8.4 cm) falls short of the current position \
                 (4.2 cm) by 4.2 cm. Why: the code places the present head only to within 11.2 cm"
            ),
            "{}",
            lines[0]
        );
        assert!(lines[0].contains("in 0.15 s (4.2 cm"), "{}", lines[0]);
        assert_eq!(
            lines[1],
            "At k = 40 the better predictor (the model, 60.0 cm) falls short of the current position \
             (51.1 cm) by 8.9 cm."
        );
        assert!(lines[2].starts_with("Constant velocity"), "{}", lines[2]);
        assert!(report.markdown().contains(&format!("- {}", lines[1])));

        // A predictor that beats every baseline at every horizon gets no line at all.
        report.prediction = vec![row(20, 10.0, 12.0, 27.3, 14.5)];
        assert!(report.shortfalls().is_empty());
    }
}
