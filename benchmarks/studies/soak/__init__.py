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

    python -m benchmarks.studies.soak                  # 10,000 episodes, all cores
    python -m benchmarks.studies.soak --episodes 120 --workers 2 --out runs/soak_sample
    python -m benchmarks.studies.soak --resume         # continue runs/soak/
    python -m benchmarks.studies.soak --table          # markdown tables of runs/soak/summary.json

Modules: :mod:`.plan` (which episode is which), :mod:`.episode` (one episode, the worker
process), :mod:`.state` (counters, verdict, the saved summary), :mod:`.runner` (the parent
process), :mod:`.report` (markdown tables), ``__main__`` (the command line).
"""
