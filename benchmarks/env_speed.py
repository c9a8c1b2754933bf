"""Env step cost against the raw MuJoCo step cost of the same model, measured in one run.

For each setting (point cloud off / on) the script runs expert grasp episodes (so the timing
includes contact-rich phases) and, at every env step, also times ``frame_skip`` raw
``mujoco.mj_step`` calls from the very same state on a scratch ``MjData``. It prints env
steps/s, raw mj_step time and the ratio  env step / (frame_skip x raw mj_step).

    python benchmarks/env_speed.py [--episodes 4] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np

import seqgrasp_env  # noqa: F401
from seqgrasp_env.controller import OSCConfig
from seqgrasp_env.expert import plan_for_env, scripted_actions


def measure(point_cloud: bool, episodes: int, seed: int, update_every: int = 1) -> dict:
    env = gym.make("SeqGrasp-v0", point_cloud=point_cloud,
                   osc_config=OSCConfig(update_every=update_every)).unwrapped
    m = env.physics.model
    scratch = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.zeros(mujoco.mj_stateSize(m, spec))
    env_time = raw_time = 0.0
    steps = 0
    for ep in range(episodes):
        env.reset(seed=seed + ep, options={"opposition": "f1"})
        plan, start = plan_for_env(env)
        for a in scripted_actions(plan, start):
            d = env.physics.data
            mujoco.mj_getState(m, d, state, spec)
            mujoco.mj_setState(m, scratch, state, spec)
            t0 = time.perf_counter()
            for _ in range(env.frame_skip):
                mujoco.mj_step(m, scratch)
            raw_time += time.perf_counter() - t0
            t0 = time.perf_counter()
            env.step(a.astype(np.float32))
            env_time += time.perf_counter() - t0
            steps += 1
    raw_step = raw_time / (steps * env.frame_skip)
    env_step = env_time / steps
    return {"point_cloud": point_cloud, "update_every": update_every, "steps": steps, "env_steps_per_s": 1.0 / env_step,
            "env_step_ms": env_step * 1e3, "raw_mj_step_us": raw_step * 1e6,
            "ratio": env_step / (env.frame_skip * raw_step)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--update-every", type=int, nargs="+", default=[1, 5, 25],
                        help="OSC evaluations every N physics steps (1 = simulation rate)")
    args = parser.parse_args()
    print(f"{'point cloud':<12}{'OSC every':>10}{'steps':>7}{'env steps/s':>13}{'env step ms':>13}"
          f"{'raw mj_step us':>16}{'ratio':>8}   target")
    for k in args.update_every:
        for pc, target in ((False, 1.3), (True, 1.6)):
            r = measure(pc, args.episodes, args.seed, k)
            print(f"{'on' if pc else 'off':<12}{k:>10}{r['steps']:>7}{r['env_steps_per_s']:>13.1f}"
                  f"{r['env_step_ms']:>13.3f}{r['raw_mj_step_us']:>16.1f}{r['ratio']:>8.3f}"
                  f"   <= {target}")


if __name__ == "__main__":
    main()
