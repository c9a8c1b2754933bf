"""Vector-env throughput against one env, measured in one run, random actions, point cloud on
or off: ``gymnasium.vector.AsyncVectorEnv`` (N spawn processes) and the native vector env
(``gym.make_vec(..., vectorization_mode="vector_entry_point")``: N envs in this process, physics
on C threads, :mod:`seqgrasp_env.vector`).

    python -m benchmarks.speed.vector_speed                  # async N = 2, 8; native N = 2, 8, 32
    python -m benchmarks.speed.vector_speed --async-envs 2 8 --native-envs 8 --steps 800

The single-env row steps ``gym.make("SeqGrasp-v0")`` in this process; vector rows count env
steps (N per vector step), autoreset on (next-step mode). Goals: async with 2 workers >= 1.8x
one env; native >= 1.5x async at N = 8.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import gymnasium as gym
import tyro

import seqgrasp_env  # noqa: F401


@dataclasses.dataclass(frozen=True)
class Config:
    """Vector-env throughput against one env."""

    async_envs: tuple[int, ...] = (2, 8)
    """Worker counts of ``AsyncVectorEnv`` to measure."""
    native_envs: tuple[int, ...] = (2, 8, 32)
    """Env counts of the native vector env to measure."""
    stages: tuple[int, ...] = (1, 3)
    """Task stages to measure."""
    steps: int = 600
    """Env steps per measurement."""
    seed: int = 0
    """Seed of the resets and of the random actions."""


def _make(point_cloud: bool, stage: int):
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


def _rate(envs, steps: int, seed: int) -> float:
    """Env steps/s of a vector env over ``steps`` env steps of seeded random actions."""
    envs.reset(seed=seed)
    envs.action_space.seed(seed)
    n_vec = max(1, steps // envs.num_envs)
    actions = [envs.action_space.sample() for _ in range(n_vec)]
    envs.step(actions[0])  # workers / threads warm
    t0 = time.perf_counter()
    for a in actions:
        envs.step(a)
    rate = n_vec * envs.num_envs / (time.perf_counter() - t0)
    envs.close()
    return rate


def vector_env_rate(point_cloud: bool, stage: int, num_envs: int, steps: int, seed: int) -> float:
    fns = [functools.partial(_make, point_cloud, stage)] * num_envs
    return _rate(gym.vector.AsyncVectorEnv(fns, context="spawn"), steps, seed)


def native_env_rate(point_cloud: bool, stage: int, num_envs: int, steps: int, seed: int) -> float:
    envs = gym.make_vec(
        "SeqGrasp-v0",
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        point_cloud=point_cloud,
        stage=stage,
    )
    return _rate(envs, steps, seed)


def main(argv: list[str] | None = None) -> None:
    cfg = tyro.cli(Config, args=argv)
    print(
        f"{'cloud':<6}{'stage':>6}{'kind':>8}{'envs':>6}{'env steps/s':>13}{'x one env':>11}"
        f"{'x async N':>11}"
    )
    for cloud in (False, True):
        for stage in cfg.stages:
            tag = f"{'on' if cloud else 'off':<6}{stage:>6}"
            one = single_env_rate(cloud, stage, cfg.steps, cfg.seed)
            print(f"{tag}{'single':>8}{1:>6}{one:>13.0f}{1.0:>11.2f}", flush=True)
            asyncs = {}
            for n in cfg.async_envs:
                asyncs[n] = vector_env_rate(cloud, stage, n, cfg.steps, cfg.seed)
                print(
                    f"{tag}{'async':>8}{n:>6}{asyncs[n]:>13.0f}{asyncs[n] / one:>11.2f}", flush=True
                )
            for n in cfg.native_envs:
                rate = native_env_rate(cloud, stage, n, max(cfg.steps, 4 * n), cfg.seed)
                vs = f"{rate / asyncs[n]:>11.2f}" if n in asyncs else f"{'':>11}"
                print(f"{tag}{'native':>8}{n:>6}{rate:>13.0f}{rate / one:>11.2f}{vs}", flush=True)


if __name__ == "__main__":
    main()
