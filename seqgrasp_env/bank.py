"""The init-state bank: successful stage-1/2 end states that start stages 2 and 3.

The package ships a small bank (``seqgrasp_env/assets/init_states.npz``) so that
``gym.make("SeqGrasp-v0", stage=2)`` works on a fresh install. Regenerate it with

    python -m seqgrasp_env.bank --per-os 12 --seed 0 --out seqgrasp_env/assets/init_states.npz

which runs the expert (stage 1 over every OS and object, then stage 2 from those successes)
and keeps the final states of successful episodes, or from a collected dataset with

    python -m seqgrasp_env.bank --from-dataset data/demos --per-history 25 File format (``.npz``, no pickles):
``version`` (), ``stage`` (N,) the stage each state starts, ``history``/``objects`` (N, 2)
unicode with "" padding, ``robot_qpos``/``robot_qvel`` (N, 23), ``object_qpos`` (N, 2, 7),
``object_qvel`` (N, 2, 6), ``action`` (N, 22); see :mod:`seqgrasp_env.state`.
"""

from __future__ import annotations

import argparse
import os
from importlib import resources
from pathlib import Path

import numpy as np

from seqgrasp_env.npzio import atomic_savez, load_checked
from seqgrasp_env.opposition import MAX_STAGES
from seqgrasp_env.state import STATE_VERSION, StageState

BANK_VERSION = 1
_K = MAX_STAGES - 1
_KEYS = ("version", "stage", "history", "objects", "robot_qpos", "robot_qvel", "object_qpos",
         "object_qvel", "action")


def default_bank_path() -> Path:
    return Path(str(resources.files("seqgrasp_env") / "assets" / "init_states.npz"))


class InitStateBank:
    """A list of :class:`StageState` with sampling by stage and OS compatibility."""

    def __init__(self, states: list[StageState], source: str = "<memory>"):
        self.states = list(states)
        self.source = source

    def __len__(self) -> int:
        return len(self.states)

    def for_stage(self, stage: int) -> list[StageState]:
        return [s for s in self.states if s.stage == stage]

    def sample(self, stage: int, rng: np.random.Generator, exclude_os: str | None = None) -> StageState:
        """A uniformly drawn start state of ``stage`` whose history does not use ``exclude_os``."""
        pool = [s for s in self.for_stage(stage) if exclude_os is None or exclude_os not in s.history]
        if not pool:
            have = sorted({tuple(s.history) for s in self.for_stage(stage)})
            raise ValueError(
                f"the init-state bank {self.source} has no stage-{stage} state"
                + (f" compatible with OS {exclude_os!r}" if exclude_os else "")
                + f"; histories available: {have or 'none'}; regenerate it with "
                "`python -m seqgrasp_env.bank` or pass options={'init_state': ...}"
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
            version=np.array(BANK_VERSION), stage=np.array([s.stage for s in self.states]),
            history=hist, objects=objs,
            robot_qpos=np.array([s.robot_qpos for s in self.states]).reshape(n, 23),
            robot_qvel=np.array([s.robot_qvel for s in self.states]).reshape(n, 23),
            object_qpos=oq, object_qvel=ov,
            action=np.array([s.action for s in self.states]).reshape(n, 22),
        )
        atomic_savez(path, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike | None = None) -> "InitStateBank":
        """Load a bank; ``None`` = the bundled one. Bad files raise ValueError naming the file."""
        path = Path(path) if path is not None else default_bank_path()
        if not path.exists():
            raise ValueError(
                f"init-state bank {path} does not exist; generate it with "
                "`python -m seqgrasp_env.bank --out <path>` or pass options={'init_state': ...}"
            )
        data = load_checked(path, "init-state bank", _KEYS, "version", BANK_VERSION)
        states = []
        for i in range(len(data["stage"])):
            k = int(data["stage"][i]) - 1
            states.append(StageState(
                history=[str(h) for h in data["history"][i, :k]],
                objects=[str(o) for o in data["objects"][i, :k]],
                robot_qpos=data["robot_qpos"][i], robot_qvel=data["robot_qvel"][i],
                object_qpos=data["object_qpos"][i, :k], object_qvel=data["object_qvel"][i, :k],
                action=data["action"][i], version=STATE_VERSION,
            ))
        return cls(states, source=str(path))


def generate_from_expert(per_os: int, seed: int, stages=(2, 3), progress: bool = True) -> InitStateBank:
    """Run the expert and keep successful end states as starts of the next stage.

    Stage 1: ``per_os`` episodes for each OS (objects cycled through the catalogue); stage 2:
    ``per_os`` episodes for each OS from the stage-2 starts found, and so on.
    """
    import gymnasium as gym
    from tqdm import tqdm

    import seqgrasp_env  # noqa: F401
    from seqgrasp_env.expert import run_expert_episode
    from seqgrasp_env.objects import OBJECT_NAMES
    from seqgrasp_env.opposition import OPPOSITION_SPACES

    env = gym.make("SeqGrasp-v0")
    found: dict[int, list[StageState]] = {1: []}
    ep_seed = seed
    for stage in range(1, max(stages)):
        starts = found.get(stage, [])
        found[stage + 1] = []
        jobs = [(os_, n) for os_ in OPPOSITION_SPACES for n in range(per_os)]
        for os_, n in tqdm(jobs, desc=f"stage {stage}", disable=not progress):
            options = {"opposition": os_, "object": OBJECT_NAMES[(n * 7 + ep_seed) % len(OBJECT_NAMES)]}
            if stage > 1:
                pool = [s for s in starts if os_ not in s.history]
                if not pool:
                    continue
                options["init_state"] = pool[ep_seed % len(pool)]
            ep_seed += 1
            try:
                res = run_expert_episode(env, seed=ep_seed, options=options)
            except (ValueError, RuntimeError):  # e.g. no heuristic for this OS yet
                continue
            if res["success"]:
                found[stage + 1].append(env.unwrapped.stage_state())
    return InitStateBank([s for st in stages for s in found.get(st, [])])


def from_dataset(root: str | os.PathLike, per_history: int, seed: int) -> InitStateBank:
    """Final states of successful stage-1/2 episodes of a collection folder (Algorithm 1's
    output), at most ``per_history`` per OS history, drawn with ``seed``."""
    from seqgrasp_env.data.collect import final_states

    rng = np.random.default_rng(seed)
    chosen: list[StageState] = []
    for stage in (1, 2):
        groups: dict[tuple, list[StageState]] = {}
        for st in final_states(Path(root) / f"stage{stage}"):
            groups.setdefault(tuple(st.history), []).append(st)
        for key in sorted(groups):
            states = groups[key]
            idx = rng.permutation(len(states))[:per_history]
            chosen += [states[i] for i in sorted(idx)]
    if not chosen:
        raise ValueError(f"no successful stage-1/2 episodes under {root}")
    return InitStateBank(chosen, source=str(root))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Build the stage-2/3 init-state bank.")
    parser.add_argument("--per-os", type=int, default=12, help="expert episodes per OS per stage")
    parser.add_argument("--from-dataset", default=None,
                        help="collection folder (data/demos): take final states from it instead "
                             "of running the expert")
    parser.add_argument("--per-history", type=int, default=25,
                        help="with --from-dataset: states kept per OS history")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(default_bank_path()))
    args = parser.parse_args(argv)
    if args.from_dataset:
        bank = from_dataset(args.from_dataset, args.per_history, args.seed)
    else:
        bank = generate_from_expert(args.per_os, args.seed)
    bank.save(args.out)
    for stage in (2, 3):
        hist = {}
        for s in bank.for_stage(stage):
            hist["->".join(s.history)] = hist.get("->".join(s.history), 0) + 1
        print(f"stage {stage}: {len(bank.for_stage(stage))} states {hist}")
    print(f"wrote {args.out} ({Path(args.out).stat().st_size / 1e3:.1f} kB)")


if __name__ == "__main__":
    main()
