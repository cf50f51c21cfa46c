"""ROS convert interop: `snakefarm convert` of the rosbag2 arm bag in `tests/fixtures/ros2/sensors/arm/` (split over
two files, read as one recording) loaded with Hugging Face `datasets` and `pyarrow`, its values compared with
what `rosbags` decodes from the bag itself: each frame's image (sensor_msgs/Image rgb8 with row padding), the
gripper pose from /tf and the joints taken by name from /joint_states (the latest message at or before the
frame's log time), and the frame times."""
import io
import json
import math
from pathlib import Path

import datasets
import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

ROOT = Path(__file__).resolve().parents[2]
ARM = ROOT / "tests" / "fixtures" / "ros2" / "sensors" / "arm"
JOINTS = [f"joint_{j}" for j in range(1, 7)]


def yaw(q):
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


@pytest.fixture(scope="module")
def bag():
    """Every message of the arm bag as rosbags decodes it: {topic: [(log_time_ns, message)]}."""
    out = {}
    with AnyReader([ARM], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


@pytest.fixture(scope="module")
def arm(snakefarm, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("arm")
    proc = snakefarm("convert", "--frame-provenance", ARM, "--out", tmp / "ds", "--fps", "10",
                     "--image-topic", "/camera/front/image_raw", "--pose-topic", "/tf",
                     "--pose-child-frame", "gripper", "--joint-states-topic", "/joint_states",
                     "--joint-names", ",".join(JOINTS), "--validation-fraction", "0", "-q")
    return tmp / "ds", json.loads(proc.stdout)


def latest(messages, t):
    """The last message logged at or before t."""
    before = [m for lt, m in messages if lt <= t]
    assert before, t
    return before[-1]


def test_arm_bag_loads_with_datasets_and_pyarrow_and_matches_rosbags(arm, bag, snakefarm):
    root, report = arm
    assert json.loads(snakefarm("check", root, "--json", "-q").stdout)["problems"] == []
    cameras = bag["/camera/front/image_raw"]
    assert report["episodes"] == 1 and report["frames"] == len(cameras) == 40

    manifest = json.loads((root / "manifest.json").read_text())
    assert len(manifest["files"]) == 1, manifest["files"]
    table = pq.read_table(root / manifest["files"][0]["path"])
    assert table.num_rows == 40
    # The frame times are the camera messages' log times, across both files of the bag.
    assert table.column("sim_time_ns").to_pylist() == [t for t, _ in cameras]
    assert set(table.column("episode_index").to_pylist()) == {0}

    ds = datasets.load_dataset(str(root), cache_dir=str(root.parent / "hf-cache"))
    train = ds["train"]
    assert train.num_rows == 40
    by_frame = {row["frame_index"]: row for row in train}
    for k in (0, 1, 19, 20, 39):
        t, img_msg = cameras[k]
        row = by_frame[k]
        # The image, pixel for pixel: the message's rows without their padding.
        h, w, step = img_msg.height, img_msg.width, img_msg.step
        assert step > w * 3
        want = np.frombuffer(img_msg.data, dtype=np.uint8).reshape(h, step)[:, : w * 3].reshape(h, w, 3)
        got = row["observation.image"]
        assert got.size == (w, h) and got.mode == "RGB"
        assert np.array_equal(np.asarray(got), want), k
        # The joints of --joint-names, in that order, from the latest joint state by name.
        js = latest(bag["/joint_states"], t)
        position = dict(zip(js.name, js.position))
        assert js.name != JOINTS
        np.testing.assert_array_equal(
            np.array(row["observation.joint_positions"], dtype=np.float32),
            np.array([position[n] for n in JOINTS], dtype=np.float32),
        )
        # The gripper's transform in the latest /tf message.
        tf = latest(bag["/tf"], t)
        g = next(x for x in tf.transforms if x.child_frame_id == "gripper")
        want_pose = [g.transform.translation.x, g.transform.translation.y, yaw(g.transform.rotation)]
        np.testing.assert_allclose(row["observation.head_pose"], want_pose, rtol=0, atol=1e-6)
        assert row["observation.state"][3:] == row["observation.joint_positions"]

    # pyarrow reads the PNG bytes the loader decoded.
    png = table.column("observation.image").combine_chunks().field("bytes")[5].as_py()
    assert Image.open(io.BytesIO(png)).size == (64, 48)
