"""A foreign recording for the interop tests, written with the Python tools a user of another stack would pick:
`mcap-protobuf-support`'s Writer (zstd chunks, schemas embedded as FileDescriptorSets) and Pillow.

One long recording at 20 fps on two protobuf channels whose names are not ours:
  /camera      foxglove.CompressedImage  128×128 RGB PNG: a grey floor, a dark wall, a chain of coloured discs
  /snake/head  foxglove.PoseInFrame      the first disc's position in metres (6 × 4 m arena), yaw as a quaternion

Deterministic for a given seed. Run as a script to write a file: `python foreign_mcap.py OUT.mcap --frames 900`.
"""
import argparse
import io
import math

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from mcap_protobuf.writer import Writer
from PIL import Image, ImageDraw

SIZE_PX = 128
ARENA_W_M, ARENA_H_M = 6.0, 4.0
PX_PER_M = 20.0
FPS = 20
START_NS = 1_700_000_000 * 1_000_000_000
DISCS = 8
SPEED_M_S = 0.8


def px_from_world(x_m, y_m):
    x0 = (SIZE_PX - ARENA_W_M * PX_PER_M) / 2
    y0 = (SIZE_PX - ARENA_H_M * PX_PER_M) / 2
    return x0 + x_m * PX_PER_M, y0 + (ARENA_H_M - y_m) * PX_PER_M


def background():
    im = Image.new("RGB", (SIZE_PX, SIZE_PX), (30, 30, 30))
    d = ImageDraw.Draw(im)
    (x0, y1), (x1, y0) = px_from_world(0, 0), px_from_world(ARENA_W_M, ARENA_H_M)
    d.rectangle((x0 - 4, y0 - 4, x1 + 4, y1 + 4), fill=(55, 50, 45))
    d.rectangle((x0, y0, x1, y1), fill=(128, 128, 128))
    return im


def write(path, frames, seed=7, camera_topic="/camera", pose_topic="/snake/head"):
    """Writes `frames` frames to `path`; returns the head positions written, one (x_m, y_m) per frame."""
    rng = np.random.default_rng(seed)
    bg = background()
    x, y, yaw, turn = ARENA_W_M / 2, ARENA_H_M / 2, float(rng.uniform(-math.pi, math.pi)), 0.0
    trail = [(x, y)] * (DISCS * 4)
    heads = []
    with open(path, "wb") as f:
        w = Writer(f)
        w.add_metadata("episode", {"episode_id": f"foreign-{seed}", "seed": str(seed), "fps": str(FPS)})
        pose, img = PoseInFrame(), CompressedImage()
        pose.frame_id, img.frame_id, img.format = "world", "camera", "png"
        for i in range(frames):
            turn = 0.9 * turn + 0.1 * float(rng.normal(0.0, 2.5))
            if not (0.4 < x < ARENA_W_M - 0.4 and 0.4 < y < ARENA_H_M - 0.4):
                to_centre = math.atan2(ARENA_H_M / 2 - y, ARENA_W_M / 2 - x)
                turn = 4.0 * ((to_centre - yaw + math.pi) % (2 * math.pi) - math.pi)
            yaw = (yaw + turn / FPS + math.pi) % (2 * math.pi) - math.pi
            x = min(max(x + math.cos(yaw) * SPEED_M_S / FPS, 0.05), ARENA_W_M - 0.05)
            y = min(max(y + math.sin(yaw) * SPEED_M_S / FPS, 0.05), ARENA_H_M - 0.05)
            trail = [(x, y)] + trail[:-1]
            heads.append((x, y))
            t_ns = START_NS + i * (1_000_000_000 // FPS)
            sec, nsec = divmod(t_ns, 1_000_000_000)

            pose.timestamp.seconds, pose.timestamp.nanos = sec, nsec
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x, y, 0.0
            pose.pose.orientation.z, pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            w.write_message(pose_topic, pose, log_time=t_ns, publish_time=t_ns, sequence=i)

            im = bg.copy()
            d = ImageDraw.Draw(im)
            for k in range(DISCS - 1, -1, -1):
                px, py = px_from_world(*trail[k * 4])
                r = 4.5 if k == 0 else 3.5
                d.ellipse((px - r, py - r, px + r, py + r), fill=(230, 200 - 20 * k, 40 + 25 * k))
            buf = io.BytesIO()
            im.save(buf, format="PNG")
            img.timestamp.seconds, img.timestamp.nanos = sec, nsec
            img.data = buf.getvalue()
            w.write_message(camera_topic, img, log_time=t_ns, publish_time=t_ns, sequence=i)
        w.finish()
    return heads


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    write(args.out, args.frames, args.seed)
