"""Output guards: no results inside the package, one writer per folder, workers die with parent."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import seqgrasp_env
from seqgrasp_env.outputs import (
    OutputBusyError,
    OutputLock,
    check_output_location,
    exit_with_parent,
)

ROOT = Path(__file__).resolve().parents[1]


def test_outputs_inside_the_installed_package_are_refused():
    assets = Path(seqgrasp_env.__file__).parent / "assets"
    with pytest.raises(ValueError, match="inside the installed package"):
        check_output_location(assets)
    with pytest.raises(ValueError, match="inside the installed package"):
        check_output_location(assets / "manifest.json", kind="file")


def test_output_kind_is_checked(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="existing file, not a folder"):
        check_output_location(tmp_path / "f")
    with pytest.raises(ValueError, match="existing folder, not a file"):
        check_output_location(tmp_path, kind="file")
    assert check_output_location(tmp_path / "new") == (tmp_path / "new").resolve()


HOLD_LOCK = """
import sys, time
from seqgrasp_env.outputs import OutputLock
with OutputLock(sys.argv[1]):
    print("locked", flush=True)
    time.sleep(60)
"""


def test_a_second_writer_is_refused_and_a_killed_writer_leaves_no_stale_lock(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(tmp_path)], stdout=subprocess.PIPE, env=env
    )
    try:
        assert proc.stdout.readline().strip() == b"locked"
        with pytest.raises(OutputBusyError, match=f"pid {proc.pid}"):
            with OutputLock(tmp_path):
                pass
    finally:
        proc.kill()
        proc.wait()
    with OutputLock(tmp_path):  # the kernel released the dead writer's lock
        pass


PARENT = """
import multiprocessing as mp, sys, time
from seqgrasp_env.outputs import exit_with_parent

def child():
    exit_with_parent(poll_s=0.2)
    time.sleep(120)

if __name__ == "__main__":
    p = mp.get_context("spawn").Process(target=child)
    p.start()
    print(p.pid, flush=True)
    time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(")")[-1].split()[0] == "Z")


def test_a_worker_exits_soon_after_its_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(PARENT))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, env=env)
    child = int(parent.stdout.readline())
    time.sleep(0.5)
    assert _alive(child)
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 10
    while _alive(child) and time.time() < deadline:
        time.sleep(0.1)
    assert not _alive(child), "the worker outlived its killed parent by 10 s"


def test_exit_with_parent_is_harmless_while_the_parent_lives():
    exit_with_parent(poll_s=0.01)
    time.sleep(0.05)  # the watcher ran several times and left this (the parent-alive) process be
