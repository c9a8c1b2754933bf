"""Soak test of SeqGrasp-v0: many episodes of random and far-out-of-range actions on all cores.

The anchors are dm_control's suite tests (random actions for many steps: observations and
rewards stay finite, the physics stays stable) and Gymnasium's env checker (observations stay
inside the declared space). Every episode ``i`` is fixed by its index:

* seed ``--seed-base + i`` (default base 2_000_000, outside the evaluation seeds 100000-130000)
  for ``reset`` and for the action stream;
* ``(stage, OS) = pairs[i % P]``: stage 1 x f1..f4 and every stage-2/3 pair for which the
  bundled init-state bank holds a compatible start state (``reset(options={"stage": s,
  "opposition": os})``; the object is random). A reset refused with ``ValueError`` because the
  bank has no compatible start state counts as "reset refused (no start state)", not a crash;
* the action kind ``KINDS[(i // P) % 3]`` (so every pair meets every kind):
  ``uniform`` (uniform in the action box), ``far`` (uniform in 10x the box around its centre:
  the env clips and counts ``info["action_clipped"]``), ``walk`` (a Gaussian random walk from
  the episode's start action ``task.ep.start_action``, 2 % of the box width per step, kept in
  the box: the hand stays near the objects, so contact-rich states occur).

Each worker process (multiprocessing spawn) runs one ``gym.make("SeqGrasp-v0")`` (point cloud on,
the registered 150-step horizon) and counts crashes (any exception other than the refused
reset; the first tracebacks are kept), non-finite observations (any key), rewards and info
values, ``info["sim_unstable"]`` truncations, reset failures, observations outside the
observation space (reported only, like Gymnasium's checker), episodes, steps and steps/s, and
its resident memory (``/proc/self/statm``) after ``make``, after ``--warmup`` episodes, every
``--mem-every`` episodes and at the end.

Partial results are written atomically to ``--out`` (``summary.json``, ``memory.csv``) while it
runs; ``--resume`` continues from them (the episodes not yet done, by index; a new "segment"
with fresh workers). The exit status is 0 when the run is complete and clean, 1 on any crash,
any non-finite value or RSS growth of a worker beyond the bound (``--rss-max-mb`` or
``--rss-max-frac``, from its first reading after warm-up to its last), 2 when it was stopped
(SIGINT/SIGTERM) before the end with nothing wrong so far.

    python benchmarks/soak.py                          # 10,000 episodes, all cores
    python benchmarks/soak.py --episodes 120 --workers 2 --out runs/soak_sample
    python benchmarks/soak.py --resume                 # continue runs/soak/
    python benchmarks/soak.py --table                  # markdown tables of runs/soak/summary.json
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import io
import json
import multiprocessing as mp
import os
import queue
import signal
import sys
import time
import traceback
from pathlib import Path

SUMMARY = "summary.json"
MEMORY_CSV = "memory.csv"
STATE_VERSION = 1
KINDS = ("uniform", "far", "walk")
OS_NAMES = ("f1", "f2", "f3", "f4")
FAR_SCALE = 10.0
WALK_SIGMA_FRAC = 0.02
#: Flagged-episode lists (unstable, non-finite, ...) keep at most this many indices each.
FLAG_CAP = 500
#: A dead worker is replaced at most this many times per segment.
MAX_RESPAWNS = 8

COUNTERS = (
    "episodes",
    "steps",
    "crashes",
    "reset_failures",
    "step_crashes",
    "worker_deaths",
    "reset_refused",
    "nonfinite_obs_steps",
    "nonfinite_reward_steps",
    "nonfinite_info_steps",
    "nonfinite_episodes",
    "sim_unstable",
    "out_of_space_steps",
    "out_of_space_episodes",
    "clipped_entries",
    "clipped_steps",
    "ncon_sum",
    "ncon_max",
    "target_held_steps",
    "success_episodes",
    "episode_seconds",
)


# ---------------------------------------------------------------------------- helpers
def _now() -> str:
    return _dt.datetime.now().astimezone().isoformat(timespec="seconds")


def rss_mb() -> float:
    """Resident set size of this process (MB = 2**20 bytes), from /proc/self/statm."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:  # not Linux: peak RSS is the best there is
        import resource

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / (2**20 if sys.platform == "darwin" else 2**10)


def peak_rss_mb() -> float:
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (2**20 if sys.platform == "darwin" else 2**10)


def new_counts() -> dict:
    return dict.fromkeys(COUNTERS, 0)


def add_counts(acc: dict, rec: dict) -> None:
    """Fold one episode record into a counter dict."""
    st = rec["status"]
    acc["episodes"] += 1
    acc["steps"] += rec["steps"]
    acc["crashes"] += st in ("reset_failure", "step_crash", "worker_died")
    acc["reset_failures"] += st == "reset_failure"
    acc["step_crashes"] += st == "step_crash"
    acc["worker_deaths"] += st == "worker_died"
    acc["reset_refused"] += st == "refused"
    acc["nonfinite_obs_steps"] += rec["nonfinite_obs"]
    acc["nonfinite_reward_steps"] += rec["nonfinite_reward"]
    acc["nonfinite_info_steps"] += rec["nonfinite_info"]
    acc["nonfinite_episodes"] += bool(
        rec["nonfinite_obs"] or rec["nonfinite_reward"] or rec["nonfinite_info"]
    )
    acc["sim_unstable"] += bool(rec["unstable"])
    acc["out_of_space_steps"] += rec["out_of_space"]
    acc["out_of_space_episodes"] += bool(rec["out_of_space"])
    acc["clipped_entries"] += rec["clipped"]
    acc["clipped_steps"] += rec["clipped_steps"]
    acc["ncon_sum"] += rec["ncon_sum"]
    acc["ncon_max"] = max(acc["ncon_max"], rec["ncon_max"])
    acc["target_held_steps"] += rec["target_held_steps"]
    acc["success_episodes"] += bool(rec["success"])
    acc["episode_seconds"] += rec["seconds"]


def to_ranges(indices) -> list[list[int]]:
    """Sorted integers as [[first, last], ...] runs (compact JSON for 10,000 indices)."""
    out: list[list[int]] = []
    for i in sorted(indices):
        if out and i == out[-1][1] + 1:
            out[-1][1] = i
        else:
            out.append([i, i])
    return out


def from_ranges(ranges) -> set[int]:
    return {i for a, b in ranges for i in range(a, b + 1)}


def valid_pairs(bank_path: str | None = None) -> tuple[list[list], list[list]]:
    """(stage, OS) pairs the bank can start (stage 1: all four OS) and the ones it cannot."""
    from seqgrasp_env.bank import InitStateBank
    from seqgrasp_env.state import starts_for_os

    bank = InitStateBank.load(bank_path)
    ok, missing = [], []
    for stage in (1, 2, 3):
        for os_ in OS_NAMES:
            if stage == 1 or starts_for_os(bank.for_stage(stage), os_):
                ok.append([stage, os_])
            else:
                missing.append([stage, os_])
    return ok, missing


def episode_plan(i: int, cfg: dict) -> tuple[int, str, str, int]:
    pairs = cfg["pairs"]
    stage, os_ = pairs[i % len(pairs)]
    kind = KINDS[(i // len(pairs)) % len(KINDS)]
    return stage, os_, kind, cfg["seed_base"] + i


# ---------------------------------------------------------------------------- worker
def _is_refused_reset(exc: BaseException) -> bool:
    """The bank's "no compatible start state" refusal (seqgrasp_env.bank.InitStateBank.sample)."""
    msg = str(exc)
    return isinstance(exc, ValueError) and "init-state bank" in msg and "has no stage-" in msg


def _nonfinite_obs(obs) -> bool:
    import numpy as np

    if isinstance(obs, dict):
        return any(not np.all(np.isfinite(np.asarray(v, dtype=np.float64))) for v in obs.values())
    return not np.all(np.isfinite(np.asarray(obs, dtype=np.float64)))


def _nonfinite_info(info: dict) -> bool:
    import numpy as np

    for v in info.values():
        if isinstance(v, (float, np.floating)) and not np.isfinite(v):
            return True
        if isinstance(v, np.ndarray) and v.dtype.kind == "f" and not np.all(np.isfinite(v)):
            return True
    return False


def run_episode(env, i: int, cfg: dict) -> dict:
    """One soak episode; never raises (the outcome is in the record)."""
    import numpy as np

    stage, os_, kind, seed = episode_plan(i, cfg)
    rec = {
        "i": i,
        "stage": stage,
        "os": os_,
        "kind": kind,
        "object": None,
        "status": "ok",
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
        "tb": None,
    }
    t0 = time.perf_counter()
    space = env.observation_space
    u = env.unwrapped
    try:
        obs, info = env.reset(seed=seed, options={"stage": stage, "opposition": os_})
    except ValueError as e:
        if _is_refused_reset(e):
            rec["status"] = "refused"
            rec["tb"] = f"{type(e).__name__}: {e}"
        else:
            rec["status"], rec["tb"] = "reset_failure", traceback.format_exc()
        rec["seconds"] = time.perf_counter() - t0
        return rec
    except Exception:  # noqa: BLE001  (any other exception is what the soak counts)
        rec["status"], rec["tb"] = "reset_failure", traceback.format_exc()
        rec["seconds"] = time.perf_counter() - t0
        return rec
    rec["object"] = info.get("object")
    rec["nonfinite_obs"] += _nonfinite_obs(obs)
    rec["nonfinite_info"] += _nonfinite_info(info)
    rec["out_of_space"] += not space.contains(obs)

    low = env.action_space.low.astype(np.float64)
    high = env.action_space.high.astype(np.float64)
    centre, half = (low + high) / 2, (high - low) / 2
    rng = np.random.default_rng([seed, 0x50A4])  # own stream: the env's np_random stays the env's
    walk = np.clip(np.asarray(u.task.ep.start_action, dtype=np.float64), low, high)
    sigma = WALK_SIGMA_FRAC * (high - low)
    while True:
        if kind == "uniform":
            a = rng.uniform(low, high)
        elif kind == "far":
            a = centre + FAR_SCALE * half * rng.uniform(-1.0, 1.0, size=low.shape)
        else:
            walk = np.clip(walk + rng.normal(0.0, sigma), low, high)
            a = walk
        try:
            obs, reward, terminated, truncated, info = env.step(a.astype(np.float32))
        except Exception:  # noqa: BLE001  (counted as a crash)
            rec["status"], rec["tb"] = "step_crash", traceback.format_exc()
            break
        rec["steps"] += 1
        rec["nonfinite_obs"] += _nonfinite_obs(obs)
        rec["nonfinite_reward"] += not np.isfinite(reward)
        rec["nonfinite_info"] += _nonfinite_info(info)
        rec["out_of_space"] += not space.contains(obs)
        c = int(info.get("action_clipped", 0))
        rec["clipped"] += c
        rec["clipped_steps"] += c > 0
        ncon = int(u.data.ncon)
        rec["ncon_sum"] += ncon
        rec["ncon_max"] = max(rec["ncon_max"], ncon)
        rec["target_held_steps"] += bool(info.get("target_held", False))
        rec["success"] = rec["success"] or bool(info.get("is_success", False))
        if terminated or truncated:
            rec["unstable"] = bool(info.get("sim_unstable", False))
            break
    rec["seconds"] = time.perf_counter() - t0
    return rec


def worker_main(label: str, task_q, result_q, cfg: dict, parent_pid: int) -> None:
    """Worker process: one env; asks for chunks of episode indices until it gets None."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the run cleanly
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import gymnasium as gym

        import seqgrasp_env  # noqa: F401

        env = gym.make("SeqGrasp-v0")
        info = {
            "max_episode_steps": env.spec.max_episode_steps,
            "point_cloud": bool(env.unwrapped.use_point_cloud),
            "n_points": int(env.observation_space["point_cloud"].shape[0]),
        }
    except Exception:  # noqa: BLE001  (reported to the parent)
        result_q.put(("fatal", label, traceback.format_exc()))
        return
    n = 0
    warm_done = False

    def mem(tag: str) -> None:
        result_q.put(
            (
                "mem",
                label,
                {
                    "worker": label,
                    "pid": os.getpid(),
                    "worker_episodes": n,
                    "tag": tag,
                    "rss_mb": round(rss_mb(), 2),
                    "peak_rss_mb": round(peak_rss_mb(), 2),
                    "time": _now(),
                },
            )
        )

    result_q.put(("hello", label, {"pid": os.getpid(), **info}))
    mem("after_make")
    while True:
        result_q.put(("ready", label, None))
        chunk = None
        while chunk is None:
            try:
                chunk = task_q.get(timeout=5.0)
                break
            except queue.Empty:
                if os.getppid() != parent_pid:  # the parent is gone: stop
                    return
        if chunk is None or chunk == "stop":
            break
        for i in chunk:
            rec = run_episode(env, i, cfg)
            n += 1
            result_q.put(("ep", label, rec))
            if not warm_done and n >= cfg["warmup"]:
                warm_done = True
                mem("warmup")
            elif n % cfg["mem_every"] == 0:
                mem("periodic")
    mem("final")
    env.close()
    result_q.put(("bye", label, None))


# ---------------------------------------------------------------------------- state
def new_state(args, pairs, missing) -> dict:
    return {
        "version": STATE_VERSION,
        "config": {
            "episodes": args.episodes,
            "seed_base": args.seed_base,
            "pairs": pairs,
            "pairs_without_start_state": missing,
            "kinds": list(KINDS),
            "far_scale": FAR_SCALE,
            "walk_sigma_frac": WALK_SIGMA_FRAC,
            "warmup": args.warmup,
            "mem_every": args.mem_every,
            "rss_max_mb": args.rss_max_mb,
            "rss_max_frac": args.rss_max_frac,
            "env": "gym.make('SeqGrasp-v0') (point cloud on)",
        },
        "started": _now(),
        "updated": _now(),
        "complete": False,
        "done": [],
        "totals": new_counts(),
        "by_pair": {},
        "by_kind": {},
        "workers": {},
        "segments": [],
        "tracebacks": [],
        "flagged": {},
        "memory": [],
        "verdict": {},
    }


def flag(state: dict, key: str, i: int) -> None:
    lst = state["flagged"].setdefault(key, [])
    if len(lst) < FLAG_CAP:
        lst.append(i)


def memory_verdict(state: dict) -> tuple[list[str], dict]:
    """Per worker: first reading after warm-up and last reading, and whether growth is in bounds."""
    cfg = state["config"]
    by_worker: dict[str, list[dict]] = {}
    for r in state["memory"]:
        by_worker.setdefault(r["worker"], []).append(r)
    reasons, table = [], {}
    for w, rows in by_worker.items():
        rows = sorted(rows, key=lambda r: r["worker_episodes"])
        warm = [r for r in rows if r["worker_episodes"] >= cfg["warmup"]]
        row = {
            "first_mb": rows[0]["rss_mb"],
            "last_mb": rows[-1]["rss_mb"],
            "last_episodes": rows[-1]["worker_episodes"],
            "readings": len(rows),
        }
        if warm:
            base, last = warm[0], rows[-1]
            growth = last["rss_mb"] - base["rss_mb"]
            frac = growth / base["rss_mb"] if base["rss_mb"] else 0.0
            row.update(
                warm_mb=base["rss_mb"],
                warm_episodes=base["worker_episodes"],
                growth_mb=round(growth, 2),
                growth_frac=round(frac, 4),
                ok=bool(growth <= cfg["rss_max_mb"] and frac <= cfg["rss_max_frac"]),
            )
            if not row["ok"]:
                reasons.append(
                    f"worker {w}: RSS {base['rss_mb']:.1f} -> {last['rss_mb']:.1f} MB "
                    f"(+{growth:.1f} MB, {100 * frac:+.1f} %) from episode "
                    f"{base['worker_episodes']} to {last['worker_episodes']}"
                )
        else:
            row.update(warm_mb=None, growth_mb=None, growth_frac=None, ok=None)
        table[w] = row
    return reasons, table


def verdict(state: dict) -> dict:
    t = state["totals"]
    reasons = []
    if t["crashes"]:
        reasons.append(
            f"{t['crashes']} crashes ({t['reset_failures']} in reset, "
            f"{t['step_crashes']} in step, {t['worker_deaths']} worker deaths)"
        )
    for k in ("nonfinite_obs_steps", "nonfinite_reward_steps", "nonfinite_info_steps"):
        if t[k]:
            reasons.append(f"{t[k]} {k.replace('_', ' ')}")
    mem_reasons, mem_table = memory_verdict(state)
    reasons += mem_reasons
    return {"ok": not reasons, "reasons": reasons, "memory": mem_table}


def save(state: dict, out: Path) -> None:
    from seqgrasp_env.npzio import atomic_write_bytes

    state["updated"] = _now()
    state["verdict"] = verdict(state)
    atomic_write_bytes(out / SUMMARY, (json.dumps(state, indent=1) + "\n").encode())
    fields = [
        "segment",
        "worker",
        "pid",
        "tag",
        "worker_episodes",
        "total_episodes_done",
        "rss_mb",
        "peak_rss_mb",
        "time",
    ]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    for r in state["memory"]:
        w.writerow(r)
    atomic_write_bytes(out / MEMORY_CSV, buf.getvalue().encode())


# ---------------------------------------------------------------------------- parent
class Soak:
    def __init__(self, args, state: dict, out: Path):
        self.args, self.state, self.out = args, state, out
        self.cfg = {
            "pairs": state["config"]["pairs"],
            "seed_base": state["config"]["seed_base"],
            "warmup": args.warmup,
            "mem_every": args.mem_every,
        }
        self.done = from_ranges(state["done"])
        n = state["config"]["episodes"]
        remaining = [i for i in range(n) if i not in self.done]
        self.pending = [remaining[k : k + args.chunk] for k in range(0, len(remaining), args.chunk)]
        self.segment = len(state["segments"])
        self.ctx = mp.get_context("spawn")
        self.result_q = self.ctx.Queue()
        self.procs: dict[str, mp.Process] = {}
        self.task_qs: dict[str, object] = {}
        self.inflight: dict[str, list[int]] = {}
        self.finished: set[str] = set()
        self.respawns = 0
        self.stop = False
        self.seg_steps = self.seg_eps = 0
        self.t_start = time.perf_counter()
        self.last_save = time.perf_counter()
        self.next_progress = (len(self.done) // args.progress_every + 1) * args.progress_every

    # -- workers
    def spawn(self, label: str) -> None:
        q = self.ctx.Queue()
        p = self.ctx.Process(
            target=worker_main,
            name=f"soak-{label}",
            args=(label, q, self.result_q, self.cfg, os.getpid()),
            daemon=True,
        )
        p.start()
        self.procs[label], self.task_qs[label] = p, q
        self.inflight[label] = []
        self.state["workers"].setdefault(
            label, {**new_counts(), "pid": p.pid, "segment": self.segment}
        )

    def handle(self, kind: str, label: str, payload) -> None:
        st = self.state
        if kind == "hello":
            st["workers"][label].update(pid=payload["pid"])
            st["config"].setdefault("env_info", {k: v for k, v in payload.items() if k != "pid"})
        elif kind == "ready":
            if self.stop or not self.pending:
                self.task_qs[label].put(None)
                self.inflight[label] = []
            else:
                chunk = self.pending.pop(0)
                self.inflight[label] = list(chunk)
                self.task_qs[label].put(chunk)
        elif kind == "ep":
            self.record(label, payload)
        elif kind == "mem":
            st["memory"].append(
                {**payload, "segment": self.segment, "total_episodes_done": len(self.done)}
            )
        elif kind == "bye":
            self.finished.add(label)
        elif kind == "fatal":
            self.finished.add(label)
            st["tracebacks"].append({"i": None, "worker": label, "where": "make", "tb": payload})
            st["totals"]["crashes"] += 1
            st["workers"][label]["crashes"] += 1
            print(f"worker {label} could not make the env:\n{payload}", flush=True)
            self.stop = True

    def record(self, label: str, rec: dict) -> None:
        st = self.state
        i = rec["i"]
        if i in self.done:  # a re-queued episode that was already counted
            return
        if i in self.inflight.get(label, []):
            self.inflight[label].remove(i)
        self.done.add(i)
        self.seg_eps += 1
        self.seg_steps += rec["steps"]
        add_counts(st["totals"], rec)
        add_counts(st["by_pair"].setdefault(f"{rec['stage']}/{rec['os']}", new_counts()), rec)
        add_counts(st["by_kind"].setdefault(rec["kind"], new_counts()), rec)
        add_counts(st["workers"][label], rec)
        if rec["status"] in ("reset_failure", "step_crash", "worker_died"):
            flag(st, "crash", i)
            if len(st["tracebacks"]) < self.args.max_tracebacks:
                st["tracebacks"].append(
                    {
                        "i": i,
                        "worker": label,
                        "where": rec["status"],
                        "stage": rec["stage"],
                        "os": rec["os"],
                        "kind": rec["kind"],
                        "tb": rec["tb"],
                    }
                )
            print(f"CRASH episode {i} ({rec['status']}, worker {label}):\n{rec['tb']}", flush=True)
        if rec["status"] == "refused":
            flag(st, "reset_refused", i)
        if rec["unstable"]:
            flag(st, "sim_unstable", i)
        if rec["nonfinite_obs"] or rec["nonfinite_reward"] or rec["nonfinite_info"]:
            flag(st, "nonfinite", i)
        if rec["out_of_space"]:
            flag(st, "out_of_space", i)

    def check_dead(self) -> None:
        for label, p in list(self.procs.items()):
            if label in self.finished or p.is_alive():
                continue
            for _ in range(10_000):  # its last messages may still be in the queue
                if not self.drain(0.3) or label in self.finished:
                    break
            if label in self.finished:
                continue
            self.finished.add(label)
            left = [i for i in self.inflight.get(label, []) if i not in self.done]
            if left:  # the episode it was running killed it; the rest of its chunk goes back
                stage, os_, kind, _ = episode_plan(left[0], self.cfg)
                self.record(
                    label,
                    {
                        "i": left[0],
                        "stage": stage,
                        "os": os_,
                        "kind": kind,
                        "object": None,
                        "status": "worker_died",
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
                        "tb": f"worker process {label} (pid {p.pid}) died, exit code {p.exitcode}",
                    },
                )
                if left[1:]:
                    self.pending.insert(0, left[1:])
            if not self.stop and self.pending and self.respawns < MAX_RESPAWNS:
                self.respawns += 1
                self.spawn(f"{label}r{self.respawns}")

    def drain(self, timeout: float) -> bool:
        try:
            kind, label, payload = self.result_q.get(timeout=timeout)
        except queue.Empty:
            return False
        self.handle(kind, label, payload)
        return True

    def progress(self) -> None:
        n_total = self.state["config"]["episodes"]
        done = len(self.done)
        t = self.state["totals"]
        el = time.perf_counter() - self.t_start
        sps = self.seg_steps / el if el > 0 else 0.0
        eps = self.seg_eps / el if el > 0 else 0.0
        eta = (n_total - done) / eps if eps > 0 else float("nan")
        mem = {}
        for r in self.state["memory"]:
            if r.get("segment") == self.segment:
                mem[r["worker"]] = r["rss_mb"]
        mem_s = " ".join(f"{w}={v:.0f}MB" for w, v in sorted(mem.items()))
        print(
            f"[{done:>6}/{n_total}] {100 * done / n_total:5.1f}%  {sps:6.1f} steps/s "
            f"{eps:5.2f} ep/s  crashes={t['crashes']} nonfinite={t['nonfinite_episodes']} "
            f"unstable={t['sim_unstable']} refused={t['reset_refused']} "
            f"out_of_space={t['out_of_space_episodes']}  rss {mem_s}  "
            f"ETA {eta / 60:.1f} min",
            flush=True,
        )

    def run(self) -> None:
        n_total = self.state["config"]["episodes"]
        seg = {
            "segment": self.segment,
            "started": _now(),
            "workers": self.args.workers,
            "episodes_before": len(self.done),
            "command": " ".join(sys.argv),
        }
        self.state["segments"].append(seg)
        for w in range(self.args.workers):
            self.spawn(f"s{self.segment}w{w}")

        def on_signal(signum, frame):
            if not self.stop:
                print(f"signal {signum}: stopping after the running episodes", flush=True)
            self.stop = True

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            last_check = time.perf_counter()
            while len(self.finished) < len(self.procs):
                got = self.drain(1.0)
                now = time.perf_counter()
                if not got or now - last_check > 5.0:
                    self.check_dead()
                    last_check = now
                if len(self.done) >= self.next_progress:
                    self.progress()
                    self.next_progress = (
                        len(self.done) // self.args.progress_every + 1
                    ) * self.args.progress_every
                    self._save_segment(seg, now)
                elif now - self.last_save >= self.args.save_every:
                    self._save_segment(seg, now)
            while self.drain(0.1):  # messages after the last "bye"
                pass
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            for p in self.procs.values():
                p.join(timeout=10)
                if p.is_alive():
                    p.terminate()
            self.state["complete"] = len(self.done) >= n_total
            seg["ended"] = _now()
            self._save_segment(seg, time.perf_counter())
        if len(self.done) < self.next_progress - self.args.progress_every or self.stop:
            self.progress()  # the last line, unless the loop just printed it

    def _save_segment(self, seg: dict, now: float) -> None:
        wall = now - self.t_start
        seg.update(
            wall_s=round(wall, 1),
            episodes=self.seg_eps,
            steps=self.seg_steps,
            steps_per_s=round(self.seg_steps / wall, 1) if wall > 0 else None,
        )
        self.state["done"] = to_ranges(self.done)
        for w in self.state["workers"].values():
            if w["episode_seconds"] > 0:
                w["steps_per_s"] = round(w["steps"] / w["episode_seconds"], 1)
        save(self.state, self.out)
        self.last_save = now


# ---------------------------------------------------------------------------- report
def markdown(state: dict) -> str:
    t = state["totals"]
    cfg = state["config"]
    v = verdict(state)
    lines = []
    done = t["episodes"]
    lines.append(
        f"Episodes done: {done} of {cfg['episodes']} "
        f"({'complete' if state['complete'] else 'partial'}); seeds "
        f"{cfg['seed_base']}..{cfg['seed_base'] + cfg['episodes'] - 1}; "
        f"verdict: {'PASS' if v['ok'] else 'FAIL: ' + '; '.join(v['reasons'])}."
    )
    lines.append("")
    walls = sum(s.get("wall_s") or 0 for s in state["segments"])
    steps = sum(s.get("steps") or 0 for s in state["segments"])
    lines.append(
        "| segment | started | workers | episodes | steps | wall s | steps/s (all workers) |"
    )
    lines.append("|---|---|---|---|---|---|---|")
    for s in state["segments"]:
        lines.append(
            f"| {s['segment']} | {s['started']} | {s['workers']} | {s.get('episodes', 0)} "
            f"| {s.get('steps', 0)} | {s.get('wall_s', 0)} | {s.get('steps_per_s')} |"
        )
    if walls:
        lines.append(f"| all | | | {done} | {steps} | {walls:.1f} | {steps / walls:.1f} |")
    lines.append("")

    cols = [
        ("episodes", "episodes"),
        ("steps", "steps"),
        ("crashes", "crashes"),
        ("reset_failures", "reset failures"),
        ("reset_refused", "reset refused (no start state)"),
        ("nonfinite_episodes", "non-finite (episodes)"),
        ("nonfinite_obs_steps", "non-finite obs (steps)"),
        ("nonfinite_reward_steps", "non-finite reward (steps)"),
        ("sim_unstable", "sim_unstable truncations"),
        ("out_of_space_episodes", "obs outside space (episodes)"),
        ("clipped_steps", "steps with clipped action"),
        ("mean_ncon", "mean contacts"),
        ("target_held_steps", "steps target in hand"),
        ("success_episodes", "successes"),
    ]

    def row(name, c):
        vals = []
        for k, _ in cols:
            if k == "mean_ncon":
                vals.append(f"{c['ncon_sum'] / c['steps']:.1f}" if c["steps"] else "-")
            else:
                vals.append(str(c[k]))
        return f"| {name} | " + " | ".join(vals) + " |"

    header = "| | " + " | ".join(h for _, h in cols) + " |"
    sep = "|---" * (len(cols) + 1) + "|"
    lines += ["Totals, by action kind and by worker:", "", header, sep, row("**total**", t)]
    for k in KINDS:
        if k in state["by_kind"]:
            lines.append(row(f"kind {k}", state["by_kind"][k]))
    for w, c in state["workers"].items():
        lines.append(row(f"worker {w}", c))
    lines += ["", "By (stage, OS):", "", header, sep]
    for s, o in cfg["pairs"]:
        key = f"{s}/{o}"
        if key in state["by_pair"]:
            lines.append(row(f"stage {s} {o}", state["by_pair"][key]))
    if cfg.get("pairs_without_start_state"):
        lines.append("")
        lines.append(
            "Pairs without a start state in the bank (not cycled): "
            + ", ".join(f"{s}/{o}" for s, o in cfg["pairs_without_start_state"])
        )
    lines += [
        "",
        "Resident memory per worker (MB):",
        "",
        (
            "| worker | after make | first after warm-up (episode) | last (episode) | growth | "
            "within bound | env steps/s (in episodes) |"
        ),
        "|---|---|---|---|---|---|---|",
    ]
    for w, m in v["memory"].items():
        c = state["workers"].get(w, {})
        warm = f"{m['warm_mb']:.1f} ({m['warm_episodes']})" if m["warm_mb"] is not None else "-"
        growth = (
            f"{m['growth_mb']:+.1f} MB ({100 * m['growth_frac']:+.1f} %)"
            if m["growth_mb"] is not None
            else "-"
        )
        lines.append(
            f"| {w} | {m['first_mb']:.1f} | {warm} | {m['last_mb']:.1f} "
            f"({m['last_episodes']}) | {growth} | "
            f"{'-' if m['ok'] is None else ('yes' if m['ok'] else 'NO')} | "
            f"{c.get('steps_per_s', '-')} |"
        )
    if state["tracebacks"]:
        lines += ["", "First tracebacks:", ""]
        for tb in state["tracebacks"]:
            lines += [
                f"episode {tb['i']} ({tb['where']}, worker {tb['worker']}):",
                "```",
                tb["tb"].rstrip(),
                "```",
            ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="number of episodes (default 10,000; with --resume: the saved run's, "
        "a larger number extends it)",
    )
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--seed-base", type=int, default=2_000_000)
    p.add_argument("--out", type=Path, default=Path("runs/soak"))
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run saved in --out (the episodes not yet done)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="start afresh even if --out holds a run"
    )
    p.add_argument(
        "--table",
        action="store_true",
        help="print the markdown tables of --out/summary.json and exit",
    )
    p.add_argument(
        "--warmup", type=int, default=30, help="worker episodes before the baseline RSS reading"
    )
    p.add_argument("--mem-every", type=int, default=500, help="RSS reading every N worker episodes")
    p.add_argument("--rss-max-mb", type=float, default=50.0)
    p.add_argument("--rss-max-frac", type=float, default=0.20)
    p.add_argument("--chunk", type=int, default=4, help="episodes handed to a worker at a time")
    p.add_argument("--progress-every", type=int, default=500)
    p.add_argument("--save-every", type=float, default=30.0, help="seconds between saves")
    p.add_argument("--max-tracebacks", type=int, default=5)
    args = p.parse_args(argv)

    out = args.out
    summary = out / SUMMARY
    if args.table:
        print(markdown(json.loads(summary.read_text())), end="")
        return 0
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")  # one thread per worker: the workers fill the cores
    os.environ.setdefault("MUJOCO_GL", "egl")

    if args.resume:
        if not summary.exists():
            print(f"--resume: {summary} does not exist", file=sys.stderr)
            return 2
        state = json.loads(summary.read_text())
        if state.get("version") != STATE_VERSION:
            print(
                f"{summary}: version {state.get('version')}, expected {STATE_VERSION}",
                file=sys.stderr,
            )
            return 2
        if args.episodes is not None and args.episodes != state["config"]["episodes"]:
            if args.episodes < state["config"]["episodes"]:
                print(
                    f"--resume: --episodes {args.episodes} is below the saved run's "
                    f"{state['config']['episodes']}",
                    file=sys.stderr,
                )
                return 2
            print(f"--resume: extending the run to {args.episodes} episodes", flush=True)
            state["config"]["episodes"] = args.episodes
            state["complete"] = False
        # the saved run fixes the plan (seed base, pairs) and the memory bounds
        args.warmup, args.mem_every = state["config"]["warmup"], state["config"]["mem_every"]
    else:
        if args.episodes is None:
            args.episodes = 10_000
        if summary.exists() and not args.overwrite:
            print(
                f"{summary} exists: pass --resume to continue it or --overwrite to start afresh",
                file=sys.stderr,
            )
            return 2
        pairs, missing = valid_pairs()
        state = new_state(args, pairs, missing)
    out.mkdir(parents=True, exist_ok=True)

    cfg = state["config"]
    print(
        f"soak: {cfg['episodes']} episodes ({cfg['episodes'] - state['totals']['episodes']} to "
        f"go), {args.workers} workers, pairs {[f'{st}/{o}' for st, o in cfg['pairs']]}, "
        f"kinds {list(KINDS)}, seeds from {cfg['seed_base']}, out {out}",
        flush=True,
    )
    if cfg["pairs_without_start_state"]:
        print(f"no bank start state for {cfg['pairs_without_start_state']}: not cycled", flush=True)
    soak = Soak(args, state, out)
    if soak.pending:
        soak.run()
    v = state["verdict"]
    print(markdown(state), end="")
    if not v["ok"]:
        print("FAIL: " + "; ".join(v["reasons"]), flush=True)
        return 1
    if not state["complete"]:
        print(
            f"stopped at {state['totals']['episodes']} of {cfg['episodes']} episodes; resume: "
            f"python benchmarks/soak.py --resume --out {out}",
            flush=True,
        )
        return 2
    print("PASS", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
