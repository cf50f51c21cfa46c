"""A dataset converted with a feature mapping (`convert --mapping examples/mappings/arm.toml` on the ROS 2 arm
bag of tests/fixtures/ros2/sensors) read by the real loaders: Hugging Face `datasets` decodes both cameras as
images, pyarrow sees the float vectors with the names `info.json` gives, and the values are the bag's formulas
(tests/fixtures/ros2/sensors/README.md)."""
import json
import math

import datasets
import pyarrow.parquet as pq
import pytest

from conftest import ROOT

ARM = ROOT / "tests" / "fixtures" / "ros2" / "sensors" / "arm"
MAPPING = ROOT / "examples" / "mappings" / "arm.toml"
JOINTS = [f"joint_{j}" for j in range(1, 7)]


@pytest.fixture(scope="module")
def arm(snakefarm, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("arm")
    # Cut into 1 s episodes so that both splits have some.
    report = json.loads(snakefarm("convert", "--frame-provenance", ARM, "--out", tmp / "ds", "--mapping", MAPPING,
                                  "--episode-seconds", "1", "--validation-fraction", "0.5", "-q").stdout)
    return tmp / "ds", report


def test_datasets_decodes_both_cameras_and_pyarrow_sees_the_names(arm, snakefarm):
    root, report = arm
    check = json.loads(snakefarm("check", root, "--json", "-q").stdout)
    assert check["problems"] == []
    info = json.loads((root / "meta" / "info.json").read_text())
    features = info["features"]
    assert features["observation.state"]["names"] == JOINTS
    assert features["action"]["names"] == JOINTS
    assert features["observation.gripper_pose"]["shape"] == [7]
    for cam in ("observation.images.front", "observation.images.wrist"):
        assert features[cam]["dtype"] == "image"
        assert features[cam]["shape"] == [48, 64, 3]

    ds = datasets.load_dataset(str(root), cache_dir=str(root.parent / "hf-cache"))
    assert sum(ds[s].num_rows for s in ds) == report["frames"] > 0
    split = next(iter(ds.keys()))
    row = ds[split][0]
    for cam in ("observation.images.front", "observation.images.wrist"):
        img = row[cam]
        assert img.size == (64, 48) and img.mode == "RGB"
    assert len(row["observation.state"]) == 6
    assert len(row["action"]) == 6

    manifest = json.loads((root / "manifest.json").read_text())
    for f in manifest["files"]:
        table = pq.read_table(root / f["path"])
        assert table.num_rows == f["rows"]
        schema = table.schema
        assert {"observation.images.front", "observation.images.wrist", "observation.state", "action",
                "observation.gripper_pose"} <= set(schema.names)
        hf = json.loads(schema.metadata[b"huggingface"])
        assert set(hf["info"]["features"]) == {"observation.images.front", "observation.images.wrist"}
        # Joint j of the state at a frame is message 10k of /joint_states: j·0.1 + 10k·0.001, where the
        # frame's grid time is T0 + 100 ms·k (sim_time_ns).
        t0 = 1_700_000_000 * 10**9
        for state, t in zip(table.column("observation.state").to_pylist(),
                            table.column("sim_time_ns").to_pylist()):
            k = round((t - t0) / 1e8)
            for j, v in enumerate(state, start=1):
                assert math.isclose(v, j * 0.1 + (10 * k) * 0.001, rel_tol=1e-6)


TASKS_MAPPING = """fps = 10
task_topic = "/task"
[episodes]
gap_s = 1.0
[features."observation.state"]
topic = "/joint_states"
field = "position"
names = ["shoulder", "elbow", "wrist"]
"""


def test_tasks_from_a_topic_read_in_duckdb_and_a_wrong_episode_task_fails_check(snakefarm, tmp_path):
    """The tasks bag's three announced episodes: DuckDB joins the frames with meta/tasks and sees each
    episode's text; an edit that gives one episode another task in meta/episodes fails `check`'s tasks rule."""
    import duckdb
    import pyarrow as pa

    bag = ROOT / "tests" / "fixtures" / "ros2" / "sensors" / "tasks"
    mapping = tmp_path / "tasks.toml"
    mapping.write_text(TASKS_MAPPING)
    root = tmp_path / "ds"
    snakefarm("convert", bag, "--out", root, "--mapping", mapping, "-q")
    rows = duckdb.sql(
        f"""select floor(d."observation.state"[1] / 10)::int as e, t.task, count(*) as n
            from read_parquet('{root}/data/*/*.parquet') d
            join read_parquet('{root}/meta/tasks.parquet') t using (task_index)
            group by all order by e"""
    ).fetchall()
    assert [(e, task) for e, task, _ in rows] == [
        (0, "pick the cube"), (1, "place the cube"), (2, "pick the cube")]
    assert all(n > 0 for _, _, n in rows)
    report = json.loads(snakefarm("check", root, "--json", "-q").stdout)
    assert report["problems"] == []

    path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(path)
    tasks = table.column("tasks").to_pylist()
    tasks[0] = ["stack the cubes"]
    i = table.schema.get_field_index("tasks")
    pq.write_table(table.set_column(i, table.schema.field(i), pa.array(tasks, table.schema.field(i).type)), path)
    done = snakefarm("check", root, "--json", "-q", check=False)
    assert done.returncode == 1
    problems = json.loads(done.stdout)["problems"]
    assert any(p["rule"] == "tasks" and "stack the cubes" in p["detail"] for p in problems), problems
