import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import write_stack

from modar.cli import main

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "assets" / "demo"


def run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_dof_reproduces_table_2(capsys):
    code, out, _ = run(
        [
            "dof",
            "--focal-length",
            "12",
            "35",
            "55",
            "--aperture",
            "2",
            "5",
            "7.857143",
            "--distance",
            "500",
            "--coc",
            "0.007",
            "--json",
        ],
        capsys,
    )
    assert code == 0
    rows = json.loads(out)
    assert [round(r["dof_mm"], 1) for r in rows] == [145.3, 18.6, 7.2]
    assert [round(r["image_distance_mm"], 4) for r in rows] == [12.2951, 37.6344, 61.7978]


def test_dof_table_text_and_f_number(capsys):
    code, out, _ = run(
        ["dof", "--focal-length", "12", "--f-number", "6", "--distance", "500", "1065"], capsys
    )
    assert code == 0
    lines = out.strip().splitlines()
    assert lines[0].split()[:2] == ["f", "mm"] and len(lines) == 3


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["dof", "--focal-length", "12", "35", "--aperture", "2", "5", "7", "--distance", "500"],
            "give 1 or 3 values",
        ),
        (["dof", "--focal-length", "12", "--distance", "500"], "give --aperture"),
        (
            ["dof", "--focal-length", "12", "--aperture", "2", "--distance", "5"],
            "must exceed the focal length",
        ),
    ],
)
def test_dof_errors_are_one_line_exit_2(capsys, args, message):
    code, out, err = run(args, capsys)
    assert code == 2
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_info_and_depth_on_a_small_stack(tmp_path, capsys, rng):
    base = (rng.random((40, 60)) * 255).astype(np.uint8)
    import cv2

    frames = [cv2.GaussianBlur(base, (0, 0), s) for s in (2.0, 0.5, 2.0)]
    folder = write_stack(
        tmp_path / "s", frames, [{"distance_mm": d} for d in (300.0, 400.0, 500.0)]
    )
    code, out, _ = run(["info", str(folder)], capsys)
    assert code == 0 and "3 frames, 60×40" in out
    code, out, _ = run(
        ["depth", str(folder), "-o", str(tmp_path / "out"), "--sigma", "1", "-q"], capsys
    )
    assert code == 0, out
    produced = sorted(p.name for p in (tmp_path / "out").iterdir())
    # depth.npy / depth.png are the chosen (default: dense) map; both maps are written beside them (issue 5).
    assert produced == [
        "cloud.ply",
        "composite.png",
        "depth.npy",
        "depth.png",
        "depth_color.png",
        "overhead.png",
        "summary.json",
    ]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["frames"] == 3 and 0 < summary["fill_rate"] <= 1
    assert "no camera block" in summary["notes"][0]
    depth = np.load(tmp_path / "out" / "depth.npy")
    # The default method fits the peak on the plane index (the axis the sweep samples): blur
    # symmetric about the middle plane puts it on that plane, 400 mm, as the thesis' winner does.
    assert np.nanmedian(depth) == pytest.approx(400.0, abs=1.0)
    code, out, _ = run(
        [
            "depth",
            str(folder),
            "-o",
            str(tmp_path / "thesis"),
            "--method",
            "thesis",
            "--sigma",
            "1",
            "-q",
        ],
        capsys,
    )
    assert code == 0, out
    assert np.nanmedian(np.load(tmp_path / "thesis" / "depth.npy")) == 400.0
    # A threshold no curve passes is a result, not a failure: an empty map and a note saying why.
    code, out, _ = run(
        ["depth", str(folder), "-o", str(tmp_path / "none"), "--min-peak-db", "200"], capsys
    )
    assert code == 0, out
    assert "fill rate 0.0%" in out and "every focus curve was rejected" in out
    assert "(empty)" in out and "nan" not in out
    assert np.isnan(np.load(tmp_path / "none" / "depth.npy")).all()


def test_depth_on_a_bad_stack_is_one_line_exit_2(tmp_path, capsys):
    code, _, err = run(["depth", str(tmp_path / "missing"), "-o", str(tmp_path / "o")], capsys)
    assert code == 2 and "no such stack folder" in err and "Traceback" not in err


def test_depth_demo_pcb_runs_on_the_real_photos(tmp_path, capsys):
    code, out, err = run(["depth", "--demo", "pcb", "-o", str(tmp_path / "out"), "-q"], capsys)
    assert code == 0, err
    assert "--demo pcb" in err and "nominal" in err  # which demo, and that its mm are placeholders
    assert "7 frames 1024×768" in out and "against ground truth" not in out
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    from modar_assets import PCB_STACK  # installed (CI) or in the tree (editable)

    assert summary["stack"] == str(PCB_STACK) and "ground_truth" not in summary
    assert summary["size"] == [1024, 768] and summary["fill_rate"] > 0.5 and summary["points"] > 0
    assert sorted(summary["outputs"]) == sorted(p.name for p in (tmp_path / "out").iterdir())
    # The depth runs near (the header pins, bottom) to far (the barcode card, top).
    depth = np.load(tmp_path / "out" / "depth.npy")
    assert np.nanmedian(depth[-150:]) < np.nanmedian(depth[:150])


def test_demo_choices_and_conflicts_are_clear_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["depth", "--demo", "moon", "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "'render', 'pcb'" in err
    code, _, err = run(["depth", str(DEMO), "--demo", "pcb", "-o", str(tmp_path / "o")], capsys)
    assert code == 2 and err.count("\n") == 1 and "--demo pcb and the stack" in err
    code, _, err = run(["mesh", str(DEMO), "--demo", "pcb", "-o", str(tmp_path / "m.ply")], capsys)
    assert code == 2 and "--demo pcb and the input" in err
    assert not (tmp_path / "o").exists() and not (tmp_path / "m.ply").exists()


def test_info_names_the_demo_it_describes(capsys):
    code, out, err = run(["stack", "info", "--demo", "pcb", "--json"], capsys)
    info = json.loads(out)
    assert code == 0 and info["frames"] == 7 and info["ground_truth"] is None
    code, out, err = run(["info", "--json"], capsys)
    assert code == 0 and json.loads(out)["frames"] == 24 and "no stack given" in err


def test_console_script_entry_point_runs():
    proc = subprocess.run(
        [sys.executable, "-m", "modar.cli", "--version"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0 and proc.stdout.startswith("modar ")
