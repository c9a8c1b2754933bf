"""One soak episode and the worker process that runs them (one env per worker)."""

from __future__ import annotations

import os
import queue
import resource
import signal
import sys
import time
import traceback

import gymnasium as gym
import numpy as np

import seqgrasp_env  # noqa: F401  (registers SeqGrasp-v0)
from benchmarks.studies.soak.plan import FAR_SCALE, WALK_SIGMA_FRAC, episode_plan
from benchmarks.studies.soak.state import now


def peak_rss_mb() -> float:
    """Peak resident set size of this process (MB = 2**20 bytes), from ``getrusage``."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (2**20 if sys.platform == "darwin" else 2**10)


def rss_mb() -> float:
    """Resident set size of this process (MB = 2**20 bytes), from /proc/self/statm."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:  # not Linux: peak RSS is the best there is
        return peak_rss_mb()


def empty_record(i: int, cfg: dict, status: str = "ok", tb: str | None = None) -> dict:
    """The record of episode ``i`` before (or without) any step."""
    stage, os_, kind, _ = episode_plan(i, cfg)
    return {
        "i": i,
        "stage": stage,
        "os": os_,
        "kind": kind,
        "object": None,
        "status": status,
        "steps": 0,
        "nonfinite_obs": 0,
        "nonfinite_reward": 0,
        "nonfinite_info": 0,
        "unstable": False,
        "out_of_space": 0,
        "clipped": 0,
        "clipped_steps": 0,
        "ncon_sum": 0,
        "ncon_max": 0,
        "target_held_steps": 0,
        "success": False,
        "seconds": 0.0,
        "tb": tb,
    }


def _is_refused_reset(exc: BaseException) -> bool:
    """The bank's "no compatible start state" refusal (seqgrasp_env.bank.InitStateBank.sample)."""
    msg = str(exc)
    return isinstance(exc, ValueError) and "init-state bank" in msg and "has no stage-" in msg


def _nonfinite_obs(obs) -> bool:
    if isinstance(obs, dict):
        return any(not np.all(np.isfinite(np.asarray(v, dtype=np.float64))) for v in obs.values())
    return not np.all(np.isfinite(np.asarray(obs, dtype=np.float64)))


def _nonfinite_info(info: dict) -> bool:
    for v in info.values():
        if isinstance(v, (float, np.floating)) and not np.isfinite(v):
            return True
        if isinstance(v, np.ndarray) and v.dtype.kind == "f" and not np.all(np.isfinite(v)):
            return True
    return False


def _count_observation(rec: dict, obs, info: dict, space) -> None:
    rec["nonfinite_obs"] += _nonfinite_obs(obs)
    rec["nonfinite_info"] += _nonfinite_info(info)
    rec["out_of_space"] += not space.contains(obs)


def _count_step(rec: dict, reward, info: dict, ncon: int) -> None:
    rec["steps"] += 1
    rec["nonfinite_reward"] += not np.isfinite(reward)
    c = int(info.get("action_clipped", 0))
    rec["clipped"] += c
    rec["clipped_steps"] += c > 0
    rec["ncon_sum"] += ncon
    rec["ncon_max"] = max(rec["ncon_max"], ncon)
    rec["target_held_steps"] += bool(info.get("target_held", False))
    rec["success"] = rec["success"] or bool(info.get("is_success", False))


def actions(env, kind: str, seed: int):
    """The endless action stream of one episode (float64), drawn after its reset: ``uniform``
    in the box, ``far`` uniform in ``FAR_SCALE`` x the box, or ``walk`` from the start action."""
    low = env.action_space.low.astype(np.float64)
    high = env.action_space.high.astype(np.float64)
    centre, half = (low + high) / 2, (high - low) / 2
    rng = np.random.default_rng([seed, 0x50A4])  # own stream: the env's np_random stays the env's
    walk = np.clip(np.asarray(env.unwrapped.task.ep.start_action, dtype=np.float64), low, high)
    sigma = WALK_SIGMA_FRAC * (high - low)
    while True:
        if kind == "uniform":
            yield rng.uniform(low, high)
        elif kind == "far":
            yield centre + FAR_SCALE * half * rng.uniform(-1.0, 1.0, size=low.shape)
        else:
            walk = np.clip(walk + rng.normal(0.0, sigma), low, high)
            yield walk


def _reset(env, rec: dict, seed: int, options: dict):
    """``(obs, info)`` of the episode's reset, or ``None`` with the failure in ``rec``."""
    try:
        return env.reset(seed=seed, options=options)
    except ValueError as e:
        if _is_refused_reset(e):
            rec["status"] = "refused"
            rec["tb"] = f"{type(e).__name__}: {e}"
        else:
            rec["status"], rec["tb"] = "reset_failure", traceback.format_exc()
    except Exception:  # noqa: BLE001  (any other exception is what the soak counts)
        rec["status"], rec["tb"] = "reset_failure", traceback.format_exc()
    return None


def run_episode(env, i: int, cfg: dict) -> dict:
    """One soak episode; never raises (the outcome is in the record)."""
    stage, os_, kind, seed = episode_plan(i, cfg)
    rec = empty_record(i, cfg)
    t0 = time.perf_counter()
    space = env.observation_space
    reset = _reset(env, rec, seed, {"stage": stage, "opposition": os_})
    if reset is None:
        rec["seconds"] = time.perf_counter() - t0
        return rec
    obs, info = reset
    rec["object"] = info.get("object")
    _count_observation(rec, obs, info, space)
    for a in actions(env, kind, seed):
        try:
            obs, reward, terminated, truncated, info = env.step(a.astype(np.float32))
        except Exception:  # noqa: BLE001  (counted as a crash)
            rec["status"], rec["tb"] = "step_crash", traceback.format_exc()
            break
        _count_observation(rec, obs, info, space)
        _count_step(rec, reward, info, int(env.unwrapped.data.ncon))
        if terminated or truncated:
            rec["unstable"] = bool(info.get("sim_unstable", False))
            break
    rec["seconds"] = time.perf_counter() - t0
    return rec


def _make_env(label: str, result_q):
    """The worker's env and its description, or ``None`` after reporting the failure."""
    try:
        env = gym.make("SeqGrasp-v0")
        info = {
            "max_episode_steps": env.spec.max_episode_steps,
            "point_cloud": bool(env.unwrapped.use_point_cloud),
            "n_points": int(env.observation_space["point_cloud"].shape[0]),
        }
    except Exception:  # noqa: BLE001  (reported to the parent)
        result_q.put(("fatal", label, traceback.format_exc()))
        return None
    return env, info


def _memory(label: str, n: int, tag: str) -> tuple:
    """A memory-reading message after ``n`` episodes of this worker."""
    reading = {
        "worker": label,
        "pid": os.getpid(),
        "worker_episodes": n,
        "tag": tag,
        "rss_mb": round(rss_mb(), 2),
        "peak_rss_mb": round(peak_rss_mb(), 2),
        "time": now(),
    }
    return ("mem", label, reading)


def _next_chunk(task_q, parent_pid: int) -> tuple[bool, list[int] | None]:
    """(parent alive, the next chunk or ``None`` / ``"stop"`` for the end)."""
    while True:
        try:
            return True, task_q.get(timeout=5.0)
        except queue.Empty:
            if os.getppid() != parent_pid:
                return False, None


def worker_main(label: str, task_q, result_q, cfg: dict, parent_pid: int) -> None:
    """Worker process: one env; asks for chunks of episode indices until it gets None."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the run cleanly
    made = _make_env(label, result_q)
    if made is None:
        return
    env, info = made
    n, warm_done = 0, False
    result_q.put(("hello", label, {"pid": os.getpid(), **info}))
    result_q.put(_memory(label, n, "after_make"))
    while True:
        result_q.put(("ready", label, None))
        alive, chunk = _next_chunk(task_q, parent_pid)
        if not alive:  # the parent is gone: stop
            return
        if chunk is None or chunk == "stop":
            break
        for i in chunk:
            result_q.put(("ep", label, run_episode(env, i, cfg)))
            n += 1
            if not warm_done and n >= cfg["warmup"]:
                warm_done = True
                result_q.put(_memory(label, n, "warmup"))
            elif n % cfg["mem_every"] == 0:
                result_q.put(_memory(label, n, "periodic"))
    result_q.put(_memory(label, n, "final"))
    env.close()
    result_q.put(("bye", label, None))
