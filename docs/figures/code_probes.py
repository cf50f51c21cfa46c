"""How precisely a trained code holds where the robot's links are, read linearly and nonlinearly.

    python3 docs/figures/code_probes.py MODEL DATASET [--json]

MODEL is a `snakefarm train --out` directory (its codes.parquet), DATASET the dataset it was trained on. Every
probe is fitted on the training split's codes and scored on the validation split's as the mean distance, over
frames and links, between each link's probed and true (x, y) — the report's `link_positions_cm` — and also on
the training frames themselves, to tell a readout that finds nothing from one that does not generalise:

- linear: the report's probe (ridge with 1e-6 of each column's variance on the diagonal);
- quadratic: the same on the code and every product of two of its values;
- random ReLU features: the same on `max(0, z W + b)` of the standardised code `z`, for a fixed random `W`
  (4096 features), at three penalties (an MLP whose first layer is not trained).

If no nonlinear probe places the links better than the linear one, a decoder trained on the same frames cannot
be expected to draw them better either: what limits the drawing is what the code holds, not how it is read.
Needs numpy, pyarrow and safetensors (the link poses are read by keypoint_identity.py beside it).
"""
import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from keypoint_identity import link_positions


def ridge_fit(x, y, lam):
    """Centred least squares with `lam` times each column's variance added to the Gram matrix's diagonal (the
    intercept unpenalised): src/train/linalg.rs `ridge`."""
    xm, ym = x.mean(0), y.mean(0)
    xc, yc = x - xm, y - ym
    gram = xc.T @ xc / len(x)
    d = np.diag(gram).copy()
    gram[np.diag_indices_from(gram)] += lam * d + 1e-12 * max(d.mean(), 1e-300)
    w = np.linalg.solve(gram, xc.T @ yc / len(x))
    return lambda q: (q - xm) @ w + ym


def link_xy(codes, dataset):
    """The training and validation codes with each frame's link positions (`N × 2L`, metres)."""
    keys = list(zip(codes.episode_index.astype(int), codes.frame_index.astype(int)))
    links = link_positions(dataset, keys)  # every frame of codes.parquet, read in one pass
    out = {}
    for split in ("train", "validation"):
        rows = (codes.split == split).to_numpy()
        z = np.stack(codes.code[rows].to_numpy()).astype(np.float64)
        out[split] = (z, links[rows].reshape(int(rows.sum()), -1))
    return out


def error_cm(pred, truth):
    return float(100 * np.linalg.norm((pred - truth).reshape(len(truth), -1, 2), axis=2).mean())


def probes(codes, dataset, seed=0):
    data = link_xy(codes, dataset)
    (zt, yt), (zv, yv) = data["train"], data["validation"]
    mean, std = zt.mean(0), zt.std(0) + 1e-12
    zt, zv = (zt - mean) / std, (zv - mean) / std
    def score(name, fit, train, val):
        rows.append((name, error_cm(fit(train), yt), error_cm(fit(val), yv)))

    rows = []
    score("linear", ridge_fit(zt, yt, 1e-6), zt, zv)
    iu = np.triu_indices(zt.shape[1])
    quad = lambda z: np.c_[z, (z[:, :, None] * z[:, None, :])[:, iu[0], iu[1]]]
    qt, qv = quad(zt), quad(zv)
    score("quadratic", ridge_fit(qt, yt, 1e-6), qt, qv)
    rng = np.random.default_rng(seed)
    w = rng.normal(size=(zt.shape[1], 4096)) / np.sqrt(zt.shape[1])
    b = rng.uniform(-1.0, 1.0, 4096)
    feats = lambda z: np.maximum(z @ w + b, 0.0)
    ft, fv = feats(zt), feats(zv)
    for lam in (1e-4, 1e-2, 1.0):
        score(f"random ReLU features, penalty {lam:g}", ridge_fit(ft, yt, lam), ft, fv)
    return rows, len(zt), len(zv)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", type=Path)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--json", action="store_true", help="print the errors as JSON")
    args = parser.parse_args()
    codes = pq.read_table(args.model / "codes.parquet").to_pandas()
    rows, n_train, n_val = probes(codes, args.dataset)
    if args.json:
        print(json.dumps({"train_frames": n_train, "validation_frames": n_val,
                          "link_positions_cm": {name: {"train": t, "validation": v} for name, t, v in rows}}))
        return
    print(f"link-position error on validation ({n_val} frames; probes fitted on {n_train} training frames)")
    print("| probe | mean link-position error, training frames | validation frames |")
    print("|---|---|---|")
    for name, t, v in rows:
        print(f"| {name} | {t:.1f} cm | {v:.1f} cm |")


if __name__ == "__main__":
    main()
