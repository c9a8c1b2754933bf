"""The soak's parent process: hands chunks of episodes to spawn workers, folds their records
into the state, replaces dead workers, saves and prints progress, stops cleanly on a signal."""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import sys
import time
from pathlib import Path

from benchmarks.studies.soak.episode import empty_record, worker_main
from benchmarks.studies.soak.plan import from_ranges, to_ranges
from benchmarks.studies.soak.state import CRASHES, add_counts, flag, new_counts, now, save

#: A dead worker is replaced at most this many times per segment.
MAX_RESPAWNS = 8


class Soak:
    """One segment of a soak run: the episodes of ``state`` not yet done, on fresh workers."""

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

    def hand_out(self, label: str) -> None:
        """Answer a worker's "ready": its next chunk, or ``None`` when there is nothing left."""
        if self.stop or not self.pending:
            self.task_qs[label].put(None)
            self.inflight[label] = []
        else:
            chunk = self.pending.pop(0)
            self.inflight[label] = list(chunk)
            self.task_qs[label].put(chunk)

    def handle(self, kind: str, label: str, payload) -> None:
        st = self.state
        if kind == "hello":
            st["workers"][label].update(pid=payload["pid"])
            st["config"].setdefault("env_info", {k: v for k, v in payload.items() if k != "pid"})
        elif kind == "ready":
            self.hand_out(label)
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
        if rec["status"] in CRASHES:
            self.crash(label, rec)
        if rec["status"] == "refused":
            flag(st, "reset_refused", i)
        if rec["unstable"]:
            flag(st, "sim_unstable", i)
        if rec["nonfinite_obs"] or rec["nonfinite_reward"] or rec["nonfinite_info"]:
            flag(st, "nonfinite", i)
        if rec["out_of_space"]:
            flag(st, "out_of_space", i)

    def crash(self, label: str, rec: dict) -> None:
        """Flag a crashed episode, keep its traceback (the first few) and print it."""
        st, i = self.state, rec["i"]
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
                tb = f"worker process {label} (pid {p.pid}) died, exit code {p.exitcode}"
                self.record(label, empty_record(left[0], self.cfg, "worker_died", tb))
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

    def _loop(self, seg: dict) -> None:
        """Drain the workers' messages until every worker is finished; save and print progress."""
        last_check = time.perf_counter()
        while len(self.finished) < len(self.procs):
            got = self.drain(1.0)
            t = time.perf_counter()
            if not got or t - last_check > 5.0:
                self.check_dead()
                last_check = t
            if len(self.done) >= self.next_progress:
                self.progress()
                every = self.args.progress_every
                self.next_progress = (len(self.done) // every + 1) * every
                self._save_segment(seg, t)
            elif t - self.last_save >= self.args.save_every:
                self._save_segment(seg, t)
        while self.drain(0.1):  # messages after the last "bye"
            pass

    def run(self) -> None:
        n_total = self.state["config"]["episodes"]
        seg = {
            "segment": self.segment,
            "started": now(),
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
            self._loop(seg)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            for p in self.procs.values():
                p.join(timeout=10)
                if p.is_alive():
                    p.terminate()
            self.state["complete"] = len(self.done) >= n_total
            seg["ended"] = now()
            self._save_segment(seg, time.perf_counter())
        if len(self.done) < self.next_progress - self.args.progress_every or self.stop:
            self.progress()  # the last line, unless the loop just printed it

    def _save_segment(self, seg: dict, t: float) -> None:
        wall = t - self.t_start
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
        self.last_save = t
