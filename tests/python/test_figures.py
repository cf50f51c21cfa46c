"""The figure scripts of docs/ against what the simulator draws: `docs/figures/robot_iou_bound.py` redraws the
snake from its recorded link poses the way the simulator does (camera, link sizes and colours of the fixed
arena), so its figure for the true poses is an IoU near 1 only while its conventions (the image's y axis, the
link ends, the stroke's width) are the simulator's; drawing the links off by more must score lower."""
import importlib.util
import json
import subprocess
import sys

import numpy as np
from conftest import ROOT


def test_the_overlays_chain_is_the_trainers():
    """keypoint_overlay.py draws `--keypoint-positions kinematic` models through its own copy of
    train::kinematic's forward pass; these are the hand-computed positions of that module's own test."""
    spec = importlib.util.spec_from_file_location("keypoint_overlay", ROOT / "docs" / "figures" / "keypoint_overlay.py")
    overlay = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(overlay)
    # Root (0.1, -0.3); directions (3, 4) and (0, -2), of any length; segments of 0.2.
    raw = np.array([0.1, 3.0, 0.0, -0.3, 4.0, -2.0])
    pos = overlay.chain(raw, 0.2, centred=False)
    assert np.allclose(pos, [0.1, 0.22, 0.22, -0.3, -0.14, -0.34], atol=1e-5), pos
    centred = overlay.chain(raw, 0.2, centred=True)
    assert np.allclose([centred[:3].mean(), centred[3:].mean()], [0.1, -0.3]), centred
    assert np.allclose(np.diff(centred[:3]), np.diff(pos[:3])) and np.allclose(np.diff(centred[3:]), np.diff(pos[3:]))


def test_the_iou_bound_redraws_the_simulators_robot(snakefarm, tmp_path):
    snakefarm("generate", "--out", tmp_path / "raw", "--episodes", "5", "--frames-per-episode", "80",
              "--seed", "3", "--jobs", "2")
    snakefarm("convert", tmp_path / "raw", "--out", tmp_path / "ds", "--validation-fraction", "0.4")
    out = subprocess.run([sys.executable, str(ROOT / "docs" / "figures" / "robot_iou_bound.py"), str(tmp_path / "ds"),
                          "--every", "2", "--json"], capture_output=True, text=True, check=True).stdout
    rows = json.loads(out)
    truth, *moved = rows
    assert truth["links_from"] == "the true poses"
    assert truth["robot_iou"] > 0.8, rows
    # Each row moves the links further than the one before; the overlap falls with it, to well under the truth's.
    ious = [truth["robot_iou"]] + [r["robot_iou"] for r in moved]
    errors = [r["link_error_cm"] for r in moved]
    assert errors == sorted(errors) and errors[0] > 0, rows
    assert moved[-1]["robot_iou"] < 0.5 * truth["robot_iou"], rows
    assert ious[0] > ious[2] > ious[4] > ious[6], rows
