"""Env step cost against its two floors, measured in one run from the very same states.

At every env step of the measured episodes the script also replays, on a scratch ``MjData``
set to the state the step started from:

* the *physics floor*: ``frame_skip`` raw ``mujoco.mj_step`` calls of the same model (with the
  in-model OSC plugin this includes the controller, which is part of MuJoCo's step), and
* the *cloud floor*: the physics floor plus the raw ``mujoco.mj_multiRay`` calls that cast the
  very rays of the step's point cloud (same cameras, same pixels) on the stepped state.

It prints env steps/s, step ms, both floors and the ratios env / physics floor (cloud off)
and env / cloud floor (cloud on), per controller (``motor``: the Python OSC at every physics
step, the old default; ``osc_plugin``: the OSC inside MuJoCo's step), stage (1-3) and policy
(``expert``: Algorithm 1's scripted grasps, contact-rich; ``random``: uniform actions). The
env is stepped unwrapped (``gym.make(...).unwrapped``), as a vector env's workers step it;
Gymnasium's wrappers add a few microseconds. Goals: both ratios <= 1.3.

    python -m benchmarks.speed.env_speed                     # both controllers, stages 1-3, ~2 min
    python -m benchmarks.speed.env_speed --controllers osc_plugin --episodes 3
"""

from __future__ import annotations

# isort: off
# First, before mujoco: importing seqgrasp_env picks the offscreen GL (EGL or OSMesa without a
# display), which MuJoCo reads once, when it is imported; it also registers the envs.
import seqgrasp_env  # noqa: F401

# isort: on
import dataclasses
import time
from typing import Literal

import gymnasium as gym
import mujoco
import numpy as np
import tyro

from seqgrasp_env.expert import plan_for_env, scripted_actions
from seqgrasp_env.models.scene import SceneConfig

Controller = Literal["motor", "osc_plugin"]
Policy = Literal["expert", "random"]


@dataclasses.dataclass(frozen=True)
class Config:
    """Env step cost against its physics and cloud floors."""

    controllers: tuple[Controller, ...] = ("motor", "osc_plugin")
    """Arm actuations to measure."""
    stages: tuple[int, ...] = (1, 2, 3)
    """Task stages to measure."""
    policies: tuple[Policy, ...] = ("expert", "random")
    """Action sources: the scripted expert or uniform random actions."""
    episodes: int = 2
    """Episodes per row."""
    seed: int = 0
    """Seed of the first episode's reset (and of the random actions)."""


@dataclasses.dataclass
class Timing:
    steps: int = 0
    env_s: float = 0.0
    physics_s: float = 0.0
    rays_s: float = 0.0
    n_rays: int = 0

    def row(self) -> dict:
        n = max(self.steps, 1)
        env, phys, rays = self.env_s / n, self.physics_s / n, self.rays_s / n
        return {
            "steps": self.steps,
            "steps_per_s": 1.0 / env,
            "env_ms": 1e3 * env,
            "physics_ms": 1e3 * phys,
            "cloud_floor_ms": 1e3 * (phys + rays),
            "rays_per_step": self.n_rays / n,
        }


def cloud_rays(base) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The (camera position, directions, geom group) of every camera for the current state:
    the rays the env's point cloud casts (same region-of-interest pixels)."""
    p = base.physics
    centres, radii = base.task.cloud_targets()
    return [(*cam.rays(p.data, centres, radii), cam.geomgroup) for cam in base.sensor.cameras]


def time_rays(m, d, rays, buffers) -> tuple[float, int]:
    total, count = 0.0, 0
    for pos, dirs, group in rays:
        n = dirs.shape[0]
        if n == 0:
            continue
        if buffers[0].size < n:
            buffers[0], buffers[1] = np.empty(n, np.int32), np.empty(n)
        flat = dirs.reshape(-1)
        t0 = time.perf_counter()
        mujoco.mj_multiRay(
            m, d, pos, flat, group, 1, -1, buffers[0][:n], buffers[1][:n], None, n, 3.0
        )
        total += time.perf_counter() - t0
        count += n
    return total, count


def episode_actions(env, policy: str, rng: np.random.Generator, length: int) -> list[np.ndarray]:
    if policy == "expert":
        plan, start = plan_for_env(env)
        return [a.astype(np.float32) for a in scripted_actions(plan, start)]
    space = env.action_space
    return [rng.uniform(space.low, space.high).astype(np.float32) for _ in range(length)]


def measure(
    controller: str, stage: int, policy: str, point_cloud: bool, episodes: int, seed: int
) -> dict:
    env = gym.make(
        "SeqGrasp-v0", point_cloud=point_cloud, scene_config=SceneConfig(arm_actuation=controller)
    ).unwrapped
    m = env.physics.model
    scratch = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.zeros(mujoco.mj_stateSize(m, spec))
    rng = np.random.default_rng(seed)
    buffers = [np.empty(0, np.int32), np.empty(0)]
    t = Timing()
    oses = ["f1", "f2", "f3", "f4"]
    for ep in range(episodes):
        env.reset(seed=seed + ep, options={"stage": stage, "opposition": oses[ep % 4]})
        for a in episode_actions(env, policy, rng, 110):
            d = env.physics.data
            mujoco.mj_getState(m, d, state, spec)
            t0 = time.perf_counter()
            env.step(a)
            t.env_s += time.perf_counter() - t0
            mujoco.mj_setState(m, scratch, state, spec)
            scratch.ctrl[:] = d.ctrl  # the step's targets (plugin) / last torques (motor)
            t0 = time.perf_counter()
            mujoco.mj_step(m, scratch, env.frame_skip)
            t.physics_s += time.perf_counter() - t0
            if point_cloud:  # the same rays, cast on the stepped state
                dt, n = time_rays(m, d, cloud_rays(env), buffers)
                t.rays_s += dt
                t.n_rays += n
            t.steps += 1
    env.close()
    return t.row()


def format_row(controller: str, stage: int, policy: str, cloud: bool, r: dict) -> str:
    """One table line: the timings of :func:`measure` and the ratio to the floor that applies."""
    floor = r["cloud_floor_ms"] if cloud else r["physics_ms"]
    return (
        f"{controller:<11}{stage:>6}{policy:>8}{'on' if cloud else 'off':>6}"
        f"{r['steps']:>7}{r['steps_per_s']:>9.0f}{r['env_ms']:>8.3f}"
        f"{r['physics_ms']:>9.3f}{r['cloud_floor_ms'] if cloud else float('nan'):>12.3f}"
        f"{r['rays_per_step']:>7.0f}{r['env_ms'] / floor:>7.2f}  <= 1.3"
    )


def main(argv: list[str] | None = None) -> None:
    cfg = tyro.cli(Config, args=argv)
    head = (
        f"{'controller':<11}{'stage':>6}{'policy':>8}{'cloud':>6}{'steps':>7}{'steps/s':>9}"
        f"{'env ms':>8}{'phys ms':>9}{'cloud fl ms':>12}{'rays':>7}{'ratio':>7}  goal"
    )
    print(head)
    for controller in cfg.controllers:
        for stage in cfg.stages:
            for policy in cfg.policies:
                for cloud in (False, True):
                    r = measure(controller, stage, policy, cloud, cfg.episodes, cfg.seed)
                    print(format_row(controller, stage, policy, cloud, r), flush=True)


if __name__ == "__main__":
    main()
