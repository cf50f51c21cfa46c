"""The figure scripts of docs/ against what the simulator draws: `docs/figures/robot_iou_bound.py` redraws the
snake from its recorded link poses the way the simulator does (camera, link sizes and colours of the fixed
arena), so its figure for the true poses is an IoU near 1 only while its conventions (the image's y axis, the
link ends, the stroke's width) are the simulator's; drawing the links off by more must score lower."""
import json
import subprocess
import sys

from conftest import ROOT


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
