#!/usr/bin/env python3
"""How well a decoder could draw the robot, at most, given how well it knows where the links are: the report's
`robot_iou` of a "decoder" that draws the snake exactly as the simulator does (one round-joined stroke of the
links' diameter through the link ends, the head link in its own colour), from link poses that are off by a known
amount, scored against the validation frames exactly as `train` scores a reconstruction (the frames box-averaged
to the training size, the empty arena the per-pixel median of 255 evenly spaced training frames, a pixel the
robot's where some colour differs from it by more than 0.25).

    python3 docs/figures/robot_iou_bound.py DATASET_DIR [MODEL_DIR] [--size 64] [--every 4]

Rows: the true poses (the drawing's own fidelity, close to 1), the true poses with every link moved by an
isotropic Gaussian error of σ cm, and, with MODEL_DIR (`snakefarm train --out`, which holds `codes.parquet`),
the poses read from the code by a ridge probe fitted on the training split (each link's x, y, cos yaw, sin yaw).
The camera and the snake's sizes are the fixed arena's (`snakefarm generate --print-config`: `sim.camera`,
`sim.snake`); a dataset whose look or camera was randomised (`rand.appearance.*`, `rand.camera.*` in
meta/episodes) is refused. Needs numpy, pyarrow and Pillow."""
import argparse
import io
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from PIL import Image, ImageDraw

VIEW_M = 6.4  # sim.camera.view_m
LINK_LENGTH_M = 3.5 / 18  # sim.snake.link_length_m
LINK_RADIUS_M = 0.05  # sim.snake.link_radius_m
BODY_RGB = (214, 70, 38)  # sim.camera.body_rgb
HEAD_RGB = (250, 214, 40)  # sim.camera.head_rgb
THRESHOLD = 0.25  # train::foreground::ROBOT_THRESHOLD
SUPER = 8  # supersampling of the drawing, per axis


def box(img, side):
    """Box-averages an [H, W, 3] image to [side, side, 3] (train's scaling of whole pixel blocks)."""
    f = img.shape[0] // side
    return img.reshape(side, f, side, f, -1).mean(axis=(1, 3))


def load(dataset_dir, side):
    frames, keys, links = [], [], []
    for path in sorted((Path(dataset_dir) / "data").rglob("*.parquet")):
        t = pq.read_table(path, columns=["episode_index", "frame_index", "observation.image",
                                         "observation.link_poses"])
        eps, frs = t.column("episode_index").to_pylist(), t.column("frame_index").to_pylist()
        for ep, fr, img, lp in zip(eps, frs, t.column("observation.image").to_pylist(),
                                   t.column("observation.link_poses").to_pylist()):
            rgb = np.asarray(Image.open(io.BytesIO(img["bytes"])).convert("RGB"), dtype=np.float32) / 255
            frames.append(box(rgb, side))
            keys.append((ep, fr))
            links.append(np.asarray(lp, dtype=np.float64).reshape(-1, 3))
    return np.stack(frames), keys, np.stack(links)


def draw(links, side, background):
    """The snake drawn as the simulator draws it, over the empty arena, at the training size."""
    big = side * SUPER
    scale = big / VIEW_M
    img = Image.fromarray((np.repeat(np.repeat(background, SUPER, 0), SUPER, 1) * 255).astype(np.uint8))
    d = ImageDraw.Draw(img)
    half = 0.5 * LINK_LENGTH_M

    def px(x, y):
        return (big / 2 + scale * x, big / 2 - scale * y)

    def end(pose, sign):
        x, y, yaw = pose
        return (x + sign * half * np.cos(yaw), y + sign * half * np.sin(yaw))

    width = 2 * LINK_RADIUS_M * scale
    points = [end(links[0], 1.0)]
    for a, b in zip(links[:-1], links[1:]):
        (ax, ay), (bx, by) = end(a, -1.0), end(b, 1.0)
        points.append((0.5 * (ax + bx), 0.5 * (ay + by)))
    points.append(end(links[-1], -1.0))

    def stroke(pts, rgb):
        pts = [px(*p) for p in pts]
        d.line(pts, fill=rgb, width=max(1, round(width)), joint="curve")
        for p in (pts[0], pts[-1]):  # round caps
            r = width / 2
            d.ellipse([p[0] - r, p[1] - r, p[0] + r, p[1] + r], fill=rgb)

    stroke(points, BODY_RGB)
    stroke([end(links[0], 1.0), end(links[0], -1.0)], HEAD_RGB)
    return box(np.asarray(img, dtype=np.float32) / 255, side)


def mask(img, background):
    return (np.abs(img - background) > THRESHOLD).any(axis=-1)


def iou(frames, drawn_links, background, side):
    inter = union = 0
    for frame, links in zip(frames, drawn_links):
        seen, drawn = mask(frame, background), mask(draw(links, side, background), background)
        inter += np.logical_and(seen, drawn).sum()
        union += np.logical_or(seen, drawn).sum()
    return inter / union


def ridge(x, y, lam=1e-6):
    mu, sd = x.mean(0), x.std(0) + 1e-8
    z = np.hstack([(x - mu) / sd, np.ones((len(x), 1))])
    w = np.linalg.solve(z.T @ z + lam * len(x) * np.eye(z.shape[1]), z.T @ y)
    return lambda q: np.hstack([(q - mu) / sd, np.ones((len(q), 1))]) @ w


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset_dir")
    ap.add_argument("model_dir", nargs="?")
    ap.add_argument("--size", type=int, default=64, help="the training image size (train --image-size)")
    ap.add_argument("--every", type=int, default=4, help="score every N-th validation frame")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    args = ap.parse_args()
    drawn = {f.name for path in (Path(args.dataset_dir) / "meta" / "episodes").rglob("*.parquet")
             for f in pq.read_schema(path) if f.name.startswith(("rand.appearance", "rand.camera"))}
    if drawn:
        raise SystemExit(f"{args.dataset_dir}: its episodes have a randomised look or camera ({sorted(drawn)[0]} "
                         "in meta/episodes); this script draws with the fixed arena's camera and colours")
    frames, keys, links = load(args.dataset_dir, args.size)
    # meta/info.json's splits are episode ranges ("train": "0:13"), as LeRobot writes them.
    split = {}
    for name, span in json.loads((Path(args.dataset_dir) / "meta" / "info.json").read_text())["splits"].items():
        lo, hi = map(int, span.split(":"))
        split.update({ep: name for ep in range(lo, hi)})
    codes = None
    if args.model_dir:
        c = pq.read_table(Path(args.model_dir) / "codes.parquet").to_pydict()
        by_key = {(e, f): np.asarray(v) for e, f, v in zip(c["episode_index"], c["frame_index"], c["code"])}
        codes = np.stack([by_key[k] for k in keys])
    is_train = np.array([split.get(ep) == "train" for ep, _ in keys])
    is_val = np.array([split.get(ep) == "validation" for ep, _ in keys])
    train_idx = np.flatnonzero(is_train)
    background = np.median(frames[train_idx[np.linspace(0, len(train_idx) - 1, 255).astype(int)]], axis=0)
    val = np.flatnonzero(is_val)[:: args.every]
    rows = []
    rng = np.random.default_rng(0)
    truth = links[val]
    rows.append(("the true poses", 0.0, iou(frames[val], truth, background, args.size)))
    for sigma_cm in [1, 2, 3, 5, 8, 12]:
        moved = truth.copy()
        moved[:, :, :2] += rng.normal(0, sigma_cm / 100, size=moved[:, :, :2].shape)
        rows.append((f"the true poses, each link moved by N(0, {sigma_cm} cm) per axis",
                     100 * np.linalg.norm(moved[:, :, :2] - truth[:, :, :2], axis=-1).mean(),
                     iou(frames[val], moved, background, args.size)))
    if codes is not None:
        # The report's probe (train::eval::probe: least squares, a negligible ridge), on each link's x, y and the
        # cosine and sine of its yaw.
        target = np.concatenate([links[:, :, :2], np.cos(links[:, :, 2:]), np.sin(links[:, :, 2:])], axis=-1)
        probe = ridge(codes[train_idx], target[train_idx].reshape(len(train_idx), -1))
        out = probe(codes[val]).reshape(len(val), links.shape[1], 4)
        read = np.concatenate([out[:, :, :2], np.arctan2(out[:, :, 3:], out[:, :, 2:3])], axis=-1)
        rows.append(("the code, through a linear probe",
                     100 * np.linalg.norm(read[:, :, :2] - truth[:, :, :2], axis=-1).mean(),
                     iou(frames[val], read, background, args.size)))
    if args.json:
        print(json.dumps([{"links_from": r, "link_error_cm": e, "robot_iou": i} for r, e, i in rows]))
        return
    print(f"{len(val)} validation frames at {args.size}² (a pixel is {100 * VIEW_M / args.size:.1f} cm, the robot "
          f"{200 * LINK_RADIUS_M:.0f} cm wide)\n")
    print("| links drawn from | mean link-position error (cm) | robot_iou |")
    print("|---|---|---|")
    for r, e, i in rows:
        print(f"| {r} | {e:.1f} | {i:.3f} |")

if __name__ == "__main__":
    main()
