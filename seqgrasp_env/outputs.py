"""Guards every command that writes results: where it may write, one writer per folder, and
worker processes that never outlive the run that started them.

* :func:`check_output_location` refuses, before any work starts, an output that would land
  inside the installed packages (a results folder there could overwrite the frozen manifest or
  the banks) or that has the wrong kind (a file where a folder is needed and the other way).
* :class:`OutputLock` holds an exclusive ``flock`` on ``<folder>/.lock`` for the run's life: a
  second run into the same folder is refused at once instead of interleaving files with the first.
  The kernel drops the lock when the process dies, so a killed run never leaves a stale lock.
* :func:`exit_with_parent` ends a worker process within a second or two of its parent's death
  (``kill -9`` of the parent included), so no worker holding a policy and an env stays behind.
"""

from __future__ import annotations

import fcntl
import importlib.util
import os
import threading
import time
from pathlib import Path

#: The project's packages; nothing a run writes may land inside their installed folders.
PACKAGES = ("seqgrasp_env", "modex_policies", "baselines", "benchmarks")


class OutputBusyError(RuntimeError):
    """Another live process is writing into the same output folder."""


def package_folders() -> list[Path]:
    """Installed folders of the project's packages (found without importing them)."""
    folders = []
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            folders += [Path(p).resolve() for p in spec.submodule_search_locations]
    return folders


def check_output_location(path: str | Path, kind: str = "folder", what: str = "--out") -> Path:
    """``path`` resolved, if a run may write its ``kind`` ("folder" or "file") there; else a
    ``ValueError`` naming the flag and the problem. Call it before the first trial or step."""
    if kind not in ("folder", "file"):
        raise ValueError(f"kind must be 'folder' or 'file', got {kind!r}")
    resolved = Path(path).expanduser().resolve()
    for folder in package_folders():
        if resolved == folder or folder in resolved.parents:
            raise ValueError(
                f"{what} {path} lies inside the installed package folder {folder}: results "
                "written there could overwrite the package's frozen files; choose a folder "
                "outside it (e.g. runs/...)"
            )
    if kind == "folder" and resolved.exists() and not resolved.is_dir():
        raise ValueError(f"{what} {path} is an existing file, not a folder")
    if kind == "file" and resolved.is_dir():
        raise ValueError(f"{what} {path} is an existing folder, not a file")
    return resolved


class OutputLock:
    """Exclusive lock on an output folder for the life of a run (``with OutputLock(out): ...``).

    Non-blocking: a folder another live process holds raises :class:`OutputBusyError` naming it.
    """

    NAME = ".lock"

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self._fd: int | None = None

    def __enter__(self) -> OutputLock:
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / self.NAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise OutputBusyError(
                f"{self.folder} is being written by another run (pid {holder}); wait for it to "
                "finish or choose another output folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def exit_with_parent(poll_s: float = 1.0) -> None:
    """End this process (``os._exit``) once its parent has died; call it in a worker's
    initialiser. A daemon thread polls the parent pid: a dead parent re-parents its children, so
    ``getppid()`` changes. Polling rather than ``PR_SET_PDEATHSIG``, which fires when the
    *thread* that spawned the worker ends, not the process."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
