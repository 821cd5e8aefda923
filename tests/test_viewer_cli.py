"""The ``modar-viewer`` command: arguments, one-line errors with exit code 2, the printed URL."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from modar.cli import main as modar_main
from modar.simulate import scene_names
from modar_viewer import cli
from modar_viewer.gui import wait_for
from modar_viewer.testing import free_port, http_ok, simulated_stack


@pytest.fixture(scope="module")
def stack_dir(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("viewer-cli") / "stack"
    simulated_stack(width=96, height=72, n_planes=5).save(path)
    return path


def run_main(argv, capsys) -> tuple[int, str, str]:
    code = cli.main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_bad_stack_path_is_one_line_and_exit_2(tmp_path, capsys):
    missing = tmp_path / "no-such-stack"
    code, out, err = run_main(["--stack", str(missing), "--port", str(free_port())], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert (
        len(lines) == 1 and lines[0].startswith("modar-viewer: error:") and str(missing) in lines[0]
    )
    assert "Traceback" not in err


def test_a_stack_with_bad_json_names_the_file(tmp_path, capsys):
    (tmp_path / "stack.json").write_text("{not json")
    code, _, err = run_main(["--stack", str(tmp_path), "--port", str(free_port())], capsys)
    assert code == 2 and "stack.json" in err and "invalid JSON" in err


def test_a_taken_port_is_an_error_naming_it(stack_dir, capsys):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code, _, err = run_main(["--stack", str(stack_dir), "--port", str(port)], capsys)
    assert code == 2 and f"port {port}" in err and "already in use" in err


def test_help_says_how_to_show_it_on_a_lan(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "0.0.0.0" in text and "--simulate" in text and "--stack" in text and "8080" in text


def test_start_prints_the_real_url_and_serves(stack_dir, capsys):
    port = free_port()
    args = cli.build_parser().parse_args(["--stack", str(stack_dir), "--port", str(port)])
    server, gui, engine, url = cli.start(args)
    try:
        assert url == f"http://127.0.0.1:{server.get_port()}" and server.get_port() == port
        assert url in capsys.readouterr().out
        assert http_ok(port) and engine.view.result is not None
    finally:
        engine.stop()
        server.stop()


def _demo_at(monkeypatch, name: str, path: Path) -> None:
    """Point the bundled demo ``name`` at ``path`` for one test."""
    import dataclasses

    import modar_assets

    demo = dataclasses.replace(modar_assets.DEMOS[name], path=path)
    monkeypatch.setitem(modar_assets.DEMOS, name, demo)


def test_no_arguments_open_the_bundled_demo(stack_dir, monkeypatch, capsys):
    _demo_at(monkeypatch, "render", stack_dir)
    args = cli.build_parser().parse_args(["--port", "0"])
    server, gui, engine, url = cli.start(args)
    try:
        # Visitors see a name, not the install path of the demo (case 15).
        assert (
            engine.source.name == "the bundled rendered demo"
            and "the bundled rendered demo" in capsys.readouterr().out
        )
        assert engine.view.status.n_frames == 5
        # The About panel says which demo this is.
        assert wait_for(lambda: "**Demo: rendered**" in gui.about.content)
        assert "ground-truth depth" in gui.about.content
    finally:
        engine.stop()
        server.stop()


def test_a_missing_demo_is_a_clear_error(tmp_path, monkeypatch, capsys):
    _demo_at(monkeypatch, "render", tmp_path / "gone")
    code, _, err = run_main(["--port", str(free_port())], capsys)
    assert code == 2 and "rendered demo is missing" in err and "--simulate" in err


@pytest.mark.parametrize("argv", [[], ["--demo", "render"], ["--demo", "pcb"]])
def test_demo_opens_the_bundled_stack_it_names(argv):
    import modar_assets

    args = cli.build_parser().parse_args(argv)
    want = modar_assets.DEMOS[args.demo or "render"]
    source = cli.open_source(args)
    assert source.kind == "recorded" and source.name == want.title
    assert Path(source.stack.root) == want.path and source.about == want.about
    if args.demo == "pcb":
        assert len(source.stack) == 7 and not source.stack.has_ground_truth


def test_the_pcb_demo_serves_real_photos_and_says_so(capsys):
    args = cli.build_parser().parse_args(["--demo", "pcb", "--port", "0"])
    server, gui, engine, url = cli.start(args)
    try:
        assert "the bundled real-photo demo (pcb)" in capsys.readouterr().out
        assert engine.view.source.width == 1024 and engine.view.status.n_frames == 7
        assert wait_for(lambda: "**Demo: real photos**" in gui.about.content)
        about = gui.about.content
        assert "Petteri Aimonen" in about and "MIT" in about and "No ground truth" in about
    finally:
        engine.stop()
        server.stop()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--demo", "pcb", "--stack", "x"], "argument --stack: not allowed with argument --demo"),
        (["--demo", "pcb", "--simulate"], "argument --simulate: not allowed with argument --demo"),
        (["--demo", "moon"], "invalid choice: 'moon' (choose from 'render', 'pcb')"),
    ],
)
def test_demo_usage_errors_name_the_choices(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_rig_options_with_a_demo_are_an_error(capsys):
    code, _, err = run_main(["--demo", "pcb", "--lens", "webcam", "--port", "0"], capsys)
    assert code == 2 and "--lens: rig options need --device or --simulate, not --demo" in err


def test_help_lists_the_demos(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--demo NAME" in text and "render or pcb" in text and "real photos" in text


def test_unknown_scene_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--simulate", "moon"])
    assert exc.value.code == 2 and "moon" in capsys.readouterr().err


def test_console_script_exits_2_without_traceback(tmp_path):
    exe = shutil.which("modar-viewer", path=str(Path(sys.executable).parent))
    cmd = [exe] if exe else [sys.executable, "-m", "modar_viewer.cli"]
    proc = subprocess.run(
        cmd + ["--stack", str(tmp_path / "missing"), "--port", str(free_port())],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "modar-viewer: error:" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("name", scene_names())
def test_every_registered_scene_is_offered_by_both_command_lines(name, tmp_path):
    # `modar simulate` renders it …
    out = tmp_path / "stack"
    assert (
        modar_main(
            [
                "simulate",
                name,
                "-o",
                str(out),
                "--width",
                "24",
                "--height",
                "16",
                "--planes",
                "2",
                "--no-noise",
                "-q",
            ]
        )
        == 0
    )
    assert f"modar simulate {name}" in (out / "stack.json").read_text()
    # … and `modar-viewer --simulate` opens a simulated rig in front of it.
    args = cli.build_parser().parse_args(["--simulate", name, "--size", "24x16"])
    source = cli.open_source(args)
    try:
        assert source.scene.name == name and source.scene.depth_mm.shape == (16, 24)
    finally:
        source.close()
    assert name in cli.build_parser().format_help()
