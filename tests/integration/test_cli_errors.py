"""The CLI's one error boundary (docs/cli.md): argparse errors, unusable output locations and environment failures
(a full disk, no permission, Ctrl-C) each give one stderr line and an exit status, never a traceback, and leave
nothing half-written behind. Output locations are refused before any work starts."""

import errno
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ocp_snam.cli import main
from tests.problems import base_scene_dict, write_scene


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: ") and "Traceback" not in err[0]
    return err[0]


# ---------------------------------------------------------------------------------------------------- argparse

ARGPARSE_CASES = [
    # (argv, the option the line names)
    (["--bogus"], "command"),
    (["nosuch"], "command"),
    (["demo", "--n", "abc"], "--n"),
    (["demo", "--seed"], "--seed"),
    (["demo", "--zz"], "--zz"),
    (["scenes"], "scenes command"),
    (["scenes", "generate", "--split", "train", "--out", "o"], "--n"),
    (["scenes", "generate", "--split", "train", "--n", "abc", "--out", "o"], "--n"),
    (["scenes", "generate", "--split", "train", "--n", "1", "--out", "o", "--pairs", "x"], "--pairs"),
    (["navigate", "s.json"], "--out"),
    (["navigate", "--out", "o"], "scene"),
    (["navigate", "s.json", "--out", "o", "--nope"], "--nope"),
    (["ocp"], "ocp command"),
    (["ocp", "solve", "s.json", "--out", "o", "--mu", "abc"], "--mu"),
    (["ocp", "solve", "s.json", "--out", "o", "--nodes", "1.5"], "--nodes"),
    (["ocp", "solve", "s.json"], "--out"),
    (["evaluate", "--split", "test-id", "--n", "1", "--out", "o"], "--methods"),
    (["evaluate", "--split", "test-id", "--n", "x", "--methods", "fixed", "--out", "o"], "--n"),
    (["evaluate", "--split", "test-id", "--n", "1", "--methods", "fixed", "--out", "o", "--executor", "threads"],
     "--executor"),
    (["evaluate", "--split", "test-id", "--n", "1", "--methods", "fixed", "--out", "o", "--d-thr", "far"], "--d-thr"),
    (["references"], "references command"),
    (["references", "generate", "--scenes", "S"], "--out"),
    (["references", "generate", "--scenes", "S", "--out", "r.h5", "--relax", "hard"], "--relax"),
    (["references", "generate", "--scenes", "S", "--out", "r.h5", "--workers", "two"], "--workers"),
    (["references", "check"], "path"),
    (["references", "check", "r.h5", "--set", "a=1"], "--set"),
]


@pytest.mark.parametrize("argv, option", ARGPARSE_CASES, ids=[" ".join(a) for a, _ in ARGPARSE_CASES])
def test_argparse_errors_are_one_line_exit_2_naming_the_option(argv, option, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    line = one_line(capsys)
    assert line.startswith(f"error: {option}: "), line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv", [["--help"], ["navigate", "--help"], ["ocp", "solve", "--help"],
                                  ["references", "generate", "--help"]])
def test_help_still_exits_0(argv, capsys):
    assert main(argv) == 0
    assert "usage: ocp-snam" in capsys.readouterr().out


def test_argparse_error_through_the_console_script(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ocp_snam.cli", "scenes", "generate", "--split", "train", "--n", "abc",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["error: --n: invalid int value: 'abc'"]
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------------- output locations, refused

def _no_work(monkeypatch):
    """Every command's work raises: a refusal must come before it."""
    def boom(*a, **k):
        raise AssertionError("the work started before --out was checked")

    import ocp_snam.commands
    import ocp_snam.evaluation.harness
    import ocp_snam.ocp.scene_ocp
    import ocp_snam.worlds.procedural
    import references.generate

    monkeypatch.setattr(ocp_snam.commands, "run_episode", boom)
    monkeypatch.setattr(ocp_snam.ocp.scene_ocp, "solve_scene", boom)
    monkeypatch.setattr(ocp_snam.evaluation.harness, "evaluate", boom)
    monkeypatch.setattr(ocp_snam.worlds.procedural, "generate_scenes", boom)
    monkeypatch.setattr(references.generate, "generate", boom)


def _argv(cmd: str, scene: Path, out: Path) -> list[str]:
    return {
        "navigate": ["navigate", str(scene), "--method", "fixed", "--out", str(out)],
        "ocp solve": ["ocp", "solve", str(scene), "--out", str(out)],
        "evaluate": ["evaluate", "--split", "test-id", "--n", "1", "--methods", "fixed", "--out", str(out)],
        "scenes generate": ["scenes", "generate", "--split", "test-id", "--n", "1", "--out", str(out)],
        "demo": ["demo", "--n", "1", "--out", str(out)],
        "references generate": ["references", "generate", "--scenes", str(scene.parent), "--out", str(out)],
    }[cmd]


DIR_COMMANDS = ["navigate", "ocp solve", "evaluate", "scenes generate", "demo"]
ALL_COMMANDS = DIR_COMMANDS + ["references generate"]


def _snapshot(root: Path) -> set:
    return {(str(p.relative_to(root)), p.is_dir()) for p in root.rglob("*")}


@pytest.fixture
def world(tmp_path):
    (tmp_path / "scenes").mkdir()
    scene = write_scene(tmp_path / "scenes", base_scene_dict())
    work = tmp_path / "work"
    work.mkdir()
    return scene, work


@pytest.mark.parametrize("cmd", DIR_COMMANDS)
def test_out_an_existing_file_is_refused_before_work(cmd, world, monkeypatch, capsys):
    scene, work = world
    _no_work(monkeypatch)
    out = work / "taken"
    out.write_text("keep me\n")
    before = _snapshot(work)
    assert main(_argv(cmd, scene, out)) == 2
    assert one_line(capsys).startswith(f"error: --out: {out} is an existing file")
    assert _snapshot(work) == before and out.read_text() == "keep me\n"


def test_references_out_a_directory_is_refused_before_work(world, monkeypatch, capsys):
    scene, work = world
    _no_work(monkeypatch)
    out = work / "refs.h5"
    out.mkdir()
    assert main(_argv("references generate", scene, out)) == 2
    assert one_line(capsys).startswith(f"error: --out: {out} is a directory")
    assert _snapshot(work) == {("refs.h5", True)}


@pytest.mark.parametrize("cmd", ALL_COMMANDS)
def test_out_under_a_file_is_refused_before_work(cmd, world, monkeypatch, capsys):
    """Works as root too: no permission bit makes a file a directory."""
    scene, work = world
    _no_work(monkeypatch)
    (work / "plain").write_text("x")
    out = work / "plain" / "deeper" / ("r.h5" if cmd == "references generate" else "out")
    before = _snapshot(work)
    assert main(_argv(cmd, scene, out)) == 2
    assert one_line(capsys).startswith("error: --out: ")
    assert _snapshot(work) == before


@pytest.mark.parametrize("cmd", ALL_COMMANDS)
def test_out_in_an_unwritable_directory_is_refused_before_work(cmd, world, monkeypatch, capsys):
    scene, work = world
    _no_work(monkeypatch)
    locked = work / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("running as a user (root) that writes in a 0o500 directory")
        out = locked / "new" / ("r.h5" if cmd == "references generate" else "out")
        assert main(_argv(cmd, scene, out)) == 1
        assert one_line(capsys).startswith(f"error: --out: {out}: cannot write in {locked}")
        assert list(locked.iterdir()) == []
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize("cmd", ALL_COMMANDS)
def test_out_without_write_permission_exits_1_also_as_root(cmd, world, monkeypatch, capsys):
    """The same refusal where the permission bits do not bind (root): os.access is made to say no."""
    scene, work = world
    _no_work(monkeypatch)
    monkeypatch.setattr(os, "access", lambda *a, **k: False)
    out = work / "new" / ("r.h5" if cmd == "references generate" else "out")
    assert main(_argv(cmd, scene, out)) == 1
    assert one_line(capsys).startswith(f"error: --out: {out}: cannot write in {work} (Permission denied)")
    assert list(work.iterdir()) == []


def test_out_where_a_test_write_fails_exits_1(world, monkeypatch, capsys):
    """os.access says yes but the directory does not take a file (a read-only or full file system)."""
    import tempfile

    scene, work = world
    _no_work(monkeypatch)

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(tempfile, "mkstemp", full)
    out = work / "out"
    assert main(_argv("navigate", scene, out)) == 1
    assert one_line(capsys) == f"error: --out: {out}: cannot write in {work} (No space left on device)"
    assert list(work.iterdir()) == []


def test_a_created_out_is_removed_when_the_command_then_fails(world, monkeypatch, capsys):
    from ocp_snam.errors import InputError
    import ocp_snam.commands

    scene, work = world

    def bad(*a, **k):
        raise InputError("robot.radius", "not admitted")

    monkeypatch.setattr(ocp_snam.commands, "run_episode", bad)
    out = work / "a" / "b"
    assert main(_argv("navigate", scene, out)) == 2
    assert one_line(capsys) == "error: robot.radius: not admitted"
    assert list(work.iterdir()) == []


def test_keyboard_interrupt_exits_130_with_one_line(world, monkeypatch, capsys):
    import ocp_snam.commands

    scene, work = world

    def stop(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(ocp_snam.commands, "run_episode", stop)
    assert main(_argv("navigate", scene, work / "out")) == 130
    assert one_line(capsys).startswith("error: interrupted: ")
    assert list(work.iterdir()) == []


# ---------------------------------------------------------------------------------- a full disk during the work

def _leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.endswith(".tmp") or p.name.startswith("."))


def test_disk_full_while_navigate_writes_the_trajectory(world, monkeypatch, capsys):
    """The trajectory write runs out of space half-way: exit 1, one line, no temp file, no partial trajectory."""
    scene, work = world
    real = np.savez_compressed

    def half_then_full(fh, **arrays):
        fh.write(b"PK\x03\x04 half of a zip")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez_compressed", half_then_full)
    out = work / "out"
    assert main(_argv("navigate", scene, out)) == 1
    assert one_line(capsys) == f"error: --out {out}: No space left on device"
    assert not (out / "trajectory.npz").exists() and not (out / "rollout.png").exists()
    assert _leftovers(out) == []
    monkeypatch.setattr(np, "savez_compressed", real)


def test_disk_full_at_the_first_rename_leaves_nothing(world, monkeypatch, capsys):
    """``os.replace`` fails with ENOSPC on the first file (metrics.json): exit 1, one line, and the out directory
    holds no temp file and no metrics.json."""
    scene, work = world

    def full(src, dst, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    out = work / "out"
    assert main(_argv("navigate", scene, out)) == 1
    assert one_line(capsys) == f"error: --out {out}: No space left on device"
    assert not out.exists() or (list(out.iterdir()) == [])


def test_permission_error_with_a_file_name_names_the_file(world, monkeypatch, capsys):
    import ocp_snam.commands

    scene, work = world

    def denied(*a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", str(work / "out" / "metrics.json"))

    monkeypatch.setattr(ocp_snam.commands, "run_episode", denied)
    assert main(_argv("navigate", scene, work / "out")) == 1
    assert one_line(capsys) == f"error: {work / 'out' / 'metrics.json'}: Permission denied"
