"""Vector-env throughput: ``gymnasium.vector.AsyncVectorEnv`` with N workers against one env,
measured in one run, random actions, point cloud on or off.

    python benchmarks/vector_speed.py                # N = 1 (a single env, no vector) and 2
    python benchmarks/vector_speed.py --num-envs 2 4 --steps 600

The single-env row steps ``gym.make("SeqGrasp-v0")`` in this process; each vector row steps
N such envs in N spawn processes (autoreset on, the default next-step mode), and counts env
steps (N per vector step). Issue #8's goal: 2 workers >= 1.8x one env's steps/s on 2 cores.
"""

from __future__ import annotations

import argparse
import functools
import time

import gymnasium as gym
import numpy as np

import seqgrasp_env  # noqa: F401


def _make(point_cloud: bool, stage: int):
    import seqgrasp_env  # noqa: F401  (registers the id in the worker)

    return gym.make("SeqGrasp-v0", point_cloud=point_cloud, stage=stage)


def single_env_rate(point_cloud: bool, stage: int, steps: int, seed: int) -> float:
    env = _make(point_cloud, stage)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    t0 = time.perf_counter()
    for a in actions:
        *_, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def vector_env_rate(point_cloud: bool, stage: int, num_envs: int, steps: int, seed: int) -> float:
    fns = [functools.partial(_make, point_cloud, stage)] * num_envs
    envs = gym.vector.AsyncVectorEnv(fns, context="spawn")
    envs.reset(seed=seed)
    envs.action_space.seed(seed)
    n_vec = max(1, steps // num_envs)
    actions = [envs.action_space.sample() for _ in range(n_vec)]
    envs.step(actions[0])  # workers warm
    t0 = time.perf_counter()
    for a in actions:
        envs.step(a)
    rate = n_vec * num_envs / (time.perf_counter() - t0)
    envs.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[2])
    parser.add_argument("--stages", type=int, nargs="+", default=[1, 3])
    parser.add_argument("--steps", type=int, default=600, help="env steps per measurement")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"{'cloud':<6}{'stage':>6}{'envs':>6}{'env steps/s':>13}{'x one env':>11}")
    for cloud in (False, True):
        for stage in args.stages:
            one = single_env_rate(cloud, stage, args.steps, args.seed)
            print(f"{'on' if cloud else 'off':<6}{stage:>6}{1:>6}{one:>13.0f}{1.0:>11.2f}", flush=True)
            for n in args.num_envs:
                rate = vector_env_rate(cloud, stage, n, args.steps, args.seed)
                print(f"{'on' if cloud else 'off':<6}{stage:>6}{n:>6}{rate:>13.0f}{rate / one:>11.2f}",
                      flush=True)


if __name__ == "__main__":
    main()
