#!/usr/bin/env python3
"""Peer of `snakefarm convert --mapping` on a ROS 2 bag: what a Python user writes today with the `rosbags`
readers + `pyarrow` (+ Pillow for PNG), the mapping and resampling `ros_multicam_vs_peer.py` times against ours.

    python benches/ros_multicam_peer.py BAG_DIR --out OUT --mapping benches/ros_multicam.toml

Takes the mapping's `fps`, its image features (`observation.images.<name>` ← `topic`: sensor_msgs/Image rgb8 or
sensor_msgs/CompressedImage jpeg/png) and its vector features (`topic`, `field`, `names`: a JointState's
`field` array picked and ordered by its `name`), with the default tolerance of one frame period: the subset of
`docs/mapping.md` the benchmark's mapping uses (anything else is refused).

Reads the bag with `rosbags.highlevel.AnyReader` (its files in order, messages in log-time order), deserializing
the mapped topics (`deserialize_cdr`). Resampling as ours does (`docs/mapping.md`, "Resampling"): the grid
starts at the first mapped message, frame k at `start + k / fps`; at each grid time every feature takes its
latest message at or before that time if it is at most the tolerance old; frames before every feature has had
a message are the lead-in (not written), a later frame lacking a feature is dropped. Images as ours stores them:
rgb8 encoded as PNG, JPEG decoded and encoded as PNG, PNG passed through (Pillow, `compress_level=1`, its fastest
zlib level: the closest to our fast encoder). Rows go to OUT/data.parquet (pyarrow, zstd, a row group per 128
rows): each image as the Hugging Face `{bytes, path}` struct, each vector as `list<float32>`, `timestamp`,
`frame_index`, `sim_time_ns`. No statistics, no metadata (less work than ours). Prints the rows written.
"""
import argparse
import io
import tomllib
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image
from rosbags.highlevel import AnyReader

ROWS_PER_GROUP = 128
IMAGE = pa.struct([pa.field("bytes", pa.binary()), pa.field("path", pa.string())])


def load_mapping(path: Path):
    m = tomllib.loads(path.read_text())
    known = {"fps", "task", "features"}
    if set(m) - known:
        raise SystemExit(f"the peer does not handle {sorted(set(m) - known)}")
    images, vectors = [], []
    for name, f in sorted(m["features"].items()):
        if name.startswith("observation.images."):
            if set(f) - {"topic"}:
                raise SystemExit(f"{name}: the peer handles `topic` only")
            images.append((name, f["topic"]))
        else:
            if set(f) - {"topic", "field", "names"}:
                raise SystemExit(f"{name}: the peer handles `topic`, `field`, `names` only")
            vectors.append((name, f["topic"], f["field"], f["names"]))
    return int(m.get("fps", 20)), images, vectors


def png_of(msg) -> bytes:
    if hasattr(msg, "encoding"):  # sensor_msgs/Image
        if msg.encoding != "rgb8":
            raise SystemExit(f"encoding {msg.encoding} not handled by the peer")
        pil = Image.frombuffer("RGB", (msg.width, msg.height), msg.data.tobytes(), "raw", "RGB", msg.step, 1)
    else:  # sensor_msgs/CompressedImage
        data = msg.data.tobytes()
        if "png" in msg.format.lower():
            return data
        pil = Image.open(io.BytesIO(data)).convert("RGB")
    buf = io.BytesIO()
    pil.save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--mapping", type=Path, required=True)
    args = ap.parse_args()
    fps, images, vectors = load_mapping(args.mapping)
    period_ns = 10**9 // fps
    tolerance_ns = period_ns
    features = [n for n, _ in images] + [v[0] for v in vectors]
    schema = pa.schema(
        [pa.field(n, IMAGE) for n, _ in images]
        + [pa.field(v[0], pa.list_(pa.float32())) for v in vectors]
        + [pa.field("timestamp", pa.float32()), pa.field("frame_index", pa.int64()),
           pa.field("sim_time_ns", pa.int64())])
    by_topic = {}  # topic → [(feature, kind, field, names)]
    for n, t in images:
        by_topic.setdefault(t, []).append((n, "image", None, None))
    for n, t, field, names in vectors:
        by_topic.setdefault(t, []).append((n, "vector", field, names))
    args.out.mkdir(parents=True)
    writer = pq.ParquetWriter(args.out / "data.parquet", schema, compression="zstd")
    latest = {}  # feature → (t_ns, message or values): images are encoded only when a frame takes them
    rows = {n: [] for n in schema.names}
    written = 0

    def flush():
        nonlocal rows
        if rows["frame_index"]:
            arrays = [pa.array(rows[n], schema.field(n).type) for n in schema.names]
            writer.write_table(pa.Table.from_arrays(arrays, schema=schema))
            rows = {n: [] for n in schema.names}

    def frame(g_ns: int):
        nonlocal written
        values = []
        for f in features:
            v = latest.get(f)
            if v is None or g_ns - v[0] > tolerance_ns:
                return written > 0  # lead-in until every feature has had a message; later: dropped
            values.append(v[1])
        for (n, _), msg in zip(images, values):
            rows[n].append({"bytes": png_of(msg), "path": None})
        for (n, *_), v in zip(vectors, values[len(images):]):
            rows[n].append(v)
        rows["timestamp"].append(np.float32(np.float64(written) / fps))
        rows["frame_index"].append(written)
        rows["sim_time_ns"].append(g_ns)
        written += 1
        if len(rows["frame_index"]) >= ROWS_PER_GROUP:
            flush()
        return True

    start = last = None
    k = 0
    with AnyReader([args.bag]) as reader:
        conns = [c for c in reader.connections if c.topic in by_topic]
        for conn, t, raw in reader.messages(connections=conns):
            if start is None:
                start = t
            last = t
            # Every grid time before this message takes the messages before it.
            while start + k * period_ns < t:
                frame(start + k * period_ns)
                k += 1
            msg = reader.deserialize(raw, conn.msgtype)
            for feature, kind, field, names in by_topic[conn.topic]:
                if kind == "image":
                    latest[feature] = (t, msg)
                else:
                    by_name = dict(zip(msg.name, getattr(msg, field)))
                    if all(n in by_name for n in names):
                        latest[feature] = (t, [float(by_name[n]) for n in names])
        while start is not None and start + k * period_ns <= last:
            frame(start + k * period_ns)
            k += 1
    flush()
    writer.close()
    print(written)


if __name__ == "__main__":
    main()
