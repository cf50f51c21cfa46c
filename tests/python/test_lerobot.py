"""LeRobot 0.6.1 itself (tests/lerobot/requirements.txt; tests/run.sh runs this file in that venv) on what
`snakefarm convert` writes: `LeRobotDatasetMetadata` and `LeRobotDataset(repo_id, root=…)` load it, indexing
gives the tensors pyarrow reads, `delta_timestamps` windows are the neighbouring frames, a `DataLoader` with two
workers sees every frame once, and the statistics are LeRobot's: the per-episode `stats/<feature>/<stat>`
columns equal what LeRobot's `compute_episode_stats` computes from the frames, and LeRobot's `aggregate_stats`
of the train episodes' is our `stats.json`. Then LeRobot's own tools (`lerobot.datasets.dataset_tools`:
delete_episodes, split_dataset, merge_datasets, the last with a dataset LeRobot wrote itself for the same
features): each result loads, has a full `stats.json` equal to what the data give, and passes `snakefarm check`
(which checks it as any LeRobot v3 dataset and lists the rules it skips without our manifest). A dataset LeRobot
wrote passes `check`; one with a broken timestamp fails it with the rule named."""
import hashlib
import io
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute  # noqa: F401 (pa.compute)
import pyarrow.parquet as pq
import pytest
from PIL import Image

os.environ.setdefault("HF_HUB_OFFLINE", "1")

lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")
from lerobot.datasets import compute_stats, dataset_tools  # noqa: E402
import torch  # noqa: E402

LeRobotDataset = lerobot_dataset.LeRobotDataset
LeRobotDatasetMetadata = lerobot_dataset.LeRobotDatasetMetadata

FPS = 20
BOOKKEEPING = ["timestamp", "frame_index", "episode_index", "index", "task_index"]
STAT_KEYS = ["min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"]
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
SKIPPED = {"manifest", "card", "split-alignment"}


@pytest.fixture(scope="module", autouse=True)
def lerobot_home(tmp_path_factory):
    """LeRobot's cache under the test's scratch directory: nothing is read from or written to the Hub."""
    os.environ["HF_LEROBOT_HOME"] = str(tmp_path_factory.mktemp("lerobot-home"))


@pytest.fixture(scope="module")
def ours(snakefarm, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ours")
    snakefarm("generate", "--out", tmp / "raw", "--episodes", "6", "--frames-per-episode", "60",
              "--width", "64", "--height", "48", "--seed", "3", "-q")
    snakefarm("convert", tmp / "raw", "--out", tmp / "ds", "--horizons", "3",
              "--validation-fraction", "0.3", "-q")
    return tmp / "ds"


def frames(root):
    """Every frame of a dataset, in index order, as a pyarrow table."""
    files = sorted((root / "data").rglob("*.parquet"))
    return pa.concat_tables([pq.read_table(f) for f in files]).sort_by("index")


def episodes_meta(root):
    return pa.concat_tables(
        [pq.read_table(f) for f in sorted((root / "meta" / "episodes").rglob("*.parquet"))])


def check(snakefarm, root):
    return json.loads(snakefarm("check", root, "--json", "-q", check=False).stdout)


def decode(png):
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def test_metadata_and_dataset_load(ours):
    info = json.loads((ours / "meta" / "info.json").read_text())
    meta = LeRobotDatasetMetadata("local/ours", root=ours)
    assert meta.total_episodes == info["total_episodes"] == 6
    assert meta.fps == FPS
    assert set(meta.features) == set(info["features"])
    # No frame-level provenance by default: the features are what a LeRobot dataset of ours would have.
    assert "episode_uid" not in meta.features and "sim_time_ns" not in meta.features
    ds = LeRobotDataset("local/ours", root=ours)
    assert len(ds) == info["total_frames"] == frames(ours).num_rows
    assert ds.num_episodes == 6


def test_indexing_gives_what_pyarrow_reads(ours):
    ds = LeRobotDataset("local/ours", root=ours)
    table = frames(ours)
    floats = [k for k, f in ds.meta.features.items() if f["dtype"] == "float32" and k != "timestamp"]
    assert "observation.state" in floats and "action" in floats
    task = pq.read_table(ours / "meta" / "tasks.parquet").column("task")[0].as_py()
    for i in [0, 1, 59, 60, 200, len(ds) - 1]:
        item = ds[i]
        row = table.slice(i, 1).to_pylist()[0]
        for k in floats:
            np.testing.assert_array_equal(item[k].numpy(), np.array(row[k], dtype=np.float32), err_msg=k)
        image = item["observation.image"]
        assert image.shape == (3, 48, 64) and image.dtype == torch.float32
        want = decode(row["observation.image"]["bytes"]).transpose(2, 0, 1) / 255.0
        np.testing.assert_allclose(image.numpy(), want, atol=1e-6)
        for k in ["frame_index", "episode_index", "index", "task_index"]:
            assert int(item[k]) == row[k], k
        assert float(item["timestamp"]) == np.float32(row["timestamp"])
        assert item["task"] == task


def test_delta_timestamps_windows_are_the_neighbouring_frames(ours):
    offsets = [-2 / FPS, 0.0, 2 / FPS]
    ds = LeRobotDataset("local/ours", root=ours, delta_timestamps={"observation.state": offsets})
    table = frames(ours)
    state = np.array(table.column("observation.state").to_pylist(), dtype=np.float32)
    episode = np.array(table.column("episode_index"))
    for i in [0, 1, 30, 59, 61]:
        item = ds[i]
        window = item["observation.state"].numpy()
        assert window.shape == (3, state.shape[1])
        lo = np.flatnonzero(episode == episode[i]).min()
        hi = np.flatnonzero(episode == episode[i]).max()
        for j, d in enumerate([-2, 0, 2]):
            k = min(max(i + d, lo), hi)
            np.testing.assert_array_equal(window[j], state[k])
            assert bool(item["observation.state_is_pad"][j]) == (i + d < lo or i + d > hi)


def test_dataloader_with_two_workers_sees_every_frame_once(ours):
    ds = LeRobotDataset("local/ours", root=ours)
    loader = torch.utils.data.DataLoader(ds, batch_size=32, num_workers=2, shuffle=True,
                                         generator=torch.Generator().manual_seed(0))
    seen = []
    for batch in loader:
        assert batch["observation.image"].shape[1:] == (3, 48, 64)
        seen.extend(batch["index"].tolist())
    assert sorted(seen) == list(range(len(ds)))


def per_episode_stats(root):
    """meta/episodes' `stats/<feature>/<stat>` columns, by episode, as LeRobot reads them back."""
    table = episodes_meta(root).to_pylist()
    out = {}
    for row in table:
        stats = {}
        for key, value in row.items():
            if key.startswith("stats/"):
                feature, stat = key[len("stats/"):].rsplit("/", 1)
                stats.setdefault(feature, {})[stat] = np.array(value, dtype=np.float64)
        out[row["episode_index"]] = stats
    return out, {r["episode_index"]: r for r in table}


def test_episode_stats_are_lerobots(ours):
    """Each episode's statistics (LeRobot's column names and types) equal LeRobot's own `compute_episode_stats`
    of its frames: moments to float rounding, quantiles within the error of LeRobot's 5000-bin histograms; and
    LeRobot's `aggregate_stats` of the train episodes' gives our stats.json's count, min, max, mean, std."""
    info = json.loads((ours / "meta" / "info.json").read_text())
    schema = pq.read_schema(sorted((ours / "meta" / "episodes").rglob("*.parquet"))[0])
    numeric = [k for k, f in info["features"].items() if f["dtype"] in ("float32", "int64")]
    for feature in numeric + ["observation.image"]:
        for stat in STAT_KEYS:
            assert f"stats/{feature}/{stat}" in schema.names, (feature, stat)
    assert schema.field("stats/observation.state/mean").type == pa.list_(pa.float64())
    assert schema.field("stats/observation.state/count").type == pa.list_(pa.int64())
    assert schema.field("stats/observation.image/mean").type == pa.list_(pa.list_(pa.list_(pa.float64())))

    stats, rows = per_episode_stats(ours)
    table = frames(ours)
    for e, s in stats.items():
        part = table.filter(pa.compute.equal(table.column("episode_index"), e))
        data = {k: np.array(part.column(k).to_pylist()) for k in numeric}
        data = {k: v.reshape(len(v), -1) if v.ndim == 1 else v for k, v in data.items()}
        want = compute_stats.compute_episode_stats(data, {k: info["features"][k] for k in numeric})
        for k in numeric:
            for stat in ["min", "max", "mean", "std", "count"]:
                np.testing.assert_allclose(s[k][stat], want[k][stat], rtol=1e-5, atol=1e-6,
                                           err_msg=f"episode {e} {k}.{stat}")
            # Quantiles: ours are numpy's (exact); LeRobot's are read off 5000-bin histograms, so they lie
            # between the order statistics around numpy's rank (one further each side, and a bin).
            values = np.sort(data[k].astype(np.float64), axis=0)
            n = len(values)
            for key, q in QUANTILES.items():
                np.testing.assert_allclose(s[k][key], np.quantile(values, q, axis=0), rtol=1e-9, atol=1e-12,
                                           err_msg=f"episode {e} {k}.{key}")
                h = (n - 1) * q
                lo = values[max(int(np.floor(h)) - 1, 0)]
                hi = values[min(int(np.ceil(h)) + 1, n - 1)]
                slack = (values[-1] - values[0]) / 5000 + 1e-6
                assert np.all((want[k][key] >= lo - slack) & (want[k][key] <= hi + slack)), (e, k, key)
        # The image: per channel in [0, 1] of the frames sampled (every 50th), count = frames sampled.
        sampled = [decode(img["bytes"]) for f, img in zip(part.column("frame_index").to_pylist(),
                                                           part.column("observation.image").to_pylist())
                   if f % 50 == 0]
        assert s["observation.image"]["count"].tolist() == [len(sampled)]
        pixels = np.concatenate([p.reshape(-1, 3) for p in sampled]) / 255.0
        np.testing.assert_allclose(s["observation.image"]["mean"].reshape(3), pixels.mean(axis=0), rtol=1e-9)

    ours_stats = json.loads((ours / "meta" / "stats.json").read_text())
    train = [stats[e] for e, r in rows.items() if r["split"] == "train"]
    assert 0 < len(train) < len(stats)
    aggregated = compute_stats.aggregate_stats(train)
    assert set(ours_stats) == set(aggregated)
    for k, s in aggregated.items():
        for stat in ["count", "min", "max", "mean", "std"]:
            np.testing.assert_allclose(np.array(ours_stats[k][stat]), s[stat], rtol=1e-6, atol=1e-9,
                                       err_msg=f"{k}.{stat}")
    ds = LeRobotDataset("local/ours", root=ours)
    for k, s in ours_stats.items():
        np.testing.assert_allclose(np.asarray(ds.meta.stats[k]["mean"]), np.array(s["mean"]), rtol=1e-6)


def data_moments(root, feature):
    values = np.array(frames(root).column(feature).to_pylist(), dtype=np.float64)
    values = values.reshape(len(values), -1)
    return values.min(axis=0), values.max(axis=0), values.mean(axis=0), values.std(axis=0), len(values)


# LeRobot's delete_episodes and split_dataset keep each episode's statistics as they were, those of the
# renumbered bookkeeping columns included: only their count is the data's.
RENUMBERED = {"episode_index", "index", "task_index"}


def assert_stats_are_the_datas(root):
    """stats.json has every numeric feature, and its count, min, max, mean and std are those of every frame."""
    info = json.loads((root / "meta" / "info.json").read_text())
    stats = json.loads((root / "meta" / "stats.json").read_text())
    numeric = [k for k, f in info["features"].items() if f["dtype"] in ("float32", "int64")]
    assert numeric and set(numeric) <= set(stats)
    for k in numeric:
        lo, hi, mean, std, n = data_moments(root, k)
        assert stats[k]["count"] == [n], k
        if k in RENUMBERED:
            continue
        np.testing.assert_allclose(stats[k]["min"], lo, rtol=1e-6, atol=1e-7, err_msg=k)
        np.testing.assert_allclose(stats[k]["max"], hi, rtol=1e-6, atol=1e-7, err_msg=k)
        np.testing.assert_allclose(stats[k]["mean"], mean, rtol=1e-5, atol=1e-5, err_msg=k)
        np.testing.assert_allclose(stats[k]["std"], std, rtol=1e-4, atol=1e-5, err_msg=k)
    assert "observation.image" in stats


def assert_check_passes(snakefarm, root):
    report = check(snakefarm, root)
    assert report["problems"] == [], report["problems"]
    assert report["manifest"] is False
    assert {s["rule"] for s in report["skipped"]} == SKIPPED
    assert all("skipped: no manifest.json" in s["reason"] for s in report["skipped"])
    return report


def test_delete_episodes_keeps_full_stats_and_passes_check(ours, snakefarm, tmp_path):
    ds = LeRobotDataset("local/ours", root=ours)
    out = tmp_path / "deleted"
    edited = dataset_tools.delete_episodes(ds, [1, 4], output_dir=out, repo_id="local/deleted")
    assert edited.meta.total_episodes == 4
    assert len(LeRobotDataset("local/deleted", root=out)) == frames(out).num_rows
    # stats.json is LeRobot's aggregate of the kept episodes' stats (no longer train only): every frame's.
    assert_stats_are_the_datas(out)
    report = assert_check_passes(snakefarm, out)
    assert report["episodes"] == 4


def test_split_keeps_full_stats_and_passes_check(ours, snakefarm, tmp_path):
    ds = LeRobotDataset("local/ours", root=ours)
    parts = dataset_tools.split_dataset(ds, {"a": [0, 2, 3], "b": [1, 4, 5]}, output_dir=tmp_path / "split")
    assert set(parts) == {"a", "b"}
    for name, part in parts.items():
        assert part.meta.total_episodes == 3
        assert_stats_are_the_datas(part.root)
        assert_check_passes(snakefarm, part.root)


def write_lerobot_dataset(root, like, episodes=2, repo_id="local/theirs"):
    """A dataset LeRobot writes itself (`LeRobotDataset.create`, `add_frame`, `save_episode`) with the features
    of `like` (a dataset of ours), from its first frames."""
    info = json.loads((like / "meta" / "info.json").read_text())
    features = {k: {"dtype": f["dtype"], "shape": f["shape"], "names": f["names"]}
                for k, f in info["features"].items() if k not in BOOKKEEPING}
    ds = LeRobotDataset.create(repo_id, fps=info["fps"], root=root, features=features,
                               robot_type=info["robot_type"], use_videos=False)
    table = frames(like)
    for e in range(episodes):
        part = table.filter(pa.compute.equal(table.column("episode_index"), e)).to_pylist()
        for row in part[:40]:
            frame = {"task": "push the block"}
            for k in features:
                if features[k]["dtype"] == "image":
                    frame[k] = decode(row[k]["bytes"])
                else:
                    frame[k] = np.array(row[k], dtype=np.float32)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    # Opened again as a user would: the features as info.json has them.
    return LeRobotDataset(repo_id, root=root)


def test_merge_with_a_dataset_lerobot_wrote(ours, snakefarm, tmp_path):
    theirs = write_lerobot_dataset(tmp_path / "theirs", ours)
    mine = LeRobotDataset("local/ours", root=ours)
    out = tmp_path / "merged"
    merged = dataset_tools.merge_datasets([mine, theirs], output_repo_id="local/merged", output_dir=out)
    assert merged.meta.total_episodes == 8
    assert len(LeRobotDataset("local/merged", root=out)) == frames(out).num_rows == frames(ours).num_rows + 80
    assert set(merged.meta.tasks.index) == {"push the block", "crawl to the waypoints"}
    # Our episodes keep their split (and uid) in meta/episodes; LeRobot's have none (train, as it says).
    before = {r["episode_uid"]: r["split"] for r in episodes_meta(ours).to_pylist()}
    after = episodes_meta(out).to_pylist()
    assert {r["episode_uid"]: r["split"] for r in after[:6]} == before
    assert [r["split"] for r in after[6:]] == [None, None]
    # stats.json is LeRobot's count-weighted merge of the two inputs': our train split's and theirs.
    def load(root):
        return {k: {s: np.array(v) for s, v in f.items()} for k, f in
                json.loads((root / "meta" / "stats.json").read_text()).items()}
    want = compute_stats.aggregate_stats([load(ours), load(tmp_path / "theirs")])
    got = load(out)
    assert set(got) == set(want)
    for k in got:
        for stat in ["count", "min", "max", "mean", "std"]:
            np.testing.assert_allclose(got[k][stat], want[k][stat], rtol=1e-9, err_msg=f"{k}.{stat}")
    train_frames = sum(r["length"] for r in episodes_meta(ours).to_pylist() if r["split"] == "train")
    assert got["observation.state"]["count"].tolist() == [train_frames + 80]
    report = assert_check_passes(snakefarm, out)
    assert report["episodes"] == 8


def test_a_dataset_lerobot_wrote_passes_check_and_a_broken_one_fails(ours, snakefarm, tmp_path):
    root = tmp_path / "theirs"
    write_lerobot_dataset(root, ours, episodes=3)
    assert json.loads((root / "meta" / "info.json").read_text())["splits"] == {"train": "0:3"}
    # LeRobot writes snappy pages: the reader needs the codec.
    data = sorted((root / "data").rglob("*.parquet"))
    assert pq.ParquetFile(data[0]).metadata.row_group(0).column(0).compression == "SNAPPY"
    report = assert_check_passes(snakefarm, root)
    assert report["episodes"] == 3 and report["frames"] == 120

    broken = tmp_path / "broken"
    shutil.copytree(root, broken)
    first = broken / data[0].relative_to(root)
    table = pq.read_table(first)
    ts = table.column("timestamp").to_numpy().copy()
    ts[5] += 0.5
    table = table.set_column(table.schema.get_field_index("timestamp"), "timestamp", pa.array(ts, pa.float32()))
    pq.write_table(table, first, row_group_size=40)
    stats = json.loads((broken / "meta" / "stats.json").read_text())
    del stats["action"]
    (broken / "meta" / "stats.json").write_text(json.dumps(stats))
    problems = check(snakefarm, broken)["problems"]
    rules = {p["rule"] for p in problems}
    assert {"timestamp", "stats"} <= rules, problems
    assert any(p["rule"] == "timestamp" and "row 5" in p["detail"] for p in problems)
    assert any(p["rule"] == "stats" and "no statistics of action" in p["detail"] for p in problems)


def validation(uid, fraction):
    """Our split rule (docs/dataset-format.md, "Splits"): the first 8 bytes of SHA-256 of the uid below the
    fraction of 2^64."""
    return int.from_bytes(hashlib.sha256(uid.encode()).digest()[:8], "big") < fraction * 2**64


def test_the_split_is_recomputed_from_the_uid_after_an_edit(snakefarm, tmp_path):
    """LeRobot's delete_episodes and split_dataset rebuild meta/episodes from LeRobot's own columns: our `split`
    and `episode_uid` are dropped. With `--frame-provenance` the uid is in every frame, so the split survives
    any edit as a function of it (the rule below, with the fraction the dataset was converted with)."""
    snakefarm("generate", "--out", tmp_path / "raw", "--episodes", "6", "--frames-per-episode", "30",
              "--width", "32", "--height", "24", "--seed", "5", "-q")
    snakefarm("convert", tmp_path / "raw", "--out", tmp_path / "ds", "--validation-fraction", "0.3",
              "--frame-provenance", "-q")
    meta = episodes_meta(tmp_path / "ds").to_pylist()
    split_of = {r["episode_uid"]: r["split"] for r in meta}
    assert set(split_of.values()) == {"train", "validation"}
    assert all((s == "validation") == validation(u, 0.3) for u, s in split_of.items())
    ds = LeRobotDataset("local/prov", root=tmp_path / "ds")
    assert ds.meta.features["episode_uid"]["dtype"] == "string"
    out = tmp_path / "deleted"
    dataset_tools.delete_episodes(ds, [0], output_dir=out, repo_id="local/prov-deleted")
    assert "split" not in episodes_meta(out).column_names
    uids = set(frames(out).column("episode_uid").to_pylist())
    assert len(uids) == 5 and uids < set(split_of)
    assert all((split_of[u] == "validation") == validation(u, 0.3) for u in uids)
    assert_check_passes(snakefarm, out)


def test_the_mapped_arm_bag_loads_with_both_cameras_state_and_action(snakefarm, tmp_path):
    """The ROS 2 arm (tests/fixtures/ros2/sensors/arm) through examples/mappings/arm.toml: LeRobot sees both
    cameras as image features, state and action with the joint names, and the frames pyarrow reads."""
    from conftest import ROOT
    arm = ROOT / "tests" / "fixtures" / "ros2" / "sensors" / "arm"
    mapping = ROOT / "examples" / "mappings" / "arm.toml"
    root = tmp_path / "arm"
    snakefarm("convert", arm, "--out", root, "--mapping", mapping, "--episode-seconds", "1",
              "--validation-fraction", "0.5", "-q")
    assert check(snakefarm, root)["problems"] == []
    meta = LeRobotDatasetMetadata("local/arm", root=root)
    joints = [f"joint_{j}" for j in range(1, 7)]
    assert meta.fps == 10
    assert set(meta.camera_keys) == {"observation.images.front", "observation.images.wrist"}
    assert meta.features["observation.state"]["names"] == joints
    assert meta.features["action"]["names"] == joints
    ds = LeRobotDataset("local/arm", root=root)
    table = frames(root)
    assert len(ds) == table.num_rows > 0
    for i in [0, len(ds) // 2, len(ds) - 1]:
        item = ds[i]
        for cam in ("observation.images.front", "observation.images.wrist"):
            img = item[cam]
            assert tuple(img.shape) == (3, 48, 64), cam
            want = decode(table.column(cam)[i].as_py()["bytes"]).astype(np.float32) / 255.0
            assert torch.allclose(img, torch.from_numpy(want).permute(2, 0, 1), atol=1e-6), cam
        for key in ("observation.state", "action"):
            want = np.asarray(table.column(key)[i].as_py(), dtype=np.float32)
            assert torch.allclose(item[key], torch.from_numpy(want)), key
        assert item["task"] == "pick the cube"
    loader = torch.utils.data.DataLoader(ds, batch_size=8, num_workers=2, shuffle=False)
    seen = torch.cat([b["index"] for b in loader]).tolist()
    assert seen == list(range(len(ds)))


TASKS_MAPPING = """fps = 10
task_topic = "/task"
[episodes]
gap_s = 1.0
[features."observation.state"]
topic = "/joint_states"
field = "position"
names = ["shoulder", "elbow", "wrist"]
[features."action"]
derive = "next"
of = "observation.state"
"""


def test_a_task_topic_gives_lerobot_each_episodes_task(snakefarm, tmp_path):
    """tests/fixtures/ros2/sensors/tasks announces "pick the cube", "place the cube", "pick the cube" on /task
    before its three episodes (joint 0 of episode e is 10 e + 0.01 i): LeRobot's metadata holds the two texts
    and every item's `task` is its episode's."""
    from conftest import ROOT
    bag = ROOT / "tests" / "fixtures" / "ros2" / "sensors" / "tasks"
    mapping = tmp_path / "tasks.toml"
    mapping.write_text(TASKS_MAPPING)
    root = tmp_path / "tasks"
    snakefarm("convert", bag, "--out", root, "--mapping", mapping, "-q")
    assert check(snakefarm, root)["problems"] == []
    meta = LeRobotDatasetMetadata("local/tasks", root=root)
    assert meta.total_tasks == 2
    assert sorted(meta.tasks.index) == ["pick the cube", "place the cube"]
    ds = LeRobotDataset("local/tasks", root=root)
    announced = ["pick the cube", "place the cube", "pick the cube"]
    seen = set()
    for i in range(len(ds)):
        item = ds[i]
        e = int(item["observation.state"][0].item() // 10)
        assert item["task"] == announced[e], i
        seen.add(e)
    assert seen == {0, 1, 2}


def test_a_randomised_run_with_two_cameras_loads_with_both_images(snakefarm, tmp_path):
    """`generate --randomise all --cameras overhead,head` converted: LeRobot sees both cameras as image
    features with the run's shape, each item holds both images as pyarrow reads them, and meta/episodes
    (with its `rand.*` columns) loads."""
    runs, root = tmp_path / "runs", tmp_path / "ds"
    snakefarm("generate", "--out", runs, "--episodes", "3", "--frames-per-episode", "8", "--width", "48",
              "--height", "32", "--seed", "4", "--randomise", "all", "--cameras", "overhead,head", "-q")
    snakefarm("convert", runs, "--out", root, "--validation-fraction", "0.3", "-q")
    assert check(snakefarm, root)["problems"] == []
    cams = ("observation.images.head", "observation.images.overhead")
    meta = LeRobotDatasetMetadata("local/rand", root=root)
    assert set(meta.camera_keys) == set(cams)
    for cam in cams:
        assert tuple(meta.features[cam]["shape"]) == (32, 48, 3), cam
    assert "rand.physics.link_mass_kg" in meta.episodes.column_names
    ds = LeRobotDataset("local/rand", root=root)
    table = frames(root)
    assert len(ds) == table.num_rows == 24
    for i in [0, 9, len(ds) - 1]:
        item = ds[i]
        for cam in cams:
            img = item[cam]
            assert tuple(img.shape) == (3, 32, 48), cam
            want = decode(table.column(cam)[i].as_py()["bytes"]).astype(np.float32) / 255.0
            assert torch.allclose(img, torch.from_numpy(want).permute(2, 0, 1), atol=1e-6), cam
        assert not torch.equal(item[cams[0]], item[cams[1]])


def test_episodes_over_several_row_groups_load_as_one_row_group_each(snakefarm, tmp_path):
    """Episodes above the row group bytes (the hidden `--row-group-bytes`, lowered here so 600-frame episodes are
    cut after each 256-row batch) go on over several row groups of their data file: LeRobot loads the frames,
    the per-episode stats and their `delta_timestamps` windows as from one row group per episode, and LeRobot's
    `delete_episodes` keeps full stats and passes check."""
    snakefarm("generate", "--out", tmp_path / "raw", "--episodes", "3", "--frames-per-episode", "600",
              "--width", "32", "--height", "24", "--seed", "6", "-q")
    one, many = tmp_path / "one", tmp_path / "many"
    snakefarm("convert", tmp_path / "raw", "--out", one, "-q")
    snakefarm("convert", tmp_path / "raw", "--out", many, "--row-group-bytes", "4096", "-q")
    groups = [pq.ParquetFile(f).metadata.num_row_groups for f in sorted((many / "data").rglob("*.parquet"))]
    assert sum(groups) == 3 * 3, groups
    assert check(snakefarm, many)["problems"] == []
    a, b = LeRobotDataset("local/one", root=one), LeRobotDataset("local/many", root=many)
    assert len(a) == len(b) == 1800 and b.num_episodes == 3
    for i in [0, 255, 256, 599, 600, 1000, 1799]:
        x, y = a[i], b[i]
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], torch.Tensor):
                assert torch.equal(x[k], y[k]), (i, k)
            else:
                assert x[k] == y[k], (i, k)
    assert episodes_meta(one).equals(episodes_meta(many))
    windows = LeRobotDataset("local/many-w", root=many, delta_timestamps={"observation.state": [-0.1, 0.0, 0.1]})
    table = frames(many)
    state = np.array(table.column("observation.state").to_pylist(), dtype=np.float32)
    for i in [255, 256, 257, 512]:  # across the row group boundaries
        np.testing.assert_array_equal(windows[i]["observation.state"].numpy(), state[[i - 2, i, i + 2]])
    out = tmp_path / "deleted"
    dataset_tools.delete_episodes(b, [1], output_dir=out, repo_id="local/deleted")
    assert LeRobotDataset("local/deleted", root=out).num_episodes == 2
    assert_stats_are_the_datas(out)
    assert_check_passes(snakefarm, out)
