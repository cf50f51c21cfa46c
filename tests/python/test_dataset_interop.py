"""Converted datasets read by the real loaders: Hugging Face `datasets.load_dataset(root)` gives train and
validation with the right row counts and PIL images of the right size; pyarrow, DuckDB and Polars read every file
and agree on the counts; no episode is in both splits. Once for our episodes, once for a foreign MCAP
(`foreign_mcap.py`: one long recording written by the Python tools, other topic names) cut with
--episode-seconds, which must also pass `snakefarm check`."""
import json

import datasets
import duckdb
import polars as pl
import pyarrow.parquet as pq
import pytest

import foreign_mcap

@pytest.fixture(scope="module")
def ours(snakefarm, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ours")
    snakefarm("generate", "--out", tmp / "raw", "--episodes", "6", "--frames-per-episode", "60",
              "--width", "64", "--height", "48", "--seed", "3", "-q")
    report = json.loads(snakefarm("convert", tmp / "raw", "--out", tmp / "ds", "--horizons", "3,20",
                                  "--validation-fraction", "0.3", "-q").stdout)
    return tmp / "ds", report, (64, 48)


@pytest.fixture(scope="module")
def peer(snakefarm, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("peer")
    mcap = tmp / "peer.mcap"
    foreign_mcap.write(mcap, frames=900)
    report = json.loads(snakefarm("convert", mcap, "--out", tmp / "ds", "--image-topic", "/camera",
                                  "--pose-topic", "/snake/head", "--episode-seconds", "8", "--horizons", "3,20",
                                  "--validation-fraction", "0.3", "-q").stdout)
    return tmp / "ds", report, (128, 128)


def data_files(root):
    manifest = json.loads((root / "manifest.json").read_text())
    return manifest, [(f["path"], f["split"], f["rows"]) for f in manifest["files"]]


@pytest.mark.parametrize("which", ["ours", "peer"])
def test_loaders_agree(which, request, snakefarm):
    root, report, (width, height) = request.getfixturevalue(which)
    check = json.loads(snakefarm("check", root, "--json", "-q").stdout)
    assert check["problems"] == []
    manifest, files = data_files(root)
    per_split = report["frames_per_split"]
    assert set(per_split) == {"train", "validation"}
    assert sum(per_split.values()) == report["frames"] == manifest["total_frames"] > 0

    ds = datasets.load_dataset(str(root), cache_dir=str(root.parent / "hf-cache"))
    assert set(ds.keys()) == {"train", "validation"}
    for split, n in per_split.items():
        assert ds[split].num_rows == n
    first = ds["train"][0]["observation.image"]
    assert first.size == (width, height) and first.mode == "RGB"
    last = ds["validation"][-1]["observation.image"]
    assert last.size == (width, height)

    for rel, split, rows in files:
        path = root / rel
        table = pq.read_table(path)
        assert table.num_rows == rows
        assert duckdb.sql(f"select count(*) from read_parquet('{path}')").fetchall() == [(rows,)]
        assert pl.read_parquet(path).height == rows
        # One row group per episode.
        assert pq.ParquetFile(path).num_row_groups == len(set(table.column("episode_index").to_pylist()))

    glob = str(root / "data" / "**" / "*.parquet")
    episodes = pl.read_parquet(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    # The frames carry no uid by default (`--frame-provenance`): meta/episodes maps episode_index to it.
    uid_of = dict(zip(episodes["episode_index"], episodes["episode_uid"]))
    splits_of_uid = {}
    for rel, split, _ in files:
        for (e,) in duckdb.sql(f"select distinct episode_index from read_parquet('{root / rel}')").fetchall():
            splits_of_uid.setdefault(uid_of[e], set()).add(split)
    assert len(splits_of_uid) == report["episodes"]
    assert all(len(s) == 1 for s in splits_of_uid.values())
    by_split = episodes.group_by("split").agg(pl.col("episode_uid").n_unique())
    train = set(episodes.filter(pl.col("split") == "train")["episode_uid"])
    validation = set(episodes.filter(pl.col("split") == "validation")["episode_uid"])
    assert train and validation and not (train & validation)
    assert by_split["episode_uid"].sum() == report["episodes"]
    # Polars over all the data files agrees with DuckDB and the manifest.
    assert pl.scan_parquet(glob).select(pl.len()).collect().item() == report["frames"]


def test_peer_recording_is_cut_into_episodes_with_gaps(peer):
    root, report, _ = peer
    # 900 frames at 20 fps, 8 s pieces with a gap of the largest horizon (20 frames) between them.
    assert report["episodes"] == 5
    counts = report["counts"]
    assert counts["frames_in"] == 900
    assert counts["frames_in"] + counts["held"] == sum(counts[k] for k in ["emitted", "resampled", "no_state", "no_future", "in_gap"])
    table = pl.scan_parquet(str(root / "data" / "**" / "*.parquet")).collect()
    assert "episode_uid" not in table.columns and "sim_time_ns" not in table.columns
    lengths = table.group_by("episode_index").agg(pl.len().alias("n"))["n"].to_list()
    assert sorted(lengths) == [160] * 5
    assert counts["in_gap"] == 4 * 20
    assert (table["timestamp"] == (table["frame_index"] / 20).cast(pl.Float32)).all()
    episodes = pl.read_parquet(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    assert episodes["episode_uid"].str.contains("-p000[0-4]$").all()


@pytest.mark.parametrize("which", ["ours", "peer"])
def test_stats_quantiles_are_numpys_on_the_train_split(which, request):
    """q01..q99 in meta/stats.json (LeRobot v3.0 keys) equal numpy.quantile over the train split: every row of
    each float column, and the pixels of the frames sampled for the image stats (frame_index % 50 == 0)."""
    import io

    import numpy as np
    from PIL import Image

    root, _, _ = request.getfixturevalue(which)
    stats = json.loads((root / "meta" / "stats.json").read_text())
    _, files = data_files(root)
    train = [pq.read_table(root / rel) for rel, split, _ in files if split == "train"]
    keys = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
    floats = [name for name, s in stats.items() if name != "observation.image"]
    assert "observation.state" in floats
    # LeRobot's bookkeeping columns have statistics too (one value each).
    assert {"timestamp", "frame_index", "episode_index", "index", "task_index"} <= set(floats)
    for name in floats:
        values = np.concatenate([np.array(t.column(name).to_pylist(), dtype=np.float32) for t in train])
        for key, q in keys.items():
            want = np.quantile(values.astype(np.float64), q, axis=0)
            np.testing.assert_allclose(stats[name][key], want, rtol=1e-9, atol=1e-12, err_msg=f"{name}.{key}")
    pixels = []
    for t in train:
        for frame, img in zip(t.column("frame_index").to_pylist(), t.column("observation.image").to_pylist()):
            if frame % 50 == 0:
                pixels.append(np.asarray(Image.open(io.BytesIO(img["bytes"])).convert("RGB")).reshape(-1, 3))
    # LeRobot's count of an image feature: the frames sampled.
    assert stats["observation.image"]["count"] == [len(pixels)]
    pixels = np.concatenate(pixels).astype(np.float64) / 255.0
    for key, q in keys.items():
        want = np.quantile(pixels, q, axis=0).reshape(3, 1, 1)
        np.testing.assert_allclose(stats["observation.image"][key], want, rtol=1e-9, atol=1e-12, err_msg=key)
