"""An external trainer reads what `snakefarm train` writes: model.safetensors with the `safetensors` package
(PyTorch peer's state-dict names and layouts) and codes.parquet with pyarrow.

The dataset is written here with pyarrow in the `hf` layout (data/{split}-00000-of-00001.parquet: frames with PNG
images and poses), so the test does not depend on the simulator. The binary comes from SNAKEFARM_BIN
(default target/debug/snakefarm). Shards are zstd-compressed like the converter writes them (the crate reads no snappy).
"""
import io
import math
import os
import subprocess

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image
from safetensors.numpy import load_file

BIN = os.environ.get("SNAKEFARM_BIN", "target/debug/snakefarm")
SIZE, EPISODES, FRAMES, LATENT = 64, 5, 60, 25


def fsl(rows, width):
    return pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(rows, np.float32).ravel()), width)


def make_dataset(root):
    os.makedirs(f"{root}/data", exist_ok=True)
    pngs, eps, frames, heads, links, actions = [], [], [], [], [], []
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    for e in range(EPISODES):
        for t in range(FRAMES):
            a = e * 1.3 + t * 0.05
            x, y = 1.1 * math.cos(a), 1.1 * math.sin(a)
            px, py = (x / 1.5 + 1) * SIZE / 2, (y / 1.5 + 1) * SIZE / 2
            im = np.full((SIZE, SIZE, 3), 120, np.uint8)
            im[(xx - px) ** 2 + (yy - py) ** 2 < 16] = (250, 40, 40)
            buf = io.BytesIO()
            Image.fromarray(im).save(buf, format="PNG")
            pngs.append(buf.getvalue())
            eps.append(e)
            frames.append(t)
            heads.append([x, y, a])
            links.append([x, y, a, 0.9 * x, 0.9 * y, a])
            actions.append([0.05, 0.0])
    image = pa.StructArray.from_arrays([pa.array(pngs, pa.binary()), pa.array([None] * len(pngs), pa.string())],
                                       names=["bytes", "path"])
    table = pa.table({
        "observation.image": image,
        "observation.head_pose": fsl(heads, 3),
        "observation.link_poses": fsl(links, 6),
        "action": fsl(actions, 2),
        "episode_index": pa.array(eps, pa.int64()),
        "frame_index": pa.array(frames, pa.int64()),
        "index": pa.array(range(len(eps)), pa.int64()),
    })
    cut = 3 * FRAMES  # episodes 0-2 train, 3-4 validation
    pq.write_table(table.slice(0, cut), f"{root}/data/train-00000-of-00001.parquet", compression="zstd")
    pq.write_table(table.slice(cut), f"{root}/data/validation-00000-of-00001.parquet", compression="zstd")


def test_model_and_codes_load_in_python(tmp_path):
    ds, out = tmp_path / "ds", tmp_path / "out"
    make_dataset(str(ds))
    subprocess.run([BIN, "-q", "train", str(ds), "--out", str(out), "--epochs", "1", "--image-size", "64",
                    "--batch-size", "16", "--horizons", "3,10"], check=True, stdout=subprocess.DEVNULL)

    weights = load_file(str(out / "model.safetensors"))
    assert weights["encoder.conv.0.weight"].shape == (16, 3, 4, 4)  # no coordinate planes: the peer's input
    assert weights["encoder.conv.1.running_var"].shape == (16,)
    assert weights["encoder.conv.1.num_batches_tracked"].dtype == np.int64
    assert weights["encoder.fc.weight"].shape == (LATENT, 128)
    assert weights["decoder.fc.weight"].shape == (128, LATENT)
    assert weights["decoder.deconv.0.weight"].shape == (128, 64, 4, 4)
    assert weights["decoder.deconv.15.weight"].shape == (16, 3, 4, 4)
    learnable = [k for k in weights if not k.endswith(("running_mean", "running_var", "num_batches_tracked"))]
    assert sum(weights[k].size for k in learnable) == 517_212  # the peer's --small network

    codes = pq.read_table(str(out / "codes.parquet"))
    assert codes.num_rows == EPISODES * FRAMES
    code_type = codes.schema.field("code").type
    assert pa.types.is_fixed_size_list(code_type) and code_type.list_size == LATENT
    assert code_type.value_type == pa.float32()
    assert set(codes.column("split").to_pylist()) == {"train", "validation"}
    z = np.asarray(codes.column("code").combine_chunks().flatten()).reshape(-1, LATENT)
    assert np.isfinite(z).all() and z.std() > 0
    hx = np.asarray(codes.column("head_x_m"))
    assert np.allclose(hx[:FRAMES], [1.1 * math.cos(t * 0.05) for t in range(FRAMES)], atol=1e-5)
