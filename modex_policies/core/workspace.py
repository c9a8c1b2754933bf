"""The trainer base every trainer of the zoo builds on (BC, DPPO, the PPO wrapper).

In the spirit of Diffusion Policy's ``workspace/base_workspace.py``: one save and one load over
every attribute that has ``state_dict`` / ``load_state_dict`` (modules, optimisers, LR
schedulers, EMA, normalisers; :meth:`Workspace.stateful_attributes`), plus the trainer's own
counters and configs (:meth:`Workspace.extra_state`) and the torch / numpy / python RNG states,
in the one state format of :mod:`modex_policies.core.state_io` (safetensors + JSON, written
atomically, never unpickled). The run folder is claimed once (:func:`prepare_out_dir`: a fresh
run never writes over another run), the config is written once per start, and every log row
goes to ``log.csv`` (:mod:`modex_policies.core.csvlog`) and to TensorBoard (``tb/``).

A trainer resumes exactly when everything its next step draws is in the state: the RNG states
here, and the trainer's own pure functions of (seed, step) for batches and noise.
"""

from __future__ import annotations

import json
import math
import random
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from modex_policies.core.checkpoint import load_train_state
from modex_policies.core.csvlog import append_row, rewind
from modex_policies.core.state_io import StateFormatError, load_state, save_state
from seqgrasp_env.npzio import atomic_write_bytes
from seqgrasp_env.outputs import check_output_location

LOG_FILE = "log.csv"
CONFIG_FILE = "config.json"
TB_DIR = "tb"
#: The log columns of every RL trainer's rollouts (DPPO, PPO): success overall and by stage,
#: episodes by stage, OS respected.
ROLLOUT_FIELDS = (
    "success",
    *(f"success_stage{s}" for s in (1, 2, 3)),
    *(f"episodes_stage{s}" for s in (1, 2, 3)),
    "os_respected",
)

# ---- RNG state -------------------------------------------------------------------------------


def capture_rng_state() -> dict[str, Any]:
    """torch / numpy / python global RNG states (tensors and plain values)."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": [
            kind,
            torch.from_numpy(keys.astype(np.int64)),
            int(pos),
            int(has_gauss),
            float(gauss),
        ],
        "python": random.getstate(),
    }


def restore_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    kind, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))


# ---- the run folder --------------------------------------------------------------------------


#: State files of every trainer of the zoo, today's and the formats before (glob patterns).
ANY_RUN_STATE = ("*_state.safetensors", "*_state.pt", "checkpoint.json", "ppo_state*.zip",
                 "vecnormalize*.pkl")  # fmt: skip


class RunExistsError(FileExistsError):
    """A fresh run was asked for in a folder that already holds a run."""


def _present(out_dir: Path, patterns: Sequence[str]) -> list[Path]:
    found: list[Path] = []
    for pattern in patterns:
        found += sorted(p for p in out_dir.glob(pattern) if p not in found)
    return found


def _remove(paths: Sequence[Path]) -> None:
    for path in paths:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def prepare_out_dir(
    out_dir: Path,
    *,
    resume: bool,
    overwrite: bool,
    state_files: Sequence[str],
    run_files: Sequence[str],
) -> bool:
    """Claim ``out_dir`` for a run; True where the run resumes a state found there.

    A fresh run into a folder that holds any of ``state_files`` or ``run_files`` (glob patterns)
    is refused, naming ``--resume`` and ``--overwrite``; with ``overwrite`` those files (and
    ``tb/``) are deleted first, each named on stdout. A ``resume`` that finds no state starts
    afresh; a log left there belongs to no checkpoint and is dropped with its ``tb/``.

    Raises:
        ValueError: ``resume`` and ``overwrite`` both given.
        RunExistsError: a fresh run over a run, without ``overwrite``.
    """
    if resume and overwrite:
        raise ValueError(
            "--resume continues the run in the folder, --overwrite deletes it: not both"
        )
    check_output_location(out_dir, "folder", "--out")  # never inside the installed package
    out_dir.mkdir(parents=True, exist_ok=True)
    states = _present(out_dir, state_files)
    if resume and states:
        return True
    if resume:
        # No state of this trainer: a log alone belongs to no checkpoint and is dropped, but
        # another run's files (its state, or a policy whose state is gone) are never touched.
        other = [p for p in _present(out_dir, [*run_files, *ANY_RUN_STATE]) if p.name != LOG_FILE]
        if other:
            raise RunExistsError(
                f"{out_dir} holds another run ({', '.join(p.name for p in other)}) and no "
                f"{' / '.join(state_files)} to resume: choose another --out, or --overwrite "
                "to delete that run and start afresh"
            )
        _remove(_present(out_dir, (LOG_FILE, TB_DIR)))
        return False
    found = _present(out_dir, [*state_files, *run_files])
    if found and not overwrite:
        names = ", ".join(p.name for p in found)
        raise RunExistsError(
            f"{out_dir} already holds a run ({names}): pass --resume to continue it, "
            "--overwrite to delete its files and start afresh, or choose another --out"
        )
    if found:
        found += _present(out_dir, (CONFIG_FILE, "provenance.json", TB_DIR))
        for path in found:
            print(f"--overwrite: deleting {path}")
        _remove(found)
    return False


# ---- the base --------------------------------------------------------------------------------


class Workspace:
    """Save, load, log and claim the folder for one trainer.

    A subclass sets ``STATE_FILE``, ``LOG_FIELDS`` and ``LOG_KEY`` (the log's step column, also
    TensorBoard's step), names the attributes not to save in ``exclude_state_keys`` (a frozen
    copy, the actor whose trainable part it saves itself) and implements ``extra_state`` /
    ``load_extra_state`` for what is not an object with a ``state_dict``.
    """

    STATE_FILE: ClassVar[str]
    #: The state file of the torch format this code wrote before (read, converted, replaced).
    LEGACY_STATE_FILE: ClassVar[str | None] = None
    LOG_FIELDS: ClassVar[tuple[str, ...]]
    LOG_KEY: ClassVar[str]
    TB_PREFIX: ClassVar[str]
    #: What marks a run besides its state (glob patterns under the folder).
    RUN_FILES: ClassVar[tuple[str, ...]] = (LOG_FILE, "policy.safetensors")
    exclude_state_keys: ClassVar[tuple[str, ...]] = ()

    out_dir: Path
    _tb: Any = None

    # ---- folder ------------------------------------------------------------------------------

    @classmethod
    def state_files(cls) -> tuple[str, ...]:
        return (cls.STATE_FILE,) + ((cls.LEGACY_STATE_FILE,) if cls.LEGACY_STATE_FILE else ())

    @classmethod
    def claim(cls, out_dir: str | Path, resume: bool, overwrite: bool = False) -> bool:
        """:func:`prepare_out_dir` with this trainer's files."""
        return prepare_out_dir(
            Path(out_dir),
            resume=resume,
            overwrite=overwrite,
            state_files=cls.state_files(),
            run_files=cls.RUN_FILES,
        )

    @classmethod
    def read_state(cls, out_dir: str | Path) -> dict[str, Any] | None:
        """The state the run in ``out_dir`` resumes from (None where it has none): this
        format's file, or one of the torch format this code wrote before, converted."""
        path = Path(out_dir) / cls.STATE_FILE
        if path.exists():
            return cls.check_state(load_state(path), path)
        if cls.LEGACY_STATE_FILE and (Path(out_dir) / cls.LEGACY_STATE_FILE).exists():
            legacy = Path(out_dir) / cls.LEGACY_STATE_FILE
            return cls.check_state(cls.convert_legacy(load_train_state(legacy)), legacy)
        return None

    @classmethod
    def check_state(cls, state: dict[str, Any], path: Path) -> dict[str, Any]:
        if state.get("trainer") != cls.__name__:
            raise StateFormatError(
                f"{path} is a {state.get('trainer')!r} state, not {cls.__name__}"
            )
        return state

    @classmethod
    def convert_legacy(cls, old: dict[str, Any]) -> dict[str, Any]:
        raise StateFormatError(f"{cls.__name__} has no earlier state format")

    # ---- state -------------------------------------------------------------------------------

    def stateful_attributes(self) -> dict[str, Any]:
        """Every attribute with ``state_dict`` and ``load_state_dict``, in definition order."""
        return {
            name: value
            for name, value in vars(self).items()
            if name not in self.exclude_state_keys
            and not isinstance(value, type)
            and callable(getattr(value, "state_dict", None))
            and callable(getattr(value, "load_state_dict", None))
        }

    def extra_state(self) -> dict[str, Any]:
        return {}

    def load_extra_state(self, extra: dict[str, Any]) -> None:
        """Restore what :meth:`extra_state` saved."""

    def state_dict(self) -> dict[str, Any]:
        return {
            "trainer": type(self).__name__,
            "attributes": {k: v.state_dict() for k, v in self.stateful_attributes().items()},
            "extra": self.extra_state(),
            "rng": capture_rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        saved = state["attributes"]
        own = self.stateful_attributes()
        if set(saved) != set(own):
            raise StateFormatError(
                f"the state holds {sorted(saved)}, this {type(self).__name__} has {sorted(own)}"
            )
        for name, obj in own.items():
            obj.load_state_dict(saved[name])
        self.load_extra_state(state["extra"])
        restore_rng_state(state["rng"])

    def save_state(self) -> None:
        """Write the state atomically; a state of the earlier format, now superseded, goes."""
        save_state(self.state_dict(), self.out_dir / self.STATE_FILE)
        if self.LEGACY_STATE_FILE:
            (self.out_dir / self.LEGACY_STATE_FILE).unlink(missing_ok=True)

    # ---- config and log ----------------------------------------------------------------------

    def write_config(self, config: dict[str, Any]) -> None:
        text = json.dumps(config, indent=2) + "\n"
        atomic_write_bytes(self.out_dir / CONFIG_FILE, text.encode())

    def rewind_log(self, upto: float) -> list[dict[str, str]]:
        """Drop the rows logged after the checkpoint resumed from; returns the rows kept."""
        return rewind(self.out_dir / LOG_FILE, self.LOG_FIELDS, self.LOG_KEY, upto)

    def open_log(self, step: int) -> None:
        """Open TensorBoard's writer, dropping events after ``step`` (a resumed run's)."""
        from torch.utils.tensorboard import SummaryWriter  # tensorboard only when training

        self._tb = SummaryWriter(str(self.out_dir / TB_DIR), purge_step=step)

    def log(self, row: dict[str, Any]) -> None:
        append_row(self.out_dir / LOG_FILE, self.LOG_FIELDS, row)
        if self._tb is not None:
            for k, v in row.items():
                if k != self.LOG_KEY and isinstance(v, (int, float)) and math.isfinite(v):
                    self._tb.add_scalar(f"{self.TB_PREFIX}/{k}", v, row[self.LOG_KEY])
            self._tb.flush()

    def close_log(self) -> None:
        if self._tb is not None:
            self._tb.close()
            self._tb = None
