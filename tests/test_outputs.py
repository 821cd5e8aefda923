"""Hostile input never costs data: output sets, limits before decoding, strict JSON (issue 14, cases 8–11, 13).

Most cases run `modar depth` end to end on a tiny stack (three 40×60 frames).
"""

import json
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import write_stack

from modar import cloud
from modar.cli import main
from modar.outputs import OutputError, OutputSet, check_target, output_folder_rule

DEPTH_FILES = [
    "cloud.ply",
    "composite.png",
    "depth.npy",
    "depth.png",
    "depth_color.png",
    "overhead.png",
    "summary.json",
]


def strict_json(path: Path):
    """Parse as standard JSON: NaN / Infinity are not JSON."""

    def refuse(token):
        raise AssertionError(f"{path.name}: {token} is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.fixture
def stack_dir(tmp_path, rng):
    base = (rng.random((40, 60)) * 255).astype(np.uint8)
    frames = [cv2.GaussianBlur(base, (0, 0), s) for s in (2.0, 0.5, 2.0)]
    return write_stack(tmp_path / "s", frames, [{"distance_mm": d} for d in (300.0, 400.0, 500.0)])


def depth(capsys, *args):
    code = main(["depth", *map(str, args), "-q"])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code, err):
    assert code == 2, err
    assert (
        "Traceback" not in err
        and len(err.strip().splitlines()) == 1
        and err.startswith("modar: error: ")
    )


# ---------------------------------------------------------------------------------- case 8


def test_output_may_not_be_the_input_stack_nor_contain_it(stack_dir, capsys):
    before = {p.name: p.read_bytes() for p in stack_dir.iterdir()}
    for out in (stack_dir, stack_dir.parent, stack_dir / "."):
        code, _, err = depth(capsys, stack_dir, "-o", out)
        one_line_error(code, err)
        assert "the input" in err
    assert {p.name: p.read_bytes() for p in stack_dir.iterdir()} == before


def test_output_inside_the_stack_is_refused_when_it_holds_a_frame(tmp_path, rng, capsys):
    img = (rng.random((20, 30)) * 255).astype(np.uint8)
    (tmp_path / "s" / "out").mkdir(parents=True)
    folder = write_stack(
        tmp_path / "s",
        [img, img[::-1]],
        [{"file": "out/composite.png", "distance_mm": 100.0}, {"distance_mm": 200.0}],
    )
    code, _, err = depth(capsys, folder, "-o", folder / "out")
    one_line_error(code, err)
    assert (folder / "out" / "composite.png").is_file()


@pytest.mark.parametrize("out", ["", "   "])
def test_empty_output_is_refused(stack_dir, capsys, out, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = depth(capsys, stack_dir, "-o", out)
    one_line_error(code, err)
    assert "output folder is empty" in err and sorted(p.name for p in tmp_path.iterdir()) == ["s"]


# ---------------------------------------------------------------------------------- case 9


def test_a_second_run_replaces_the_whole_set(stack_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert depth(capsys, stack_dir, "-o", out, "--sigma", 1, "--both-maps")[0] == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(DEPTH_FILES + ["depth_sparse.npy"])
    first = strict_json(out / "summary.json")
    assert sorted(first["outputs"]) == sorted(DEPTH_FILES + ["depth_sparse.npy"])
    # The second run writes one map: depth_sparse.npy of the first run must not stay behind.
    assert depth(capsys, stack_dir, "-o", out, "--method", "thesis", "--sigma", 1)[0] == 0
    second = strict_json(out / "summary.json")
    assert sorted(p.name for p in out.iterdir()) == sorted(second["outputs"])
    assert "depth_sparse.npy" not in second["outputs"] and second["method"]["name"].startswith(
        "thesis"
    )
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out.")] == []


def test_a_run_killed_while_writing_leaves_the_previous_set_whole(
    stack_dir, tmp_path, capsys, monkeypatch
):
    out = tmp_path / "out"
    assert depth(capsys, stack_dir, "-o", out, "--method", "thesis", "--sigma", 1)[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real, calls = cloud.write_png, []

    def killed(path, image):
        calls.append(path)
        if len(calls) == 1:  # overhead.png not written, the others on their way: Ctrl-C / SIGTERM
            raise KeyboardInterrupt
        real(path, image)

    monkeypatch.setattr(cloud, "write_png", killed)
    assert main(["depth", str(stack_dir), "-o", str(out), "--sigma", "1", "-q"]) == 130
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # the old set, untouched
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out.")] == []


def test_leftovers_of_a_killed_run_are_cleaned_by_the_next(stack_dir, tmp_path, capsys):
    out = tmp_path / "out"
    (tmp_path / ".out.modar-new-999999-dead").mkdir()  # SIGKILL while staging
    (tmp_path / ".out.modar-new-999999-dead" / "cloud.ply").write_text("half")
    old = tmp_path / ".out.modar-old-999999-dead"  # SIGKILL between the two renames of a swap
    old.mkdir()
    (old / "summary.json").write_text("{}")
    assert depth(capsys, stack_dir, "-o", out, "--sigma", 1)[0] == 0
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".out.")) == []
    assert sorted(p.name for p in out.iterdir()) == DEPTH_FILES


def test_killed_between_the_renames_the_previous_set_comes_back(tmp_path):
    target = tmp_path / "out"
    old = tmp_path / ".out.modar-old-4242-beef"
    old.mkdir()
    (old / "a.txt").write_text("previous")
    with OutputSet(target, replaceable=output_folder_rule(["a.txt"])) as s:
        assert (
            target / "a.txt"
        ).read_text() == "previous"  # restored under the lock, then replaced
        s.file("a.txt").write_text("new")
    assert (target / "a.txt").read_text() == "new" and not old.exists()


def test_a_folder_with_other_files_is_never_replaced(stack_dir, tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    (out / "depth.png").write_text("an old output")
    code, _, err = depth(capsys, stack_dir, "-o", out)
    one_line_error(code, err)
    assert "'thesis.tex', which is not an output of an earlier run" in err
    assert (out / "thesis.tex").read_text() == "precious" and (
        out / "depth.png"
    ).read_text() == "an old output"


def test_output_set_unit_rules(tmp_path):
    with pytest.raises(OutputError, match="is empty"):
        check_target("")
    with pytest.raises(OutputError, match="is the input"):
        check_target(tmp_path, inputs=[tmp_path])
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="exists and is a symlink or not a folder"):
        OutputSet(tmp_path / "f").check()
    with pytest.raises(RuntimeError):
        OutputSet(tmp_path / "o").file("x")
    with OutputSet(tmp_path / "o") as s:
        with pytest.raises(ValueError, match="plain file names"):
            s.file("../escape")
        s.file("x").write_text("1")
    assert (tmp_path / "o" / "x").read_text() == "1"


# --------------------------------------------------------------------------------- case 10


@pytest.mark.parametrize("bad", ["shape", "truncated", "pickle"])
def test_a_bad_ground_truth_costs_no_output(stack_dir, tmp_path, capsys, bad):
    gt = stack_dir / "gt.npy"
    if bad == "shape":
        np.save(gt, np.zeros((5, 5), np.float32))
    elif bad == "truncated":
        np.save(gt, np.zeros((40, 60), np.float32))
        gt.write_bytes(gt.read_bytes()[:-100])
    else:
        np.save(gt, np.array([None] * 2400, dtype=object).reshape(40, 60), allow_pickle=True)
    doc = json.loads((stack_dir / "stack.json").read_text())
    doc["ground_truth"] = {"depth_file": "gt.npy"}
    (stack_dir / "stack.json").write_text(json.dumps(doc))
    code, _, err = depth(capsys, stack_dir, "-o", tmp_path / "out")
    one_line_error(code, err)
    assert "gt.npy" in err
    assert not (tmp_path / "out").exists()  # nothing written: not 8 of 9 files
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []


# --------------------------------------------------------------------------------- case 11


def _png(width, height):
    def chunk(kind, body):
        return (
            struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
        )

    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(b""))
        + chunk(b"IEND", b"")
    )


def test_hostile_files_are_one_line_errors_never_tracebacks(stack_dir, tmp_path, capsys):
    bomb = stack_dir / "f1.png"
    original = bomb.read_bytes()
    bomb.write_bytes(_png(50000, 50000))  # 74 bytes declaring 2.5 gigapixels
    assert len(bomb.read_bytes()) < 80
    for cmd in (["info", stack_dir], ["depth", stack_dir, "-o", tmp_path / "o"]):
        code = main([str(a) for a in cmd])
        one_line_error(code, capsys.readouterr().err)
    bomb.write_bytes(
        _png(30000, 30000)
    )  # decodes to 900 MP: refused from its header, also above --max-megapixels
    code = main(["info", str(stack_dir), "--max-megapixels", "1000"])
    err = capsys.readouterr().err
    one_line_error(code, err)
    assert "frame is 30000×30000 but the stack's frames are 60×40" in err
    bomb.write_bytes(original)
    code = main(["info", str(stack_dir), "--max-megapixels", "0.001"])
    err = capsys.readouterr().err
    one_line_error(code, err)
    assert "60×40 is 0.0 megapixels, above the limit of 0.001" in err

    (stack_dir / "stack.json").write_text("[" * 100000 + "]" * 100000)  # RecursionError before
    one_line_error(main(["info", str(stack_dir)]), err := capsys.readouterr().err)
    assert "nested too deeply" in err


def test_a_npy_header_claiming_74_gib_is_refused(stack_dir, capsys):
    with open(stack_dir / "gt.npy", "wb") as fh:
        np.lib.format.write_array_header_1_0(
            fh, {"descr": "<f4", "fortran_order": False, "shape": (140000, 140000)}
        )
    doc = json.loads((stack_dir / "stack.json").read_text())
    doc["ground_truth"] = {"depth_file": "gt.npy"}
    (stack_dir / "stack.json").write_text(json.dumps(doc))
    code = main(["info", str(stack_dir)])
    err = capsys.readouterr().err
    one_line_error(code, err)
    assert "announces 140000×140000 float32" in err


# --------------------------------------------------------------------------------- case 13


@pytest.mark.filterwarnings(
    "ignore:All-NaN slice:RuntimeWarning"
)  # the truth is unknown everywhere, on purpose
def test_summary_of_a_textureless_stack_is_standard_json(tmp_path, capsys):
    flat = np.full((24, 32), 128, np.uint8)
    folder = write_stack(
        tmp_path / "flat",
        [flat] * 3,
        [{"distance_mm": d} for d in (100.0, 200.0, 300.0)],
        extra={"ground_truth": {"depth_file": "gt.npy"}},
    )
    np.save(folder / "gt.npy", np.full((24, 32), np.nan, np.float32))
    assert depth(capsys, folder, "-o", tmp_path / "out", "--method", "thesis")[0] == 0
    summary = strict_json(tmp_path / "out" / "summary.json")
    assert summary["fill_rate"] == 0.0 and summary["depth_range_mm"] is None
    text = (tmp_path / "out" / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text


def test_calibration_file_with_an_infinite_aicc_is_standard_json(tmp_path):
    from modar.hardware.calibration import fit_calibration, load_calibration, save_calibration

    fit = fit_calibration(
        [30.0, 40.0],
        [1000.0, 500.0],
        base_focal_length_mm=12.0,
        lens_to_sensor_mm=12.0,
        limits=(24.0, 70.0),
    )
    assert fit.aicc[1] == float("inf")  # two points, two parameters: AICc undefined
    save_calibration(tmp_path / "cal.json", fit)
    doc = strict_json(tmp_path / "cal.json")
    assert doc["fit"]["aicc"] == {"1": None}
    assert load_calibration(tmp_path / "cal.json").volts_to_dpt == pytest.approx(
        fit.calibration.volts_to_dpt
    )


def test_json_printed_by_the_cli_is_standard_json(capsys):
    assert (
        main(["dof", "--focal-length", "12", "--f-number", "6", "--distance", "100000", "--json"])
        == 0
    )
    rows = json.loads(capsys.readouterr().out, parse_constant=lambda t: pytest.fail(t))
    assert rows[0]["far_mm"] is None  # beyond the hyperfocal distance: infinite → null
