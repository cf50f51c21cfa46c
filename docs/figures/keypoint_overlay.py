#!/usr/bin/env python3
"""Where a keypoint network's positions lie on the frames it encodes: eight validation frames, with the
encoder's K keypoints (top row, recovered from `codes.parquet` through `encoder.fc`, exact when the code has
at least 2K values) and the decoder's K positions (bottom row, `decoder.fc` of the code, through the
kinematic chain of `train --keypoint-positions kinematic` or `kinematic-centred` when the model has one) drawn
over them.

    python3 docs/figures/keypoint_overlay.py MODEL_DIR DATASET_DIR OUT.png

MODEL_DIR is `snakefarm train --bottleneck keypoints --out` (model.safetensors, codes.parquet); DATASET_DIR the
dataset it was trained on. Needs numpy, pyarrow, safetensors and Pillow."""
import io
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from PIL import Image, ImageDraw
from safetensors import safe_open
from safetensors.numpy import load_file

SCALE = 4
EPS2 = 1e-6  # train::kinematic's, under a direction's norm


def chain(raw, length, centred):
    """train::kinematic's forward pass: the root and K - 1 directions of `raw` (x then y) to K positions."""
    k = len(raw) // 2
    xs, ys = [raw[0]], [raw[k]]
    for i in range(1, k):
        u, v = raw[i], raw[k + i]
        n = np.sqrt(u * u + v * v + EPS2)
        xs.append(xs[-1] + length * u / n)
        ys.append(ys[-1] + length * v / n)
    xs, ys = np.array(xs), np.array(ys)
    if centred:
        xs, ys = xs - xs.mean() + raw[0], ys - ys.mean() + raw[k]
    return np.concatenate([xs, ys])


def decoder_positions(tensors, keypoints):
    """The decoder's positions as a function of the code, from the tensors and the model's keypoint config."""
    dec_w, dec_b = tensors["decoder.fc.weight"], tensors["decoder.fc.bias"]
    positions = keypoints.get("positions", "linear")
    if positions == "linear":
        return lambda code: dec_w @ code + dec_b
    length = float(np.exp(tensors["decoder.kinematic.log_length"].ravel()[0]))
    return lambda code: chain(dec_w @ code + dec_b, length, positions == "kinematic_centred")


def main(model_dir, dataset_dir, out):
    path = str(Path(model_dir) / "model.safetensors")
    tensors = load_file(path)
    with safe_open(path, "np") as f:
        config = json.loads(f.metadata()["snakefarm"])
    enc_w, enc_b = tensors["encoder.fc.weight"], tensors["encoder.fc.bias"]
    decode = decoder_positions(tensors, config["fit"]["model"]["keypoints"])
    codes = pq.read_table(Path(model_dir) / "codes.parquet").to_pandas()
    val = codes[codes.split == "validation"]
    picks = val.iloc[np.linspace(0, len(val) - 1, 8).astype(int)]
    wanted = {(int(r.episode_index), int(r.frame_index)) for r in picks.itertuples()}
    images = {}
    for path in sorted((Path(dataset_dir) / "data").rglob("*.parquet")):
        table = pq.read_table(path, columns=["episode_index", "frame_index", "observation.image"])
        for ep, fr, img in zip(*(table.column(c).to_pylist() for c in table.column_names)):
            if (ep, fr) in wanted:
                images[(ep, fr)] = img["bytes"]
    side = int(np.sqrt(tensors["decoder.background"].size // 3))
    size = side * SCALE
    sheet = Image.new("RGB", (8 * size, 2 * size))
    for n, r in enumerate(picks.itertuples()):
        code = np.asarray(r.code, dtype=np.float64)
        encoder = np.linalg.lstsq(enc_w, code - enc_b, rcond=None)[0]
        decoder = decode(code)
        frame = Image.open(io.BytesIO(images[(r.episode_index, r.frame_index)])).convert("RGB")
        frame = frame.resize((side, side), Image.BILINEAR).resize((size, size), Image.NEAREST)
        for row, pos in enumerate([encoder, decoder]):
            img = frame.copy()
            draw = ImageDraw.Draw(img)
            k = len(pos) // 2
            for i in range(k):
                x, y = (pos[i] + 1) / 2 * size, (pos[k + i] + 1) / 2 * size
                draw.ellipse([x - 3, y - 3, x + 3, y + 3], outline=(0, 0, 255))
            sheet.paste(img, (n * size, row * size))
    sheet.save(out)
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    sys.exit(main(*sys.argv[1:]))
