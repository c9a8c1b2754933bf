"""The init-state bank: successful stage-1/2 end states that start stages 2 and 3.

The package ships a small bank (``seqgrasp_env/assets/init_states.npz``) so that
``gym.make("SeqGrasp-v0", stage=2)`` works on a fresh install. This module is the runtime part
(load, save, sample); the offline builder is :mod:`seqgrasp_env.data.bank_builder`:

    python -m seqgrasp_env.data.bank_builder --from-dataset data/demos --per-history 25 \
        --seed 0 --out PATH

File format (``.npz``, no pickles):
``version`` (), ``stage`` (N,) the stage each state starts, ``history``/``objects`` (N, 2)
unicode with "" padding, ``robot_qpos``/``robot_qvel`` (N, 23), ``object_qpos`` (N, 2, 7),
``object_qvel`` (N, 2, 6), ``action`` (N, 22); see :mod:`seqgrasp_env.state`.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

import numpy as np

from seqgrasp_env.npzio import atomic_savez, load_checked
from seqgrasp_env.spaces import ACTION_DIM, MAX_STAGES, QPOS_DIM
from seqgrasp_env.state import (
    STATE_KEYS,
    STATE_VERSION,
    StageState,
    starts_for_os,
    states_with_history,
)

BANK_VERSION = 1
_K = MAX_STAGES - 1
#: The arrays of a bank file: a stage column, then each stage-state key (padded, module doc).
_KEYS = ("stage", *STATE_KEYS)


def default_bank_path() -> Path:
    return Path(str(resources.files("seqgrasp_env") / "assets" / "init_states.npz"))


def default_eval_bank_path() -> Path:
    """The evaluation bank: start states from the expert's own evaluation collection (seeds
    from 2**31 on), never from the training data; the evaluation protocol uses it."""
    return Path(str(resources.files("seqgrasp_env") / "assets" / "eval_states.npz"))


class InitStateBank:
    """A list of :class:`StageState` with sampling by stage and OS compatibility."""

    def __init__(self, states: list[StageState], source: str = "<memory>"):
        self.states = list(states)
        self.source = source

    def __len__(self) -> int:
        return len(self.states)

    def for_stage(self, stage: int) -> list[StageState]:
        return [s for s in self.states if s.stage == stage]

    def sample(
        self,
        stage: int,
        rng: np.random.Generator,
        exclude_os: str | None = None,
        history: tuple[str, ...] | list[str] | None = None,
    ) -> StageState:
        """A uniformly drawn start state of ``stage`` whose history does not use ``exclude_os``
        and, if given, is exactly ``history`` (the OSes of the earlier grasps, in order)."""
        pool = self.for_stage(stage)
        if exclude_os is not None:
            pool = starts_for_os(pool, exclude_os)
        if history is not None:
            pool = states_with_history(pool, history)
        if not pool:
            have = sorted({tuple(s.history) for s in self.for_stage(stage)})
            raise ValueError(
                f"the init-state bank {self.source} has no stage-{stage} state"
                + (f" compatible with OS {exclude_os!r}" if exclude_os else "")
                + (f" with history {list(history)}" if history is not None else "")
                + f"; histories available: {have or 'none'}; rebuild it with "
                "`python -m seqgrasp_env.data.bank_builder` or pass options={'init_state': ...}"
            )
        return pool[int(rng.integers(len(pool)))]

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> None:
        """Write atomically (temporary file + rename): a crash never leaves half a bank."""
        path = Path(path)
        n = len(self.states)
        hist = np.full((n, _K), "", dtype="<U8")
        objs = np.full((n, _K), "", dtype="<U32")
        oq, ov = np.zeros((n, _K, 7)), np.zeros((n, _K, 6))
        for i, s in enumerate(self.states):
            k = len(s.history)
            hist[i, :k], objs[i, :k] = s.history, s.objects
            oq[i, :k], ov[i, :k] = s.object_qpos, s.object_qvel
        arrays = dict(
            version=np.array(BANK_VERSION),
            stage=np.array([s.stage for s in self.states]),
            history=hist,
            objects=objs,
            robot_qpos=np.array([s.robot_qpos for s in self.states]).reshape(n, QPOS_DIM),
            robot_qvel=np.array([s.robot_qvel for s in self.states]).reshape(n, QPOS_DIM),
            object_qpos=oq,
            object_qvel=ov,
            action=np.array([s.action for s in self.states]).reshape(n, ACTION_DIM),
        )
        atomic_savez(path, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike | None = None) -> InitStateBank:
        """Load a bank; ``None`` = the bundled one. Bad files raise ValueError naming the file."""
        path = Path(path) if path is not None else default_bank_path()
        if not path.exists():
            raise ValueError(
                f"init-state bank {path} does not exist; build it with "
                "`python -m seqgrasp_env.data.bank_builder --out <path>` or pass "
                "options={'init_state': ...}"
            )
        check_bank_file(path)
        data = load_checked(path, "init-state bank", _KEYS, "version", BANK_VERSION)
        _check_stage_column(data["stage"], path)
        states = []
        for i in range(len(data["stage"])):
            try:
                states.append(_row_state(data, i))
            except (ValueError, TypeError) as e:
                raise ValueError(f"init-state bank {path}, row {i}: {e}") from e
        return cls(states, source=str(path))


def check_bank_file(path: str | os.PathLike) -> None:
    """Refuse (ValueError naming the file) a file that is not an init-state bank, from its
    header only: not an ``.npz`` archive (e.g. a checkpoint), another kind of archive, or a
    version this package does not read."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(4)
    if head not in (b"PK\x03\x04", b"PK\x05\x06"):  # the zip archive an .npz is
        raise ValueError(
            f"{path} is not an init-state bank: not an .npz archive (starts with {head!r})"
        )
    data = load_checked(
        path, "init-state bank", _KEYS, "version", BANK_VERSION, keep=lambda k: k == "stage"
    )
    _check_stage_column(data["stage"], path)


def _check_stage_column(stage: np.ndarray, path: Path) -> None:
    """A bank starts stages 2..MAX_STAGES (a stage-1 start is the home pose)."""
    if stage.dtype.kind not in "iu" or stage.ndim != 1:
        raise ValueError(
            f"init-state bank {path}: 'stage' must be a 1-d integer array, got dtype "
            f"{stage.dtype} shape {stage.shape}"
        )
    bad = np.flatnonzero((stage < 2) | (stage > MAX_STAGES))
    if bad.size:
        raise ValueError(
            f"init-state bank {path}: rows {bad[:10].tolist()} start stage "
            f"{stage[bad[:10]].tolist()}; a bank holds starts of stages 2..{MAX_STAGES}"
        )


def _row_state(data: dict, i: int) -> StageState:
    k = int(data["stage"][i]) - 1
    return StageState(
        history=[str(h) for h in data["history"][i, :k]],
        objects=[str(o) for o in data["objects"][i, :k]],
        robot_qpos=data["robot_qpos"][i],
        robot_qvel=data["robot_qvel"][i],
        object_qpos=data["object_qpos"][i, :k],
        object_qvel=data["object_qvel"][i, :k],
        action=data["action"][i],
        version=STATE_VERSION,
    )


if __name__ == "__main__":
    raise SystemExit(
        "the bank builder moved: python -m seqgrasp_env.data.bank_builder "
        "--from-dataset data/demos --per-history 25 --seed 0 --out PATH"
    )
