#!/usr/bin/env python3
"""Which part of the robot each of a keypoint network's encoder keypoints follows, over the validation frames:
for every keypoint and every link, the affine least-squares fit of the keypoint's image position on the link's
world position (x, y), and its R². A keypoint that stands for one part of the body follows that link with an
R² near 1; keypoints that all sit on the body's centroid all follow the middle link; keypoints that wander
along the body follow no link well.

    python3 docs/figures/keypoint_identity.py MODEL_DIR DATASET_DIR [--json]

MODEL_DIR is `snakefarm train --bottleneck keypoints --out` (model.safetensors, codes.parquet); DATASET_DIR the
dataset it was trained on (its `observation.link_poses`: x, y, yaw of each link, link 0 the head). The keypoints
are recovered from the codes through `encoder.fc` (exact when the code has at least 2K values). Prints one line
per keypoint, then the spread of the keypoints about their centroid and how many links are some keypoint's
best; `--json` prints the same as one JSON document. Needs numpy, pyarrow and safetensors."""
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.dataset as pads
import pyarrow.parquet as pq
from safetensors.numpy import load_file


def keypoints(model_dir):
    """The validation frames' (episode, frame) keys and their encoder keypoints, `N × 2K` (x then y)."""
    tensors = load_file(str(Path(model_dir) / "model.safetensors"))
    w = tensors["encoder.fc.weight"].astype(np.float64)
    b = tensors["encoder.fc.bias"].astype(np.float64)
    codes = pq.read_table(Path(model_dir) / "codes.parquet").to_pydict()
    rows = [i for i, s in enumerate(codes["split"]) if s == "validation"]
    z = np.array([codes["code"][i] for i in rows], dtype=np.float64)
    keys = [(codes["episode_index"][i], codes["frame_index"][i]) for i in rows]
    return keys, np.linalg.lstsq(w, (z - b).T, rcond=None)[0].T


def link_positions(dataset_dir, keys):
    """`N × links × 2`: each link's world x, y on the frames of `keys`."""
    table = pads.dataset(str(Path(dataset_dir) / "data"), format="parquet").to_table(
        columns=["episode_index", "frame_index", "observation.link_poses"]).to_pydict()
    poses = {(e, f): p for e, f, p in zip(table["episode_index"], table["frame_index"],
                                          table["observation.link_poses"])}
    lp = np.array([poses[k] for k in keys], dtype=np.float64)
    return lp.reshape(len(keys), -1, 3)[:, :, :2]


def r2_of_fit(x, y):
    """R² of the affine least-squares fit of `y` (N × 2) on `x` (N × 2), pooled over both outputs."""
    design = np.c_[x, np.ones(len(x))]
    res = y - design @ np.linalg.lstsq(design, y, rcond=None)[0]
    return 1.0 - (res ** 2).sum() / ((y - y.mean(0)) ** 2).sum()


def identity(model_dir, dataset_dir):
    keys, kp = keypoints(model_dir)
    links = link_positions(dataset_dir, keys)
    k = kp.shape[1] // 2
    rows = []
    for i in range(k):
        pos = np.c_[kp[:, i], kp[:, k + i]]
        fits = [r2_of_fit(links[:, j], pos) for j in range(links.shape[1])]
        best = int(np.argmax(fits))
        rows.append({"keypoint": i, "best_link": best, "r2": float(fits[best]),
                     "r2_by_link": [float(f) for f in fits]})
    centre = np.c_[kp[:, :k].mean(1), kp[:, k:].mean(1)]
    spread = np.sqrt(((kp[:, :k] - centre[:, :1]) ** 2 + (kp[:, k:] - centre[:, 1:]) ** 2).mean(1))
    return {
        "frames": len(keys),
        "links": int(links.shape[1]),
        "keypoints": rows,
        # RMS distance of the keypoints from their centroid, in the softmax grid's units ([−1, 1] over the image).
        "spread_grid": float(spread.mean()),
        "distinct_best_links": len({r["best_link"] for r in rows}),
    }


def main(argv):
    args = [a for a in argv if a != "--json"]
    if len(args) != 2:
        sys.exit(__doc__)
    result = identity(*args)
    if "--json" in argv:
        print(json.dumps(result))
        return 0
    for r in result["keypoints"]:
        print(f"keypoint {r['keypoint']:2d}: follows link {r['best_link']} (R² {r['r2']:.3f})")
    print(f"{result['frames']} validation frames; spread about the keypoints' centroid "
          f"{result['spread_grid']:.4f} of the grid; {result['distinct_best_links']} distinct links of "
          f"{result['links']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
