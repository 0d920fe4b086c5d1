"""Faults around ``ocp_snam.parallel.run_tasks``: a caller killed with SIGKILL takes the processes it started with it
(spawn pool and Ray; Ray's two agents take a minute), a task's exception comes back as itself, a dead worker gives ``WorkerDied`` at once, and
``references generate`` killed after its first shard and resumed gives the content of an uninterrupted run.

The tasks live in ``tests/fault_tasks.py`` (workers import them by name)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ocp_snam.errors import InputError
from ocp_snam.parallel import TaskError, WorkerDied, _set_pdeathsig, run_tasks
from tests import fault_tasks as ft

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(
    [str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
PARENT = """
import sys
from ocp_snam.parallel import run_tasks
from tests.fault_tasks import record_and_sleep

if __name__ == "__main__":
    folder, executor = sys.argv[1], sys.argv[2]
    run_tasks(record_and_sleep, {i: (folder, i, 300) for i in range(2)}, 2, executor)
"""
linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


# ---------------------------------------------------------------- processes, from /proc

def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, ppid, start time) of ``pid``, None when there is no such process."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = text[text.rindex(")") + 2:].split()         # after "pid (comm) "
    return fields[0], int(fields[1]), int(fields[19])


def descendants(pid: int) -> dict[int, int]:
    """``{pid: start time}`` of every living process below ``pid``."""
    children: dict[int, list[int]] = {}
    stats = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and (s := _stat(int(d.name))) is not None and s[0] not in "ZX":
            stats[int(d.name)] = s
            children.setdefault(s[1], []).append(int(d.name))
    out, todo = {}, list(children.get(pid, []))
    while todo:
        p = todo.pop()
        out[p] = stats[p][2]
        todo += children.get(p, [])
    return out


def alive(pid: int, start: int) -> bool:
    """The process ``pid`` that started at ``start`` still runs (a zombie waiting for its reaper does not)."""
    s = _stat(pid)
    return s is not None and s[2] == start and s[0] not in "ZX"


def wait_gone(procs: dict[int, int], seconds: float) -> dict[int, int]:
    """The processes of ``procs`` still alive after up to ``seconds``."""
    deadline = time.monotonic() + seconds
    while (left := {p: t for p, t in procs.items() if alive(p, t)}) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left


def kill_all(procs: dict[int, int]) -> None:
    for p, t in procs.items():
        if alive(p, t):
            os.kill(p, signal.SIGKILL)


def wait_for(cond, seconds: float, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + seconds
    while not cond():
        assert proc is None or proc.poll() is None, f"the parent exited ({proc.returncode}) before {what}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


# ---------------------------------------------------------------- the caller dies, the workers die

def _start_sleeping_workers(tmp_path, executor: str, start_s: float):
    """A parent running two sleeping tasks on two workers: ``(parent, worker pids, {pid: start} below it)``."""
    folder = tmp_path / "pids"
    folder.mkdir()
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(folder), executor], cwd=ROOT, env=ENV,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for(lambda: all(f.exists() and f.read_text() for f in (folder / "task_0", folder / "task_1")), start_s,
                 "both tasks to start", parent)
    except BaseException:
        kill_all(descendants(parent.pid))
        parent.kill()
        raise
    workers = {int(f.read_text()) for f in folder.glob("task_*")}
    below = descendants(parent.pid)
    assert len(workers) == 2 and workers <= set(below), "the tasks ran outside the parent's process tree"
    return parent, workers, below


def _describe(procs) -> str:
    return ", ".join(f"{p} {Path(f'/proc/{p}/cmdline').read_bytes()[:80]!r}" for p in procs)


@linux_only
def test_pool_workers_die_with_their_parent(tmp_path):
    parent, _, below = _start_sleeping_workers(tmp_path, "process", start_s=60)
    try:
        os.kill(parent.pid, signal.SIGKILL)               # the parent only, not its process group
        parent.wait()
        left = wait_gone(below, 3)                          # the workers and multiprocessing's resource tracker
        assert not left, "still running 3 s after the parent's SIGKILL: " + _describe(left)
    finally:
        parent.kill()
        kill_all(below)


RAY_AGENTS = (b"ray::DashboardAgent", b"ray::RuntimeEnvAgent")


def _is_agent(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().startswith(RAY_AGENTS)
    except OSError:
        return False


@pytest.fixture(scope="module")
def killed_ray_driver(tmp_path_factory):
    """A driver that started a local Ray (through run_tasks) and two sleeping tasks, killed with SIGKILL:
    ``(task worker pids, {pid: start} of every process below it then)``."""
    pytest.importorskip("ray")
    parent, workers, below = _start_sleeping_workers(tmp_path_factory.mktemp("ray"), "ray", start_s=120)
    try:
        assert any(_is_agent(p) for p in below)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        yield workers, below
    finally:
        parent.kill()
        kill_all(below)


@linux_only
def test_ray_tasks_and_processes_die_with_their_driver(killed_ray_driver):
    """Ray does it (module docstring of ocp_snam.parallel): the GCS, the raylet and the driver's other helpers carry
    PR_SET_PDEATHSIG, the task workers leave as soon as their raylet is gone."""
    workers, below = killed_ray_driver
    left = wait_gone({p: t for p, t in below.items() if not _is_agent(p)}, 5)
    assert not left, "still running 5 s after the driver's SIGKILL: " + _describe(left)
    assert not set(workers) & set(left)


@pytest.mark.slow
@linux_only
def test_ray_agents_leave_on_their_own_within_a_minute(killed_ray_driver):
    """The raylet's two agents (dashboard, runtime env) see it die at once, then spend ~60 s trying to tell the dead
    GCS (``ray._private.utils.publish_error_to_driver``, a 60 s timeout) and exit; they run no tasks."""
    _, below = killed_ray_driver
    agents = {p: t for p, t in below.items() if _is_agent(p)}
    assert agents
    left = wait_gone(agents, 90)
    assert not left, "still running 90 s after the driver's SIGKILL: " + _describe(left)


@linux_only
def test_prctl_is_there_and_a_worker_whose_parent_is_already_gone_dies():
    assert _set_pdeathsig()
    code = "import os; from ocp_snam.parallel import _die_with_parent; _die_with_parent(os.getppid() + 10**7)"
    r = subprocess.run([sys.executable, "-c", code + "; print('survived')"], capture_output=True, text=True,
                       timeout=60, check=False)
    assert r.returncode == -signal.SIGKILL and "survived" not in r.stdout


@linux_only
def test_the_watchdog_thread_kills_a_worker_without_prctl(tmp_path):
    flag = tmp_path / "child.pid"
    child = ("import os, threading, time; from ocp_snam.parallel import _watch_parent; "
             "threading.Thread(target=_watch_parent, args=(os.getppid(), 0.05), daemon=True).start(); "
             f"open({str(flag)!r}, 'w').write(str(os.getpid())); time.sleep(120)")
    middle = subprocess.Popen([sys.executable, "-c", ("import subprocess, sys, time; "
                               f"subprocess.Popen([sys.executable, '-c', {child!r}]); time.sleep(120)")],
                              cwd=ROOT, env=ENV, start_new_session=True)
    below: dict[int, int] = {}
    try:
        wait_for(lambda: flag.exists() and flag.read_text(), 60, "the child", middle)
        below = descendants(middle.pid)
        assert int(flag.read_text()) in below
        middle.kill()
        middle.wait()
        assert not wait_gone(below, 3)
    finally:
        middle.kill()
        kill_all(below)


# ---------------------------------------------------------------- exceptions and dead workers

@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the error tests (run_tasks then connects instead of starting its own)."""
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        yield
        return
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             runtime_env={"env_vars": {"PYTHONPATH": ENV["PYTHONPATH"]}})
    yield
    ray.shutdown()


@pytest.fixture(params=["process", "ray"])
def executor(request):
    if request.param == "ray":
        request.getfixturevalue("local_ray")
    return request.param


def test_results_come_back_keyed(executor):
    out = {}
    run_tasks(ft.square, {f"k{i}": (i,) for i in range(5)}, 2, executor, out.__setitem__)
    assert out == {f"k{i}": i * i for i in range(5)}


def test_a_task_exception_comes_back_as_itself(executor):
    from ocp_snam.ocp.scene_ocp import InfeasibleSceneError

    with pytest.raises(InputError) as e:
        run_tasks(ft.raise_input_error, {0: ("scene.robot.kind", "unknown robot 'x'")}, 2, executor)
    assert type(e.value) is InputError
    assert (e.value.field, e.value.message) == ("scene.robot.kind", "unknown robot 'x'")
    assert e.value.__cause__ is not None and "raise_input_error" in str(e.value.__cause__)   # the remote traceback
    with pytest.raises(InfeasibleSceneError, match="^no detour$") as e:
        run_tasks(ft.raise_infeasible, {0: ("no detour",)}, 2, executor)
    assert type(e.value) is InfeasibleSceneError


def test_an_exception_that_does_not_unpickle_becomes_a_task_error(executor):
    with pytest.raises(TaskError, match=r"^tests\.fault_tasks\.TwoArgError: 1 and 2"):
        run_tasks(ft.raise_two_arg, {0: (1, 2)}, 2, executor)


def test_a_killed_worker_gives_worker_died_not_a_hang(executor, tmp_path):
    t = time.monotonic()
    with pytest.raises(WorkerDied, match="worker process died") as e:
        run_tasks(ft.kill_self, {"a": (0.2,), "b": (30,)}, 2, executor)
    assert "'a'" in str(e.value) and time.monotonic() - t < 20
    if executor == "process":
        assert "killed by SIGKILL" in str(e.value)


def test_the_first_error_stops_the_other_tasks(executor, tmp_path):
    def on_result(key, result):
        raise KeyError("the caller failed")

    t = time.monotonic()
    with pytest.raises(KeyError, match="the caller failed"):
        run_tasks(ft.record_and_sleep, {i: (str(tmp_path), i, 0.1 if i == 0 else 60) for i in range(4)}, 2,
                  executor, on_result)
    assert time.monotonic() - t < 20                       # the sleeping tasks were killed, not waited for
    assert (tmp_path / "task_0").exists() and not (tmp_path / "task_3").exists()   # the fourth never started


# ---------------------------------------------------------------- references generate: SIGKILL, then --resume

@linux_only
def test_references_generate_killed_after_the_first_shard_resumes_to_the_same_content(tmp_path):
    from ocp_snam.cli import main
    from references.dataset import content_hash, parts_dir

    scenes = tmp_path / "scenes"
    assert main(["scenes", "generate", "--split", "train", "--n", "3", "--pairs", "1", "--seed", "0",
                 "--out", str(scenes)]) == 0
    small = ["--set", "references.N=30", "--set", "references.per_scene=2"]
    whole, killed = tmp_path / "whole.h5", tmp_path / "killed.h5"
    cmd = [sys.executable, "-m", "ocp_snam.cli", "references", "generate", "--scenes", str(scenes),
           "--out", str(killed), "--workers", "2"] + small
    proc = subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    below: dict[int, int] = {}
    try:
        wait_for(lambda: any(parts_dir(killed).glob("scene_*.pkl")), 120, "the first shard", proc)
        os.kill(proc.pid, signal.SIGSTOP)   # hold it where it is: the next shards come within a second
        below = descendants(proc.pid)
        assert len(below) >= 2                  # its two workers (and multiprocessing's resource tracker)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert not wait_gone(below, 3), "its workers outlived it"
    finally:
        proc.kill()
        kill_all(below)
    assert 1 <= len(list(parts_dir(killed).glob("scene_*.pkl"))) < 3 and not killed.exists()
    assert main(["references", "generate", "--scenes", str(scenes), "--out", str(killed), "--resume",
                 "--workers", "2"] + small) == 0
    assert main(["references", "generate", "--scenes", str(scenes), "--out", str(whole), "--workers", "1"]
                + small) == 0
    assert content_hash(killed) == content_hash(whole)
    assert not parts_dir(killed).exists()
