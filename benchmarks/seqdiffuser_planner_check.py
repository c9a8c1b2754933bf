"""SeqDiffuser's planner half on the expert's own grasps: how often do ranking, RRTConnect and the
FK transit turn a known-good grasp into a lift?

    python benchmarks/seqdiffuser_planner_check.py [--trials 8] [--stages 1 2 3]
    python benchmarks/seqdiffuser_planner_check.py --calibrate --trials 30

For each trial the env resets on the *training* bank with a seed from 2**35 up (outside every
evaluation range), the privileged expert plans Pose(b, f_k), and that one grasp goes through
SeqDiffuser's pipeline (:meth:`SeqDiffuserPolicy.rank_candidates`, :meth:`PlanningScene.plan`,
the transit + scripted closure). Beside it the expert's own open-loop execution of the same
grasp from the same reset. The gap between the two is what the decoupled planner costs; the
gap between this and SeqDiffuser's evaluation is what the grasp generator costs.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import seqgrasp_env  # noqa: F401
from baselines.seqdiffuser.config import get_profile
from baselines.seqdiffuser.grasps import Grasp
from baselines.seqdiffuser.planner import PlanningScene
from baselines.seqdiffuser.policy import SeqDiffuserPolicy
from seqgrasp_env.expert import plan_for_env, scripted_actions
from seqgrasp_env.protocol import draw_training_start

SEED_BASE = 2**35


def run(env, actions) -> bool:
    info = {}
    for k in range(150):
        *_, term, trunc, info = env.step(np.asarray(actions[min(k, len(actions) - 1)], np.float32))
        if term or trunc:
            break
    return bool(info.get("is_success", False))


def calibrate(env, policy, trials: int, stages) -> None:
    """How deep the expert's own open hand (and what it holds) penetrates table and target at
    its grasp and pre-grasp poses: the source of SeqDiffuser's ranking tolerances."""
    rows = {
        k: []
        for k in (
            "grasp table",
            "grasp target (hand)",
            "grasp target (held objects)",
            "pre-grasp table",
            "pre-grasp target",
        )
    }
    for stage in stages:
        for t in range(trials):
            seed = SEED_BASE + 100000 + 1000 * stage + t
            env.reset(
                seed=seed, options=draw_training_start(np.random.default_rng(seed), stages=(stage,))
            )
            plan, _ = plan_for_env(env)
            scene = PlanningScene(env, policy.planner_config)
            q_pre = scene.ik(plan.hand_pos - plan.approach * plan.approach_distance, plan.hand_quat)
            q_at = None if q_pre is None else scene.ik(plan.hand_pos, plan.hand_quat, q_pre)
            if q_at is None:
                continue
            for q, name in ((q_at, "grasp"), (q_pre, "pre-grasp")):
                pen = scene.penetrations(q, plan.open_q)
                tgt = [(g, d) for g, o, d in pen if o == scene.target_geom]
                rows[f"{name} table"].append(
                    max([d for _, o, d in pen if o != scene.target_geom] + [0])
                )
                if name == "grasp":
                    rows["grasp target (hand)"].append(
                        max([d for g, d in tgt if not scene.held_geom[g]] + [0])
                    )
                    rows["grasp target (held objects)"].append(
                        max([d for g, d in tgt if scene.held_geom[g]] + [0])
                    )
                else:
                    rows["pre-grasp target"].append(max([d for _, d in tgt] + [0]))
    print("| penetration (m) | grasps | touching | p95 | max |\n|---|---|---|---|---|")
    for name, v in rows.items():
        v = np.asarray(v)
        print(
            f"| {name} | {len(v)} | {np.mean(v > 0):.0%} | {np.quantile(v, 0.95):.4f} | {v.max():.4f} |"
        )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=8, help="trials per stage")
    p.add_argument("--stages", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument(
        "--calibrate",
        action="store_true",
        help="print the expert grasps' penetration depths instead (the ranking's "
        "tolerances; seeds from 2**35 + 100000)",
    )
    args = p.parse_args(argv)
    env = gym.make("SeqGrasp-v0", point_cloud=False)
    if args.calibrate:
        calibrate(env, SeqDiffuserPolicy(get_profile("cpu").policy), args.trials, args.stages)
        return 0
    policy = SeqDiffuserPolicy(get_profile("cpu").policy)
    policy.bind(env)
    print(
        "| stage | expert open-loop | planner half | refused by ranking | no path | plan s (mean) |"
    )
    print("|---|---|---|---|---|---|")
    for stage in args.stages:
        ok_exp = ok_plan = refused = no_path = 0
        times = []
        for t in range(args.trials):
            seed = SEED_BASE + 1000 * stage + t
            rng = np.random.default_rng(seed)
            opts = draw_training_start(rng, stages=(stage,))
            env.reset(seed=seed, options=opts)
            plan, start = plan_for_env(env)
            ok_exp += run(env, scripted_actions(plan, start))
            env.reset(seed=seed, options=opts)
            plan, start = plan_for_env(env)
            pre = plan.hand_pos - plan.approach * plan.approach_distance
            close = plan.hand_pos if plan.close_pos is None else plan.close_pos
            g = Grasp(plan.hand_pos, plan.hand_quat, pre, close, plan.open_q, plan.close_q)
            t0 = time.perf_counter()
            scene = PlanningScene(env, policy.planner_config)
            ranked, _ = policy.rank_candidates(scene, [g], plan.opposition)
            if not ranked:
                refused += 1
                continue
            path, _ = scene.plan(scene.start_arm, ranked[0][2], g.open_q)
            times.append(time.perf_counter() - t0)
            if path is None:
                no_path += 1
                continue
            ok_plan += run(env, policy._actions_for(scene, g, plan.opposition, path))
        n = args.trials
        print(
            f"| {stage} | {ok_exp}/{n} | {ok_plan}/{n} | {refused} | {no_path} | "
            f"{np.mean(times) if times else float('nan'):.2f} |"
        )
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
