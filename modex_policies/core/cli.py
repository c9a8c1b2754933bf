"""Command lines generated from dataclasses with tyro (as CleanRL's ``Args``).

tyro rather than draccus: it is already the project's dependency, reads the attribute
docstrings of plain dataclasses as help text and needs no registry or config files. Each CLI is
a dataclass of its own, one attribute docstring per field; a field that overrides a config field
carries that field's name (the flag spelling set with ``tyro.conf.arg(name=...)`` where an old
spelling differs), so :func:`apply` replaces config fields by name: no flag is mapped by hand.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import tyro

T = TypeVar("T")
C = TypeVar("C")


def parse(cls: type[T], argv: Sequence[str] | None, prog: str, doc: str | None) -> T:
    """``cls`` from the command line (``--flag`` for a bool, no ``--no-flag`` twin); a usage
    error exits 2 with a message naming the flag."""
    first = (doc or "").strip().split("\n\n")[0]
    return tyro.cli(
        cls,
        args=None if argv is None else list(argv),
        prog=prog,
        description=first,
        config=(tyro.conf.FlagCreatePairsOff,),
    )


def given(args: Any, config: Any) -> dict[str, Any]:
    """The fields of ``args`` named as fields of the ``config`` dataclass whose value is not
    None (an option not given)."""
    names = {f.name for f in dataclasses.fields(config)}
    return {
        f.name: getattr(args, f.name)
        for f in dataclasses.fields(args)
        if f.name in names and getattr(args, f.name) is not None
    }


def apply(config: C, args: Any) -> C:
    """``config`` with every field ``args`` gives (:func:`given`) replaced."""
    return dataclasses.replace(config, **given(args, config))


@dataclass
class BCRunArgs:
    """The options every behaviour-cloning trainer's command line shares."""

    out: Path = tyro.MISSING
    """Output folder."""
    steps: int | None = None
    """Optimiser steps (the profile's if omitted; on --resume the run's own)."""
    seed: int = 0
    """Seeds model initialisation, data order and diffusion noise."""
    checkpoint_every: int | None = None
    """Steps between resumable checkpoints (the profile's if omitted)."""
    num_threads: int | None = None
    """Torch intra-op threads (the profile's if omitted)."""
    resume: bool = False
    """Continue the run in OUT from its state (a fresh start where it has none)."""
    overwrite: bool = False
    """Delete the run already in OUT (state, log, policy) and start afresh."""
    no_progress: bool = False
    """No progress bar."""
