"""The expert on one OS sequence, with the way each failed trial failed (planner development).

Runs the privileged expert (``seqgrasp_env.expert``) for the last grasp of a sequence such as
``f3->f2->f1`` from start states that already hold the earlier objects, and sorts every failure:

* ``planner``: the planner refused (no grasp exists);
* ``dropped earlier (<phase>)``: an object in hand was lost, and in which executor phase
  (pregrasp / approach / close / lift, from ``ExecutorConfig``) it was first lost;
* ``target lost``: the target was held at some step but not at the end (or not lifted 10 cm);
* ``target never held``: the target never had the hand's contact off the table.

Start states come from the packaged **training** bank (``seqgrasp_env/assets/init_states.npz``,
25 per history; never the evaluation bank) or, with ``--root``, from the successful final states
of a collection (``data/demos``). The target object (all 15) and the env seed are drawn from
``--seed``; env seeds start at 2**33, outside the evaluation and collection ranges.

    python benchmarks/expert_sequence.py f3->f2->f1 [--trials 40] [--seed 12345] [--root data/demos]
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter, defaultdict

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

#: Env seeds of this tool start here (the DPPO fine-tuning range, 2**33.., is also outside the
#: evaluation and collection ranges; a development trial never reuses an evaluation start).
SEED_BASE = 1 << 33


def parse_sequence(text: str) -> tuple[list[str], str]:
    """``"f3->f2->f1"`` -> (history ``["f3", "f2"]``, OS ``"f1"``); checked against the OS list."""
    from seqgrasp_env.opposition import OPPOSITION_SPACES
    from seqgrasp_env.spaces import MAX_STAGES

    names = [s.strip() for s in text.split("->")]
    unknown = [n for n in names if n not in OPPOSITION_SPACES]
    if unknown:
        raise ValueError(f"unknown OS {unknown} in {text!r}; known: {list(OPPOSITION_SPACES)}")
    if not 2 <= len(names) <= MAX_STAGES or len(set(names)) != len(names):
        raise ValueError(f"{text!r}: a sequence is 2-{MAX_STAGES} distinct OSes (stage 2 or 3)")
    return names[:-1], names[-1]


def start_states(history: list[str], root: str | None) -> list:
    from seqgrasp_env.bank import InitStateBank
    from seqgrasp_env.data import episode_files as ef
    from seqgrasp_env.state import states_with_history

    if root is None:
        states = InitStateBank.load().states
    else:
        states = ef.final_states(ef.stage_dir(root, len(history)))
    pool = states_with_history(states, history)
    if not pool:
        raise ValueError(
            f"no start state with history {'->'.join(history)} in {root or 'the training bank'}"
        )
    return pool


def phase_of(step: int, cfg) -> str:
    """The executor phase that action ``step`` (0-based) belongs to."""
    ends = np.cumsum(
        [
            cfg.pregrasp_steps + cfg.settle_steps,
            cfg.approach_steps + cfg.settle_steps,
            cfg.close_steps + cfg.settle_steps,
        ]
    )
    return ("pregrasp", "approach", "close", "lift")[int(np.searchsorted(ends, step, "right"))]


def failure_mode(infos: list[dict], planner_error: str, cfg) -> str:
    """How a trial ended ("ok" for a success); ``infos`` are the env infos after each step."""
    if planner_error:
        return "planner"
    last = infos[-1]
    if last["is_success"]:
        return "ok"
    earlier = np.array([bool(np.all(i["held"])) for i in infos])
    if not earlier[-1]:
        return f"dropped earlier ({phase_of(int(np.argmax(~earlier)), cfg)})"
    if any(bool(i["target_held"]) for i in infos):
        return "target lost"
    return "target never held"


def run(sequence: str, trials: int, seed: int, root: str | None) -> dict:
    import gymnasium as gym

    import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0)
    from seqgrasp_env.data.collect import record_expert_episode
    from seqgrasp_env.expert.executor import ExecutorConfig
    from seqgrasp_env.objects import OBJECT_NAMES

    history, opposition = parse_sequence(sequence)
    pool = start_states(history, root)
    env = gym.make("SeqGrasp-v0", point_cloud=False)
    rng = np.random.default_rng(seed)
    modes: Counter = Counter()
    by_object: dict[str, list[bool]] = defaultdict(list)
    cfg = ExecutorConfig()
    try:
        for _ in range(trials):
            start = pool[int(rng.integers(len(pool)))]
            obj = OBJECT_NAMES[int(rng.integers(len(OBJECT_NAMES)))]
            env_seed = SEED_BASE + int(rng.integers(1 << 32))
            traj = record_expert_episode(
                env,
                env_seed,
                {
                    "stage": len(history) + 1,
                    "opposition": opposition,
                    "object": obj,
                    "init_state": start,
                },
            )
            # infos[0] is the reset's; a planner refusal has no steps and is classified first
            mode = failure_mode(traj["infos"][1:], traj["planner_error"], cfg)
            modes[mode] += 1
            by_object[obj].append(mode == "ok")
    finally:
        env.close()
    return {
        "sequence": sequence,
        "trials": trials,
        "starts": len(pool),
        "modes": dict(modes),
        "by_object": {k: (sum(v), len(v)) for k, v in sorted(by_object.items())},
    }


def report(res: dict) -> str:
    ok = res["modes"].get("ok", 0)
    lines = [
        f"{res['sequence']}: {ok}/{res['trials']} ({100 * ok / res['trials']:.0f} %), "
        f"{res['starts']} start states",
        "",
        "| outcome | trials |",
        "|---|---|",
    ]
    lines += [f"| {m} | {n} |" for m, n in sorted(res["modes"].items(), key=lambda x: -x[1])]
    lines += ["", "| target | success |", "|---|---|"]
    lines += [f"| {o} | {a}/{b} |" for o, (a, b) in res["by_object"].items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("sequence", help="e.g. f3->f2->f1 (the last OS is the grasp under test)")
    p.add_argument("--trials", type=int, default=40)
    p.add_argument("--seed", type=int, default=12345, help="draws of starts, targets, env seeds")
    p.add_argument(
        "--root",
        default=None,
        help="collection folder to draw starts from (default: the training bank)",
    )
    args = p.parse_args(argv)
    if args.trials < 1:
        p.error("--trials must be >= 1")
    try:
        print(report(run(args.sequence, args.trials, args.seed, args.root)))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
