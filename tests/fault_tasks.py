"""Module-level tasks for tests/integration/test_parallel_faults.py: spawn workers and Ray workers import them by
name (``tests.fault_tasks``), so they live in a module of their own."""

import os
import signal
import time
from pathlib import Path


def record_and_sleep(folder: str, key, seconds: float) -> int:
    """Write this worker's pid to ``folder/task_<key>``, sleep, return the pid."""
    Path(folder, f"task_{key}").write_text(str(os.getpid()))
    time.sleep(seconds)
    return os.getpid()


def square(x):
    return x * x


def raise_input_error(field: str, message: str):
    from ocp_snam.errors import InputError

    raise InputError(field, message)


def raise_infeasible(message: str):
    from ocp_snam.ocp.scene_ocp import InfeasibleSceneError

    raise InfeasibleSceneError(message)


class TwoArgError(Exception):
    """Pickles, but does not unpickle (``__init__`` wants two arguments, ``args`` holds one)."""

    def __init__(self, a, b):
        super().__init__(f"{a} and {b}")


def raise_two_arg(a, b):
    raise TwoArgError(a, b)


def kill_self(seconds: float = 0.0):
    """Die of SIGKILL after ``seconds``, as the out-of-memory killer would do it."""
    time.sleep(seconds)
    os.kill(os.getpid(), signal.SIGKILL)
