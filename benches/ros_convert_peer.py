#!/usr/bin/env python3
"""Peer of `snakefarm convert` on a ROS 2 bag: what a Python user writes today with `mcap-ros2-support` +
`pyarrow` (+ Pillow for PNG), the join `ros_convert_vs_peer.py` times against ours.

    python benches/ros_convert_peer.py BAG_DIR --out OUT --image-topic /camera/image_raw --pose-topic /tf \
        --child-frame link_1 --joints-topic /joint_states --joint-names joint_3,joint_1

Reads the bag's `.mcap` files in the order its `metadata.yaml` lists them, decoding the three topics with
`mcap_ros2.decoder.DecoderFactory` (`iter_decoded_messages`, log-time order). Join: every camera frame
(sensor_msgs/Image rgb8, its row padding dropped) takes the latest pose (the transform to the child frame in a
tf2_msgs/TFMessage: x, y and the yaw of the quaternion) and the latest joint positions picked by name, each at
or before the frame's log time and at most one frame period old; a frame without both is dropped. Each frame
is PNG-encoded with Pillow (`compress_level=1`, its fastest zlib level: the closest to our fast encoder).
Rows go to OUT/data.parquet (pyarrow, zstd, a row group per 256 rows): `observation.image` as the Hugging Face
`{bytes, path}` struct, `observation.state` (x, y, yaw, joints), `timestamp`, `frame_index`, `sim_time_ns`.
Prints the number of rows written.
"""
import argparse
import io
import math
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from PIL import Image

ROWS_PER_GROUP = 256
SCHEMA = pa.schema([
    pa.field("observation.image", pa.struct([pa.field("bytes", pa.binary()), pa.field("path", pa.string())])),
    pa.field("observation.state", pa.list_(pa.float32())),
    pa.field("timestamp", pa.float32()),
    pa.field("frame_index", pa.int64()),
    pa.field("sim_time_ns", pa.int64()),
])


def bag_files(bag: Path):
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    names = meta.get("relative_file_paths") or [f["path"] for f in meta.get("files", [])]
    return [bag / Path(n).name for n in names]


def yaw(q):
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def png(img):
    w, h, step = img.width, img.height, img.step
    if img.encoding != "rgb8":
        raise SystemExit(f"encoding {img.encoding} not handled by the peer")
    pil = Image.frombuffer("RGB", (w, h), bytes(img.data), "raw", "RGB", step, 1)
    buf = io.BytesIO()
    pil.save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--image-topic", required=True)
    ap.add_argument("--pose-topic", required=True)
    ap.add_argument("--child-frame", required=True)
    ap.add_argument("--joints-topic", required=True)
    ap.add_argument("--joint-names", required=True)
    args = ap.parse_args()
    names = args.joint_names.split(",")
    tolerance_ns = int(1e9 / args.fps)
    args.out.mkdir(parents=True)
    writer = pq.ParquetWriter(args.out / "data.parquet", SCHEMA, compression="zstd")
    pose = joints = None  # (log_time_ns, values)
    rows = {n: [] for n in SCHEMA.names}
    written = 0

    def flush():
        nonlocal rows
        if not rows["frame_index"]:
            return
        arrays = [pa.array(rows[n], SCHEMA.field(n).type) for n in SCHEMA.names]
        writer.write_table(pa.Table.from_arrays(arrays, schema=SCHEMA))
        rows = {n: [] for n in SCHEMA.names}

    topics = [args.image_topic, args.pose_topic, args.joints_topic]
    for path in bag_files(args.bag):
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _schema, channel, message, msg in reader.iter_decoded_messages(topics=topics):
                t = message.log_time
                if channel.topic == args.pose_topic:
                    for tr in msg.transforms:
                        if tr.child_frame_id == args.child_frame:
                            tl = tr.transform.translation
                            pose = (t, [tl.x, tl.y, yaw(tr.transform.rotation)])
                            break
                elif channel.topic == args.joints_topic:
                    by_name = dict(zip(msg.name, msg.position))
                    if all(n in by_name for n in names):
                        joints = (t, [by_name[n] for n in names])
                else:
                    if pose is None or joints is None or t - pose[0] > tolerance_ns or t - joints[0] > tolerance_ns:
                        continue
                    rows["observation.image"].append({"bytes": png(msg), "path": None})
                    rows["observation.state"].append(pose[1] + joints[1])
                    rows["timestamp"].append(written / args.fps)
                    rows["frame_index"].append(written)
                    rows["sim_time_ns"].append(t)
                    written += 1
                    if len(rows["frame_index"]) >= ROWS_PER_GROUP:
                        flush()
    flush()
    writer.close()
    print(written)


if __name__ == "__main__":
    main()
