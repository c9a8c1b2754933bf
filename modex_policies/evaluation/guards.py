"""Checks every command that writes results runs before its first trial: the output can be
written where it is asked for (:func:`check_writable`), and the shared exit status of a run
with trials that could not run; worker processes that end with the run (:func:`exit_with`)."""

from __future__ import annotations

import os
from pathlib import Path

from seqgrasp_env.outputs import check_output_location, exit_with_parent

#: Exit status of a run that finished but has trials that could not run (without
#: ``--allow-invalid``); 2 is bad input, 3 a strict refusal.
EXIT_INVALID = 1


def check_writable(path: str | Path, kind: str = "folder", what: str = "--out") -> Path:
    """``path`` resolved, if a run may write its ``kind`` ("folder" or "file") there: outside
    the installed packages, of the right kind, and under a folder this process can write (not
    below a file, not in a read-only folder); else a ``ValueError`` naming the flag. Call it
    before the first trial, so a bad output never costs the run."""
    resolved = check_output_location(path, kind, what)
    probe = resolved if kind == "folder" else resolved.parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{what} {path} cannot be created: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{what} {path} cannot be written: no write permission on {probe}")
    return resolved


def exit_with(parent_pid: int) -> None:
    """In a worker process: end it once ``parent_pid`` (the run that started it) dies, also
    when that happened while the worker was still starting. :func:`exit_with_parent` watches
    the process ``multiprocessing`` names as this one's parent; ``parent_pid`` is the run's own
    pid, passed explicitly so a worker started through another layer (gymnasium's async vector
    env) is checked against the run itself."""
    exit_with_parent()
    if os.getppid() != parent_pid:
        os._exit(1)
