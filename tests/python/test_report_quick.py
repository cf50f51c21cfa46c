"""`snakefarm run --preset quick` end to end, and the numbers of its report recomputed here from what it wrote.

One run (the quick preset's dataset: 16 episodes × 600 frames; 2 training epochs instead of 8 to keep the test
short) feeds every test. The report's probe, dynamics and baselines are recomputed with numpy from codes.parquet
and the dataset's own Parquet shards (read with pyarrow), never from the trainer's code. The quality targets of
the issue are asserted on this run too: after 2 epochs the keypoint network's probe is already ≈ 0.97 (the
8-epoch default's figures and other seeds are in the README, "what the code is worth").
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest

BIN = os.environ.get("SNAKEFARM_BIN", "target/debug/snakefarm")
EPOCHS = 2
QUICK_REFIT_EPOCHS = 4  # `run --preset quick`'s default --refit-decoder-epochs


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("quick") / "demo"
    done = subprocess.run([BIN, "-q", "run", "--preset", "quick", "--out", str(out), "--epochs", str(EPOCHS)],
                          check=True, capture_output=True, text=True)
    summary = json.loads(done.stdout)  # exactly one JSON document on stdout
    report = json.loads((out / "model" / "report.json").read_text())
    codes = pq.read_table(out / "model" / "codes.parquet").to_pandas()
    frames = pads.dataset(str(out / "dataset" / "data"), format="parquet").to_table(
        columns=["episode_index", "frame_index", "observation.head_pose", "action"]).to_pandas()
    episodes = pq.read_table(out / "dataset" / "meta" / "episodes").to_pandas()
    return out, summary, report, codes, frames, episodes


def split_arrays(codes, split):
    part = codes[codes.split == split]
    z = np.stack(part.code.to_numpy()).astype(np.float64)
    xy = part[["head_x_m", "head_y_m"]].to_numpy(np.float64)
    return part, z, xy


def ridge(x, y, lam=1e-6):
    """The report's fit (src/train/linalg.rs `ridge`, penalty `eval::RIDGE`): centred least squares with
    `lam` times each column's variance added to the Gram matrix's diagonal, the intercept unpenalised. The keypoint
    code is an affine map of 24 coordinates into 25 dimensions, so its columns are collinear up to f32 rounding:
    plain lstsq then fits that rounding, and its predictions differ from the report's by a few parts in 1000."""
    xm, ym = x.mean(0), y.mean(0)
    xc, yc = x - xm, y - ym
    gram = xc.T @ xc / len(x)
    d = np.diag(gram).copy()
    gram[np.diag_indices_from(gram)] += lam * d + 1e-12 * max(d.mean(), 1e-300)
    w = np.linalg.solve(gram, xc.T @ yc / len(x))
    return w, ym - xm @ w


def pooled_r2(y, pred):
    return 1 - ((y - pred) ** 2).sum() / ((y - y.mean(0)) ** 2).sum()


def test_run_prints_one_summary_and_writes_everything(quick):
    out, summary, report, *_ = quick
    for key in ["mcap", "dataset", "model", "report", "report_json", "plots"]:
        assert key in summary
    assert os.path.exists(summary["model"]) and os.path.exists(summary["report"])
    assert {os.path.basename(p) for p in summary["plots"]} >= {
        "loss.png", "reconstructions.png", "trajectory.png", "embedding.png", "distances.png"}
    # `run` adds its decoder-only epochs after the `--epochs` it was given.
    assert report["fit"]["refit_decoder_epochs"] == QUICK_REFIT_EPOCHS
    assert len(report["epochs"]) == EPOCHS + QUICK_REFIT_EPOCHS
    assert report["frames"]["train"] + report["frames"]["validation"] == 16 * 600


def test_the_decoder_only_epochs_bring_the_foreground_error_under_half_the_mean_images(quick):
    # The issue's bar for the reconstructions, on `run`'s default path (2 epochs here, then the decoder-only
    # ones): the robot's pixels are reconstructed with less than half the mean image's error on validation.
    _, _, report, *_ = quick
    r = report["reconstruction"]
    assert r["foreground_mse"] <= 0.5 * r["foreground_mse_mean_image"], r


def test_codes_are_the_datasets_frames_in_order(quick):
    _, _, report, codes, frames, episodes = quick
    split_of = dict(zip(episodes.episode_index, episodes.split))
    frames = frames.assign(split=frames.episode_index.map(split_of))
    for split in ["train", "validation"]:
        ours = codes[codes.split == split]
        theirs = frames[frames.split == split].sort_values(["episode_index", "frame_index"])
        assert len(ours) == len(theirs) == report["frames"][split]
        assert (ours.episode_index.to_numpy() == theirs.episode_index.to_numpy()).all()
        assert (ours.frame_index.to_numpy() == theirs.frame_index.to_numpy()).all()
        head = np.stack(theirs["observation.head_pose"].to_numpy())
        assert np.allclose(ours.head_x_m.to_numpy(), head[:, 0]) and np.allclose(ours.head_y_m.to_numpy(), head[:, 1])
    assert set(codes[codes.split == "train"].episode_index).isdisjoint(codes[codes.split == "validation"].episode_index)


def test_linear_probe_matches_recomputation(quick):
    _, _, report, codes, *_ = quick
    _, zt, yt = split_arrays(codes, "train")
    _, zv, yv = split_arrays(codes, "validation")
    w, b = ridge(zt, yt)
    pred = zv @ w + b
    assert report["probe"]["head_position_r2"] == pytest.approx(pooled_r2(yv, pred), abs=2e-3)
    cm = 100 * np.linalg.norm(pred - yv, axis=1).mean()
    assert report["probe"]["head_position_cm"] == pytest.approx(cm, rel=2e-3)


def episode_runs(part):
    ep = part.episode_index.to_numpy()
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    ends = np.r_[starts[1:], len(ep)]
    return list(zip(starts, ends))


def test_baselines_match_recomputation(quick):
    _, _, report, codes, *_ = quick
    _, _, yt = split_arrays(codes, "train")
    part, _, yv = split_arrays(codes, "validation")
    centre = 0.5 * (yt.min(0) + yt.max(0))
    window = report["predictor"]["window"]
    runs = episode_runs(part)
    for row in report["prediction"]:
        k = row["horizon_frames"]
        idx = np.concatenate([np.arange(s + window - 1, e - k) for s, e in runs if e - k > s + window - 1])
        assert row["samples"] == len(idx)
        truth, now = yv[idx + k], yv[idx]
        back = yv[idx - (max(window, 2) - 1)]
        velocity = (now - back) / (max(window, 2) - 1)
        err = lambda p: 100 * np.linalg.norm(p - truth, axis=1).mean()
        assert row["room_centre_cm"] == pytest.approx(err(np.broadcast_to(centre, truth.shape)), rel=1e-3)
        assert row["current_position_cm"] == pytest.approx(err(now), rel=1e-3)
        assert row["constant_velocity_cm"] == pytest.approx(err(now + velocity * k), rel=1e-3)
        assert np.isfinite(row["model_cm"]) and row["model_cm"] > 0


def test_one_step_dynamics_matches_recomputation(quick):
    _, _, report, codes, frames, _ = quick
    action = {(e, f): a for e, f, a in zip(frames.episode_index, frames.frame_index, frames.action)}

    def pairs(split):
        part, z, _ = split_arrays(codes, split)
        u = np.stack([action[(e, f)] for e, f in zip(part.episode_index, part.frame_index)]).astype(np.float64)
        t = np.concatenate([np.arange(s, e - 1) for s, e in episode_runs(part)])
        return np.hstack([z[t], u[t]]), z[t + 1]

    xt, yt = pairs("train")
    xv, yv = pairs("validation")
    w, b = ridge(xt, yt)
    pred = xv @ w + b
    assert report["dynamics"]["one_step_r2"] == pytest.approx(pooled_r2(yv, pred), abs=2e-3)
    assert report["dynamics"]["one_step_persistence_r2"] == pytest.approx(pooled_r2(yv, xv[:, : yv.shape[1]]), abs=1e-6)


def test_report_md_shows_the_json_numbers(quick):
    out, _, report, *_ = quick
    md = (out / "model" / "report.md").read_text()
    assert f"{report['probe']['head_position_r2']:.4f}" in md
    for row in report["prediction"]:
        assert f"{row['model_cm']:.1f}" in md and f"{row['current_position_cm']:.1f}" in md


def test_the_issues_targets_hold_after_two_epochs(quick):
    """Probe R² ≥ 0.9 (recomputed here), the model beats the room centre at every horizon and the current
    position at 1 s and 2 s (both baselines recomputed in test_baselines_match_recomputation)."""
    _, _, report, codes, *_ = quick
    _, zt, yt = split_arrays(codes, "train")
    _, zv, yv = split_arrays(codes, "validation")
    w, b = ridge(zt, yt)
    assert pooled_r2(yv, zv @ w + b) >= 0.9
    by_k = {row["horizon_frames"]: row for row in report["prediction"]}
    assert set(by_k) == {3, 20, 40}
    for row in by_k.values():
        assert row["model_cm"] < row["room_centre_cm"]
    for k in (20, 40):
        assert by_k[k]["model_cm"] < by_k[k]["current_position_cm"], by_k[k]


def test_the_keypoints_sit_on_the_middle_of_the_body(quick):
    """docs/experiments.md's finding, measured by its script: the default network's encoder keypoints all
    follow the middle link (link 4 of 9; the affine fit of a keypoint's position on a link's world position,
    over the validation frames) and sit close together, while the ends of the body (the head, link 0, and the
    tail, link 8) fit each keypoint clearly worse."""
    out, *_ = quick
    script = Path(__file__).resolve().parents[2] / "docs" / "figures" / "keypoint_identity.py"
    done = subprocess.run([sys.executable, str(script), str(out / "model"), str(out / "dataset"), "--json"],
                          check=True, capture_output=True, text=True)
    result = json.loads(done.stdout)
    assert result["links"] == 9 and len(result["keypoints"]) == 12, result
    for row in result["keypoints"]:
        fits = row["r2_by_link"]
        assert row["best_link"] == int(np.argmax(fits)) and row["r2"] == max(fits), row
        assert row["best_link"] in (3, 4, 5) and row["r2"] > 0.95, row
        assert fits[0] < 0.85 and fits[8] < 0.85, row
    assert result["spread_grid"] < 0.05, result


def test_the_link_probes_read_the_report_and_no_nonlinear_one_generalises_better(quick):
    """docs/figures/code_probes.py, the finding of docs/experiments.md that the code's link precision is what it
    holds, not how it is read: its linear probe is the report's `link_positions_cm`, computed independently, and
    the nonlinear readouts fit the training frames closer but place the validation frames' links no more than 10 %
    better."""
    out, _, report, *_ = quick
    script = Path(__file__).resolve().parents[2] / "docs" / "figures" / "code_probes.py"
    done = subprocess.run([sys.executable, str(script), str(out / "model"), str(out / "dataset"), "--json"],
                          check=True, capture_output=True, text=True)
    result = json.loads(done.stdout)
    assert result["train_frames"] == report["frames"]["train"], result
    assert result["validation_frames"] == report["frames"]["validation"], result
    probes = result["link_positions_cm"]
    linear = probes["linear"]["validation"]
    assert linear == pytest.approx(report["probe"]["link_positions_cm"], rel=5e-3), (probes, report["probe"])
    nonlinear = {name: p for name, p in probes.items() if name != "linear"}
    assert len(nonlinear) == 4, probes
    assert min(p["train"] for p in nonlinear.values()) < probes["linear"]["train"], probes
    # At 2 epochs the quadratic readout is within 5 % of the linear one (4 % better on seed 0); at 8, 1 % worse.
    assert min(p["validation"] for p in nonlinear.values()) > 0.9 * linear, probes
