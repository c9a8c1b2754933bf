"""``python -m benchmarks.tables``: the paper's Table 1 (per-stage success of every method) in one
command, on the method registry and the paper's evaluation protocol.

    python -m benchmarks.tables                                   # quick: shipped checkpoints, 2 trials/OS/stage, seed 0
    python -m benchmarks.tables --profile paper                   # 4 OS x 3 stages x 20 trials x 3 seeds, feasible + all
    python -m benchmarks.tables --methods expert modex-bc --checkpoint modex-bc=runs/x/policy.safetensors

Every method runs on the very same trial specs (env seeds, stage-2/3 histories and start
states: :func:`modex_policies.core.evaluate.trial_specs`), through the shared trial runner.

**Cache.** Each trial's row is appended (flushed and fsynced) to
``OUT/cache/<method>-<key>.jsonl`` as it finishes, where ``key`` hashes the method, the
checkpoint's sha256, the manifest id (env defaults, data and banks), the start-state bank's
sha256, the env options, the protocol and the digest of the code that produces rows
(:data:`ROW_CODE`: env, policies, baselines, trial runners; not docs, tests, the trainers of
:data:`TRAINING_ONLY` or this file's
formatting); rows are matched to trials by their spec. An interrupted run (even SIGKILL) resumes with the trials it lacks; a re-run with
one more method evaluates only that method; a change of any key component starts a new cache
file instead of mixing results.

**Failure isolation.** A method whose checkpoint is missing is listed as *not available*; one
that raises (at load or in a worker) is listed as *failed* with its error; the others complete.

**Outputs** (``OUT/``): ``reports/<column>_<protocol>/`` (each column's rows as a standalone
evaluation report: summary.md, metrics.json, episodes.csv), ``table1_<protocol>.{md,csv,tex}`` (mean +- std over seeds, the best
method on the policy observation per row in bold (not the expert or SeqDiffuser, which read
privileged inputs), the paper's number beside ours, Wilson 95 % intervals in the CSV and
Markdown), ``failures_<protocol>.md`` (per method and stage: could not run, no feasible grasp,
planner failure, held object dropped, target not lifted, lifted in hand but not 10 cm / not
held), ``heatmap_<protocol>.png`` (per-OS success), ``bars_<protocol>.png`` (per stage),
``commands_all.md`` (protocol ``all``: stages 2-3 split into commands that can and cannot be
done after the start's history, :mod:`benchmarks.all_protocol_split`), ``episodes.csv`` (every
trial of every method) and ``manifest.json`` (what it ran on).

**Table 2** (``--tables 1 2``, the default): the paper's ablation columns (:data:`TABLE2`),
written as ``table2_<protocol>.{md,csv,tex}``; a variant whose checkpoint is not shipped is
listed as *not available*.

**Backends**: local worker processes (``--backend pool``, default) or Ray tasks
(``--backend ray``: a local ``ray.init(num_cpus=workers)``, or ``--ray-address`` for a
cluster). Trials are seeded per trial, so both give identical rows for the same specs.

**Full sequence** (``--sequences N`` per seed; paper profile 20): every Table 1 method through
whole 3-object episodes of SeqGrasp-Sequence-v0 (:mod:`benchmarks.full_sequence`), written as
``full_sequence.{md,csv}`` (% ending with >= 1, 2, 3 objects grasped), cached the same way;
``--clutter`` adds the same trials in the clutter scene (all three objects on the table from the
start) for the methods that do not read the partial cloud (``full_sequence_clutter.{md,csv}``).

**Robustness** (``--robust``): the Table 1 methods again on SeqGrasp-Robust-v0
(:mod:`seqgrasp_env.robustness`: depth noise, dropout, camera error, mass and friction, action
latency, seeded per trial), the same trial specs, written as ``robustness_<protocol>.{md,csv}``
with the drop from nominal per method and stage.

**Unseen objects** (``--unseen``): the Table 1 methods with every target drawn from the
held-out set (:mod:`seqgrasp_env.unseen`), the same trial specs and start states, written as
``unseen_<protocol>.{md,csv}`` with the drop from the training objects.

The README video: ``python -m benchmarks.sequence_video``.
"""

from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from modex_policies.core.evaluate import (
    EvalConfig,
    EvalRunner,
    TrialSpec,
    checkpoint_sensor,
    sensor_kwargs,
    trial_specs,
    wilson_interval,
    with_policy_sensor,
)
from seqgrasp_env.data.manifest import sha256_file
from seqgrasp_env.opposition import os_names

REPO = Path(__file__).resolve().parents[1]

#: Paper Table 1 (modex_paper.tex, tab:sim_sr_pen): success % (mean, std over 3 seeds; SeqDiffuser
#: has no std in the paper). The paper's evaluation draws stage-2/3 starts like our ``all``
#: protocol or ``feasible`` (it does not say, docs/modex_bc_results.md), so both tables show it.
PAPER_TABLE1: dict[str, dict[int, tuple[float, float | None]]] = {
    "bc-rnn": {1: (52.50, 1.02), 2: (11.67, 2.12), 3: (27.50, 2.70)},
    "ppo": {1: (0.0, 0.0), 2: (0.0, 0.0), 3: (0.0, 0.0)},
    "seqdiffuser": {1: (1.67, None), 2: (0.0, None), 3: (0.0, None)},
    "modex-bc": {1: (57.08, 2.57), 2: (50.00, 3.06), 3: (42.08, 1.56)},
    "modex": {1: (75.00, 3.68), 2: (49.58, 1.18), 3: (45.00, 2.70)},
}
#: The paper's Average row (tab:sim_sr_pen) with its own std; Table 2 (tab:ablation) has none.
PAPER_TABLE1_AVERAGE: dict[str, tuple[float, float | None]] = {
    "bc-rnn": (30.56, 0.20),
    "ppo": (0.0, 0.0),
    "seqdiffuser": (0.56, None),
    "modex-bc": (49.72, 0.71),
    "modex": (56.53, 1.37),
}
#: The paper's column order, then the ceiling.
DEFAULT_METHODS = ("bc-rnn", "ppo", "seqdiffuser", "modex-bc", "modex", "expert")
#: Checkpoints shipped in ``checkpoints/`` (a missing file makes its row "not available").
SHIPPED = {
    "modex-bc": "checkpoints/modex_bc_cpu.safetensors",
    "modex": "checkpoints/modex_cpu.safetensors",
    "bc-rnn": "checkpoints/bc_rnn_cpu.safetensors",
    "ppo": "checkpoints/ppo_cpu.safetensors",
    "seqdiffuser": "checkpoints/seqdiffuser_cpu.safetensors",
}


@dataclass(frozen=True)
class Variant:
    """A Table 2 column: a registered method with a given checkpoint.

    ``requires``: what that checkpoint must hold for the column to be the ablation it names,
    as (key, value) over its config and metadata (``check_variant_checkpoint``), so a
    ``--checkpoint`` override of the wrong kind (a MoDex-BC with history in the w/o history
    column, a full-reward DPPO file in a reward ablation's) is refused before it is evaluated.
    A key the file does not record (written before the key existed) is not checked."""

    name: str
    title: str
    method: str
    checkpoint: str
    requires: tuple[tuple[str, Any], ...] = ()


#: Paper Table 2 (modex_paper.tex, tab:ablation): each variant removes one component of MoDex.
#: The "w/o grasp history" policy is MoDex-BC trained with ``--no-history``; the two reward
#: ablations are DPPO fine-tunes with ``--reward-without grasp`` / ``maintain``. The "w/o OS
#: conditioning" column is ours (MoDex-BC trained with ``--no-os-conditioning``): the paper claims
#: its effect in the text ("removing the OS condition causes the largest drop at Stages 2 and 3")
#: but prints no number for it. The BC columns use the BC profile and budget
#: (``ABLATION=... sh scripts/train_bc.sh``).
_BOTH_INPUTS = (("use_history", True), ("use_os_conditioning", True))
TABLE2: tuple[Variant, ...] = (
    Variant(
        "modex-bc",
        "MoDex-BC",
        "modex-bc",
        SHIPPED["modex-bc"],
        (("method", "modex-bc"), *_BOTH_INPUTS),
    ),
    Variant(
        "modex-bc-no-history",
        "w/o grasp history",
        "modex-bc",
        "checkpoints/modex_bc_no_history_cpu.safetensors",
        (("method", "modex-bc"), ("use_history", False), ("use_os_conditioning", True)),
    ),
    Variant(
        "modex-bc-no-os",
        "w/o OS conditioning (ours)",
        "modex-bc",
        "checkpoints/modex_bc_no_os_conditioning_cpu.safetensors",
        (("method", "modex-bc"), ("use_history", True), ("use_os_conditioning", False)),
    ),
    Variant(
        "modex",
        "MoDex (full)",
        "modex",
        SHIPPED["modex"],
        (("method", "modex"), *_BOTH_INPUTS, ("reward_without", "")),
    ),
    Variant(
        "modex-no-grasp",
        "DPPO w/o r_grasp",
        "modex",
        "checkpoints/modex_no_grasp_cpu.safetensors",
        (("method", "modex"), *_BOTH_INPUTS, ("reward_without", "grasp")),
    ),
    Variant(
        "modex-no-maintain",
        "DPPO w/o r_maintain",
        "modex",
        "checkpoints/modex_no_maintain_cpu.safetensors",
        (("method", "modex"), *_BOTH_INPUTS, ("reward_without", "maintain")),
    ),
)
PAPER_TABLE2: dict[str, dict[int, tuple[float, float | None]]] = {
    "modex-bc": PAPER_TABLE1["modex-bc"],
    "modex-bc-no-history": {1: (62.50, 3.68), 2: (48.75, 5.30), 3: (33.75, 2.70)},
    "modex": PAPER_TABLE1["modex"],
    "modex-no-grasp": {1: (70.83, 1.18), 2: (47.50, 2.04), 3: (38.33, 6.64)},
    "modex-no-maintain": {1: (70.00, 3.68), 2: (44.17, 4.12), 3: (42.50, 1.77)},
}
#: Methods that read the simulator: shown, never bolded as the best learned method.
PRIVILEGED = {"expert"}
#: Learned methods with privileged inputs (SeqDiffuser's full object clouds, its original
#: formulation): shown, marked, not bolded; the bold goes to the best method on the policy
#: observation (partial cloud, qpos, OS, history), the comparison the paper's Table 1 makes.
PRIVILEGED_INPUTS = {"seqdiffuser"}
#: Methods that run in the clutter scene: they do not read the partial cloud (the expert reads
#: the simulator, SeqDiffuser the privileged full clouds of the target and held objects).
CLUTTER_METHODS = {"expert", "seqdiffuser"}
CACHE_FORMAT = 1


@dataclass(frozen=True)
class Profile:
    trials_per_os: int
    seeds: tuple[int, ...]
    protocols: tuple[str, ...]
    sequences: int  # full-sequence trials per seed (benchmarks/full_sequence.py)
    # Strict: a method with any trial that could not run (no start state, an exception) gets
    # no rate in the tables, only the listing of those trials (issue #9's protocol rule).
    strict: bool = False


PROFILES = {
    # A few minutes on 2 cores: 2 trials per OS and stage, one seed, the headline protocol.
    "quick": Profile(trials_per_os=2, seeds=(0,), protocols=("feasible",), sequences=0),
    # The paper's protocol: 20 trials per OS per stage per evaluation seed, 3 seeds; and 20
    # full sequences per seed (each feasible sequence twice), beyond the paper.
    "paper": Profile(
        trials_per_os=20, seeds=(0, 1, 2), protocols=("feasible", "all"), sequences=20, strict=True
    ),
}


@dataclass
class MethodResult:
    """One method (or Table 2 variant) under one protocol: its rows, or why it has none."""

    method: str
    title: str
    checkpoint: str | None
    status: str = "ok"  # ok | failed | not available | not evaluated | refused
    name: str = ""  # the row's key in its table (Table 2 variants share a method); "" = method
    wall_s: float = 0.0  # seconds this run spent evaluating it (0 when every trial was cached)
    error: str = ""
    rows: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.name = self.name or self.method


# ---------------------------------------------------------------------------- provenance
def package_commit() -> str:
    """The repository's commit; with uncommitted changes to tracked files, ``+dirty-<hash of
    the diff>``; ``unknown`` outside git. Provenance only (written to ``manifest.json``): the
    cache key uses :func:`row_code_digest`, so a commit that touches only docs, tests or the
    table layout keeps every cached row."""
    try:
        head = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        diff = subprocess.run(
            ["git", "-C", str(REPO), "diff", "HEAD"], capture_output=True, check=True
        ).stdout
        return head + (f"+dirty-{hashlib.sha256(diff).hexdigest()[:12]}" if diff else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


#: The code a cached row depends on: the env, the expert, every policy and baseline, the trial
#: runner (modex_policies.core) and the sequence / selection runners. The rest of benchmarks/
#: (this file's tables and plots), tests/ and docs/ format or check rows and never change one.
ROW_CODE = (
    "seqgrasp_env",
    "modex_policies",
    "baselines",
    "benchmarks/full_sequence.py",
    "benchmarks/selection.py",
)
#: Files under ROW_CODE that only train, fine-tune, fit or plot: no row-code file imports them
#: and no registered method's class lives in one (tests/test_tables.py reads every import of the
#: row code statically, lazy ones included), so an edit to a trainer keeps every cached row. The env and its data code stay in: the env's defaults are the rows'.
TRAINING_ONLY = (
    "modex_policies/train.py",
    "modex_policies/finetune.py",
    "modex_policies/core/training.py",
    "modex_policies/core/ema.py",
    "modex_policies/core/csvlog.py",
    "modex_policies/modex/train.py",
    "modex_policies/modex/finetune.py",
    "modex_policies/modex/dppo.py",
    "modex_policies/modex/curves.py",
    "modex_policies/modex/paired.py",
    "modex_policies/selection/fit.py",
    "baselines/bc_rnn/train.py",
    "baselines/ppo/train.py",
    "baselines/ppo/sweep.py",
    "baselines/ppo/env.py",
    "baselines/seqdiffuser/train.py",
)


def row_code_digest(
    root: Path = REPO, parts: tuple[str, ...] = ROW_CODE, exclude: tuple[str, ...] = TRAINING_ONLY
) -> str:
    """sha256 of the path and bytes of every file under ``parts`` but ``exclude`` (paths from
    ``root``; byte-code caches excluded too), read from the working tree, so uncommitted edits
    count and it works outside git too."""
    h = hashlib.sha256()
    skip = {root / e for e in exclude}
    for part in parts:
        base = root / part
        if not base.exists():
            raise FileNotFoundError(f"row code {base} missing: cannot key the cache")
        files = (
            [base]
            if base.is_file()
            else sorted(
                f
                for f in base.rglob("*")
                if f.is_file()
                and "__pycache__" not in f.parts
                and f.suffix not in (".pyc", ".pyo", ".so")
            )
        )
        for f in (f for f in files if f not in skip):
            h.update(str(f.relative_to(root)).encode() + b"\0")
            h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()[:16]


def package_context() -> dict[str, Any]:
    """What every cached row depends on: the cache format, the manifest (env defaults, data,
    banks), the package version, the digest of the code that produces rows and the software
    stack (a row computed with another MuJoCo, NumPy, torch or CPU may differ trial by trial)."""
    import seqgrasp_env
    from seqgrasp_env.data.manifest import manifest_id, software_stack

    return {
        "cache_format": CACHE_FORMAT,
        "manifest": manifest_id(),
        "seqgrasp_version": seqgrasp_env.__version__,
        "row_code": row_code_digest(),
        "software": software_stack(),
    }


def run_context(cfg: EvalConfig) -> dict[str, Any]:
    """Everything a cached stage-trial row depends on besides the method and its trial spec."""
    from modex_policies.core.evaluate import provenance

    return {
        **package_context(),
        "bank_sha256": provenance(cfg)["bank_sha256"],
        "protocol": cfg.protocol,
        "env_id": cfg.env_id,
        "horizon": cfg.horizon,
        "env_kwargs": {k: str(v) for k, v in cfg.env_kwargs.items()},
    }


def cache_key(method: str, checkpoint_sha: str, context: dict[str, Any]) -> str:
    blob = json.dumps({"method": method, "checkpoint": checkpoint_sha, **context}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def spec_id(spec: TrialSpec | dict) -> str:
    d = asdict(spec) if isinstance(spec, TrialSpec) else spec
    return f"{d['seed']}/{d['stage']}/{d['opposition']}/{d['trial']}/{d['env_seed']}/{d['history']}"


# ---------------------------------------------------------------------------- cache file
def read_cache(path: Path, key=None) -> dict[str, dict[str, Any]]:
    """Rows of a cache file by spec id (``key(row)``, default :func:`spec_id`); a torn last
    line (a kill mid-write) is skipped."""
    key = key or spec_id
    rows: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # only the last line can be torn: it is written again
        rows[key(row)] = row
    return rows


class CacheWriter:
    """Appends one JSON row per line, flushed and fsynced, so a SIGKILL loses at most the
    trials still running."""

    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        # A torn last line would glue onto the next row: start on a fresh line.
        if path.exists() and path.stat().st_size and not path.read_bytes().endswith(b"\n"):
            with open(path, "ab") as f:
                f.write(b"\n")
        self.file = open(path, "a")

    def __call__(self, row: dict[str, Any]) -> None:
        self.file.write(json.dumps(_jsonable(row), sort_keys=True) + "\n")
        self.file.flush()
        os.fsync(self.file.fileno())

    def close(self) -> None:
        self.file.close()


def _jsonable(row: dict[str, Any]) -> dict[str, Any]:
    return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in row.items()}


# ---------------------------------------------------------------------------- running
def policy_factory(method: str, checkpoint: Path | None):
    """A picklable factory of the method's policy (and its registry entry)."""
    from modex_policies.core.checkpoint import load_policy
    from modex_policies.core.registry import get_method

    spec = get_method(method)
    if checkpoint is None:
        if spec.needs_checkpoint:
            raise ValueError(f"method {method!r} needs a checkpoint")
        return spec, spec.load_class()
    loaded = load_policy(checkpoint)  # fail fast with the checkpoint's own message
    if loaded.method != spec.name:
        raise ValueError(f"{checkpoint} holds method {loaded.method!r}, not {spec.name!r}")
    return spec, functools.partial(load_policy, checkpoint)


def shown_path(path: Path) -> str:
    """A path as the tables print it: relative to the repository when inside it, so a
    committed table names no machine's folders."""
    try:
        return str(Path(path).resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def cached_evaluation(
    method: str,
    checkpoint: Path | None,
    what: str,
    context: dict[str, Any],
    specs: list,
    key,
    run,
    cache_dir: Path,
    log=print,
    name: str = "",
    title: str = "",
) -> MethodResult:
    """One method's rows for ``specs``, from its cache file where present, running the rest
    with ``run(factory, todo, on_row)``; ``key(spec or row)`` matches rows to specs and
    ``context`` (with the checkpoint's sha256) names the cache file. A missing checkpoint makes
    the result *not available*, any exception *failed*."""
    from modex_policies.core.registry import get_method

    title = title or get_method(method).title
    result = MethodResult(method, title, None if checkpoint is None else str(checkpoint), name=name)
    if checkpoint is not None and not checkpoint.exists():
        result.status, result.error = (
            "not available",
            f"checkpoint {shown_path(checkpoint)} missing",
        )
        return result
    try:
        _, factory = policy_factory(method, checkpoint)
        ckpt_sha = "none" if checkpoint is None else sha256_file(checkpoint)
        tag = f"{context['kind']}-" if "kind" in context else ""
        path = cache_dir / f"{method}-{tag}{cache_key(method, ckpt_sha, context)}.jsonl"
        cached = read_cache(path, key)
        todo = [sp for sp in specs if key(sp) not in cached]
        log(
            f"{title} ({what}): {len(specs) - len(todo)} of {len(specs)} trials cached, "
            f"{len(todo)} to run"
        )
        if todo:
            writer = CacheWriter(path)
            t0 = time.perf_counter()
            try:
                run(factory, todo, writer)
            finally:
                writer.close()
                result.wall_s = time.perf_counter() - t0
            log(f"{title} ({what}): {len(todo)} trials in {result.wall_s:.0f} s")
            cached = read_cache(path, key)
        result.rows = [cached[key(sp)] for sp in specs]
    except Exception as e:  # noqa: BLE001 - one failing method must not stop the table
        result.status, result.error = "failed", f"{type(e).__name__}: {e}"
        log(f"{title} ({what}) FAILED: {result.error}")
    return result


def evaluate_method(
    method: str,
    checkpoint: Path | None,
    cfg: EvalConfig,
    cache_dir: Path,
    log=print,
    name: str = "",
    title: str = "",
) -> MethodResult:
    """Every trial of ``cfg`` for one method, from the cache where present (``name`` and
    ``title`` label a Table 2 variant; by default the method's). The envs render clouds with
    the checkpoint's own cameras (part of the cache key through ``env_kwargs``)."""
    cfg = with_policy_sensor(cfg, checkpoint_sensor(checkpoint))

    def run(factory, todo, on_row):
        EvalRunner(cfg).run_specs(factory, todo, on_trial=on_row, desc=f"{method} {cfg.protocol}")

    return cached_evaluation(
        method,
        checkpoint,
        cfg.protocol,
        run_context(cfg),
        trial_specs(cfg),
        spec_id,
        run,
        cache_dir,
        log,
        name,
        title,
    )


def evaluate_sequences(
    method: str,
    checkpoint: Path | None,
    seeds,
    per_seed: int,
    workers: int,
    cache_dir: Path,
    log=print,
    scene: str = "sequential",
) -> MethodResult:
    """The method's full-sequence trials (SeqGrasp-Sequence-v0 in ``scene`` mode), cached like
    Table 1's. In clutter mode only :data:`CLUTTER_METHODS` run (the others read a cloud that
    never held other objects in training): the rest are marked as not evaluated."""
    from benchmarks.full_sequence import run_sequence_trials, sequence_spec_id, sequence_specs
    from modex_policies.core.registry import get_method
    from seqgrasp_env.sequence import DEFAULT_HOLD_STEPS

    if scene == "clutter" and method not in CLUTTER_METHODS:
        return MethodResult(
            method,
            get_method(method).title,
            None if checkpoint is None else str(checkpoint),
            status="not evaluated",
            error="trained on clouds of the target and held objects only; "
            "evaluated in sequential-spawn mode",
        )
    env_kwargs = {
        **({} if scene == "sequential" else {"scene": scene}),
        **sensor_kwargs(checkpoint_sensor(checkpoint)),
    }  # the policy's own cameras
    context = {
        **package_context(),
        "kind": "seq" if scene == "sequential" else f"seq-{scene}",
        "env_id": "SeqGrasp-Sequence-v0",
        "hold_steps": DEFAULT_HOLD_STEPS,
        "env_kwargs": {k: str(v) for k, v in env_kwargs.items()},
    }

    def run(factory, todo, on_row):
        run_sequence_trials(factory, todo, workers, on_row, env_kwargs=env_kwargs)

    what = "full sequence" if scene == "sequential" else f"full sequence ({scene})"
    return cached_evaluation(
        method,
        checkpoint,
        what,
        context,
        sequence_specs(seeds, per_seed),
        sequence_spec_id,
        run,
        cache_dir,
        log,
    )


ROBUST_CAPTION = (
    "Robustness, protocol `{protocol}`: success % on SeqGrasp-Robust-v0 (2 mm depth "
    "noise, 10 % dropout, 2 cm / 2 deg camera error, +-30 % mass and friction, one "
    "step of action latency; the same trials) vs nominal"
)
UNSEEN_CAPTION = (
    "Unseen objects, protocol `{protocol}`: success % with the target drawn from the "
    "held-out set (seqgrasp_env.unseen: capsule, ellipsoid, cone, hexagonal and "
    "triangular prisms; the same trial specs and start states) vs the training "
    "objects on the same model (with the meshes, so the same collider)"
)


def write_robustness(
    out: Path,
    protocol: str,
    nominal: list[MethodResult],
    robust: list[MethodResult],
    stages,
    seeds,
    kind: str = "robustness",
    caption: str = ROBUST_CAPTION,
) -> None:
    """``OUT/<kind>_<protocol>.{md,csv}``: each method's success under a variant env (the
    robustness profile, the unseen objects; same trial specs) beside its nominal Table 1
    success, and the drop in points."""
    keys = list(stages) + [None]
    label = lambda k: "Average" if k is None else f"Stage {k}"  # noqa: E731
    by_name = {r.name: r for r in nominal}
    lines = [
        caption.format(protocol=protocol) + f"; drop in points (mean over {len(seeds)} seed(s)).",
        "",
        "| | " + " | ".join(r.title for r in robust) + " |",
        "|---|" + "---|" * len(robust),
    ]
    rows_csv = []
    for k in keys:
        cells = []
        for r in robust:
            n = by_name.get(r.name)
            if r.status != "ok" or n is None or n.status != "ok":
                cells.append(r.status if r.status != "ok" else "no nominal row")
                continue
            rs, ns = stage_stats(r.rows, k, seeds), stage_stats(n.rows, k, seeds)
            drop = ns["mean"] - rs["mean"]
            cells.append(f"{rs['mean']:.1f} (nominal {ns['mean']:.1f}, drop {drop:+.1f})")
            rows_csv.append(
                [label(k), r.name, f"{ns['mean']:.4f}", f"{rs['mean']:.4f}", f"{drop:.4f}", rs["n"]]
            )
        lines.append(f"| {label(k)} | " + " | ".join(cells) + " |")
    notes = [f"- {r.title}: {r.status}: {r.error}" for r in robust if r.status != "ok"]
    (out / f"{kind}_{protocol}.md").write_text(
        "\n".join(lines + ([""] + notes if notes else [])) + "\n"
    )
    with open(out / f"{kind}_{protocol}.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["row", "method", "nominal_pct", f"{kind}_pct", "drop_points", "n"])
        w.writerows(rows_csv)


def write_full_sequence(
    out: Path, results: list[MethodResult], seeds, scene: str = "sequential"
) -> None:
    """``OUT/full_sequence.{md,csv}`` (``full_sequence_clutter.*`` for the clutter scene): % of
    sequences with >= 1, 2, 3 objects grasped."""
    from benchmarks.full_sequence import held_stats

    ok = [r for r in results if r.status == "ok"]
    stem = "full_sequence" if scene == "sequential" else f"full_sequence_{scene}"
    mode = (
        ""
        if scene == "sequential"
        else ", clutter scene: all three objects on the table from the start"
    )
    lines = [
        f"Full sequence (SeqGrasp-Sequence-v0{mode}, stages 1 -> 2 -> 3 in one episode, the ten "
        "feasible sequences in turn): % of episodes ending with at least k objects grasped "
        f"and handed over (mean ± std over {len(seeds)} seed(s); Wilson 95 % pooled).",
        "",
        "| | " + " | ".join(r.title for r in results) + " |",
        "|---|" + "---|" * len(results),
    ]
    for k in (1, 2, 3):
        cells = []
        for r in results:
            if r.status != "ok":
                cells.append(r.status)
                continue
            st = held_stats(r.rows, seeds, k)
            cells.append(
                f"{st['mean']:.1f} ± {st['std']:.1f} [{st['wilson_lo']:.0f}-{st['wilson_hi']:.0f}]"
            )
        lines.append(f"| >= {k} held | " + " | ".join(cells) + " |")
    if ok:
        lines.append(
            "| episodes | "
            + " | ".join(str(len(r.rows)) if r.status == "ok" else "" for r in results)
            + " |"
        )
    notes = [f"- {r.title}: {r.status}: {r.error}" for r in results if r.status != "ok"]
    from benchmarks.full_sequence import sequence_spec_id

    listed = [(r, x) for r in results if r.status in ("ok", "refused") for x in invalid_rows(r)]
    notes += [
        f"- {r.title}: sequence {sequence_spec_id(x)} could not run (counted as 0 held): "
        f"{x.get('error', '')}"
        for r, x in listed
    ]
    (out / f"{stem}.md").write_text("\n".join(lines + ([""] + notes if notes else [])) + "\n")
    with open(out / f"{stem}.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "method",
                "status",
                "k_held",
                "mean_pct",
                "std_pct",
                "wilson_lo_pct",
                "wilson_hi_pct",
                "n",
            ]
        )
        for r in results:
            for k in (1, 2, 3):
                st = held_stats(r.rows, seeds, k) if r.status == "ok" else None
                w.writerow(
                    [r.method, r.status, k]
                    + (
                        [
                            f"{st['mean']:.4f}",
                            f"{st['std']:.4f}",
                            f"{st['wilson_lo']:.4f}",
                            f"{st['wilson_hi']:.4f}",
                            st["n"],
                        ]
                        if st
                        else ["", "", "", "", ""]
                    )
                )


# ---------------------------------------------------------------------------- aggregation
def stage_stats(rows: list[dict[str, Any]], stage: int | None, seeds) -> dict[str, float]:
    """Success % mean and std over seeds (refused trials count as failures), pooled Wilson 95 %
    interval, and n, for one stage (``None``: all stages, averaged per seed over stages)."""
    sel = [r for r in rows if stage is None or r["stage"] == stage]
    per_seed = []
    for seed in seeds:
        srows = [r for r in sel if r["seed"] == seed]
        if stage is None:  # the paper's "Average": mean of the per-stage rates
            stages = sorted({r["stage"] for r in srows})
            per_seed.append(
                np.mean([np.mean([r["success"] for r in srows if r["stage"] == s]) for s in stages])
                if stages
                else np.nan
            )
        else:
            per_seed.append(np.mean([r["success"] for r in srows]) if srows else np.nan)
    lo, hi = wilson_interval(int(sum(bool(r["success"]) for r in sel)), len(sel))
    return {
        "mean": 100 * float(np.mean(per_seed)),
        "std": 100 * float(np.std(per_seed)),
        "wilson_lo": 100 * lo,
        "wilson_hi": 100 * hi,
        "n": len(sel),
    }


FAILURE_KINDS = (
    "could not run",
    "no feasible grasp",
    "planner failure",
    "held object dropped",
    "hand-table collision",
    "wrong fingers",
    "target not lifted",
    "timeout (lifted, not 10 cm / not held)",
)


def failure_kind(row: dict[str, Any]) -> str | None:
    """Why a trial failed (None for a success), the first matching cause in FAILURE_KINDS order.

    Read at the trial's final step (the horizon: the env never ends a stage early except on a
    physics blow-up), except the hand-table count, which covers every step:

    - could not run: the env refused the start (no compatible start state) or the trial raised;
    - no feasible grasp / planner failure: the method said so (SeqDiffuser's ``trial_note``);
    - held object dropped: an earlier object is no longer held;
    - hand-table collision: the target is not lifted (< 2 cm) and the hand touched the table
      on at least one step;
    - wrong fingers: the target is not lifted and in contact with the hand, but not with the
      commanded OS (``os_respected`` false);
    - target not lifted: < 2 cm up (or not reported);
    - timeout: the target moved up but is not 10 cm up and in the hand at the horizon.
    """
    if row["success"]:
        return None
    if not row["valid"]:
        return "could not run"
    note = str(row.get("note", ""))
    if note.startswith("no_feasible_grasp"):
        return "no feasible grasp"
    if note.startswith("planner_failure"):
        return "planner failure"
    if not row.get("held_all", True):
        return "held object dropped"
    dz = row.get("target_dz")
    lifted = dz not in (None, "") and float(dz) >= 0.02  # the object clearly moved up
    if not lifted and (row.get("hand_table_steps") or 0) > 0:
        return "hand-table collision"
    if not lifted and row.get("target_held") and not row.get("os_respected", True):
        return "wrong fingers"
    if not lifted:
        return "target not lifted"
    return "timeout (lifted, not 10 cm / not held)"


# ---------------------------------------------------------------------------- writing
def _cell(st: dict[str, float]) -> str:
    return f"{st['mean']:.2f} ± {st['std']:.2f}"


def _paper(name: str, stage: int | None, stages=(1, 2, 3), paper=None) -> str:
    """The paper's cell; for the Average row only where the paper prints one (Table 1 over
    all three stages: its own mean and std), never an average we would compute for it."""
    ref = (PAPER_TABLE1 if paper is None else paper).get(name)
    if ref is None:
        return ""
    if stage is None:
        table2 = paper is not None and paper is not PAPER_TABLE1
        if table2 or tuple(stages) != (1, 2, 3) or name not in PAPER_TABLE1_AVERAGE:
            return ""
        mean, std = PAPER_TABLE1_AVERAGE[name]
    else:
        mean, std = ref[stage]
    return f"{mean:.2f}" + ("" if std is None else f" ± {std:.2f}")


def table1(results: list[MethodResult], stages, seeds) -> dict[str, Any]:
    """Rows ``stage -> method -> stats`` plus, per row, the set of best methods on the policy
    observation (every column tied at the best mean; none when the best is 0 %)."""
    keys = list(stages) + [None]
    stats = {
        k: {r.name: stage_stats(r.rows, k, seeds) for r in results if r.status == "ok"}
        for k in keys
    }
    privileged = {r.name for r in results if r.method in PRIVILEGED | PRIVILEGED_INPUTS}
    best = {}
    for k in keys:
        learned = {m: s["mean"] for m, s in stats[k].items() if m not in privileged}
        top = max(learned.values(), default=0.0)
        best[k] = {m for m, v in learned.items() if v == top} if top > 0 else set()
    return {"stats": stats, "best": best, "keys": keys}


def os_respected_pct(rows: list[dict[str, Any]], stage: int | None) -> float:
    """% of the trials whose final grasp used exactly the commanded OS (a trial that could not
    run counts as not respected, as in the success rate and ``evaluate.summarize``)."""
    sel = [r for r in rows if stage is None or r["stage"] == stage]
    return 100 * float(np.mean([bool(r["os_respected"]) for r in sel])) if sel else float("nan")


def result_cameras(r: MethodResult) -> tuple[str, ...]:
    """The cameras of the clouds a result's policy reads; () for methods that read the
    simulator or full object clouds instead (the expert, SeqDiffuser)."""
    if r.method in PRIVILEGED | PRIVILEGED_INPUTS:
        return ()
    return checkpoint_sensor(r.checkpoint) or ()


def write_table1(
    out: Path,
    protocol: str,
    results: list[MethodResult],
    stages,
    seeds,
    table: str = "table1",
    paper: dict | None = None,
) -> None:
    """``OUT/<table>_<protocol>.{md,csv,tex}``: one column per result (Table 1: methods;
    Table 2: variants), one row per stage and the average."""
    paper = PAPER_TABLE1 if paper is None else paper
    t = table1(results, stages, seeds)
    label = lambda k: "Average" if k is None else f"Stage {k}"  # noqa: E731
    cols = [r for r in results]
    what = "Table 1" if table == "table1" else "Table 2 (ablations)"
    # Markdown: ours (paper) per cell; failed / unavailable columns say so.
    head = "| | " + " | ".join(r.title for r in cols) + " |"
    lines = [
        f"{what}, protocol `{protocol}`: success % (mean ± population std over "
        f"{len(seeds)} evaluation seed(s), as the paper); "
        "paper's number in brackets; best method on the policy observation in bold (the "
        "expert reads the simulator, SeqDiffuser the full object clouds).",
        "",
        head,
        "|---|" + "---|" * len(cols),
    ]
    for k in t["keys"]:
        cells = []
        for r in cols:
            if r.status != "ok":
                cells.append(f"{r.status}")
                continue
            st = t["stats"][k][r.name]
            text = _cell(st)
            if r.name in t["best"][k]:
                text = f"**{text}**"
            ref = _paper(r.name, k, stages, paper)
            cells.append(text + (f" ({ref})" if ref else ""))
        lines.append(f"| {label(k)} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Wilson 95 % intervals (pooled trials):",
        "",
        "| | " + " | ".join(r.title for r in cols if r.status == "ok") + " |",
        "|---|" + "---|" * sum(r.status == "ok" for r in cols),
    ]
    for k in t["keys"]:
        lines.append(
            f"| {label(k)} | "
            + " | ".join(
                f"{t['stats'][k][r.name]['wilson_lo']:.1f}-{t['stats'][k][r.name]['wilson_hi']:.1f}"
                for r in cols
                if r.status == "ok"
            )
            + " |"
        )
    lines += [
        "",
        "OS respected % (the final grasp touches the target with every part of the "
        "commanded OS and no other finger; pooled trials, one that could not run counts "
        "as not respected):",
        "",
        "| | " + " | ".join(r.title for r in cols if r.status == "ok") + " |",
        "|---|" + "---|" * sum(r.status == "ok" for r in cols),
    ]
    for k in t["keys"]:
        lines.append(
            f"| {label(k)} | "
            + " | ".join(f"{os_respected_pct(r.rows, k):.1f}" for r in cols if r.status == "ok")
            + " |"
        )
    cams = {r.name: result_cameras(r) for r in cols if r.status == "ok"}
    sensors = [f"{r.title}: {' + '.join(cams[r.name])}" for r in cols if cams.get(r.name)]
    if sensors:
        lines += [
            "",
            "Point-cloud cameras each policy was trained and is evaluated with (a "
            "checkpoint from before issue #9's second camera has `depth_front` only): "
            + "; ".join(sensors)
            + ".",
        ]
    lines += training_manifest_lines(cols)
    lines += action_steps_lines(cols)
    notes = [f"- {r.title}: {r.status}: {r.error}" for r in cols if r.status != "ok"]
    if notes:
        lines += ["", *notes]
    (out / f"{table}_{protocol}.md").write_text("\n".join(lines) + "\n")

    with open(out / f"{table}_{protocol}.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "row",
                "name",
                "method",
                "status",
                "mean_pct",
                "std_pct",
                "wilson_lo_pct",
                "wilson_hi_pct",
                "n",
                "os_respected_pct",
                "paper",
                "best_learned",
            ]
        )
        for k in t["keys"]:
            for r in cols:
                st = t["stats"][k].get(r.name)
                w.writerow(
                    [label(k), r.name, r.method, r.status]
                    + (
                        [
                            f"{st['mean']:.4f}",
                            f"{st['std']:.4f}",
                            f"{st['wilson_lo']:.4f}",
                            f"{st['wilson_hi']:.4f}",
                            st["n"],
                            f"{os_respected_pct(r.rows, k):.4f}",
                        ]
                        if st
                        else ["", "", "", "", "", ""]
                    )
                    + [_paper(r.name, k, stages, paper), r.name in t["best"][k]]
                )

    tex = [
        "\\begin{tabular}{l" + "c" * len(cols) + "}",
        "\\toprule",
        "\\textbf{Method} & " + " & ".join(f"\\textbf{{{r.title}}}" for r in cols) + " \\\\",
        "\\midrule",
    ]
    for k in t["keys"]:
        if k is None:
            tex.append("\\midrule")
        cells = []
        for r in cols:
            if r.status != "ok":
                cells.append(r.status)
                continue
            st = t["stats"][k][r.name]
            body = f"{st['mean']:.2f} {{\\scriptstyle \\pm {st['std']:.2f}}}"
            cells.append(f"$\\mathbf{{{body}}}$" if r.name in t["best"][k] else f"${body}$")
        tex.append(f"{label(k)} & " + " & ".join(cells) + " \\\\")
    tex += ["\\bottomrule", "\\end{tabular}"]
    (out / f"{table}_{protocol}.tex").write_text("\n".join(tex) + "\n")


def training_manifest_lines(cols: list[MethodResult]) -> list[str]:
    """A sentence naming the manifest each checkpoint was trained under, beside the one the
    table ran on, so that a column trained on other data (an older collection) is visible in
    the table itself and not only in manifest.json."""
    from modex_policies.core.checkpoint import NOT_RECORDED
    from seqgrasp_env.data.manifest import manifest_id

    try:
        ran_on = manifest_id()
    except (FileNotFoundError, ValueError):
        ran_on = None
    trained = {
        r.title: _trained_on(Path(r.checkpoint)) for r in cols if r.status == "ok" and r.checkpoint
    }
    if not trained:
        return []
    parts = []
    for title, m in trained.items():
        if m is None:
            parts.append(f"{title}: unreadable")
        elif m == NOT_RECORDED:
            parts.append(f"{title}: not recorded (a file older than the key)")
        elif m == ran_on:
            parts.append(f"{title}: `{m}`")
        else:
            parts.append(f"{title}: `{m}` (**not** this table's manifest)")
    return [
        "",
        f"Trials ran on manifest `{ran_on}`. Manifest each checkpoint was trained "
        "under: " + "; ".join(parts) + ".",
    ]


def checkpoint_action_steps(path: str | Path | None) -> tuple[int, int] | None:
    """``(T_a, T_p)`` of a chunked policy's checkpoint, read from its header; ``None`` for a
    method without action chunks, no checkpoint, or a file that cannot be read."""
    from modex_policies.core.checkpoint import CheckpointError, checkpoint_facts

    if not path:
        return None
    try:
        cfg = checkpoint_facts(path)
    except (CheckpointError, OSError, ValueError):
        return None
    if "n_action_steps" not in cfg or "horizon" not in cfg:
        return None
    return int(cfg["n_action_steps"]), int(cfg["horizon"])


def action_steps_lines(cols: list[MethodResult]) -> list[str]:
    """A sentence giving each chunked column's executed / predicted actions per decision: the
    DP3-family rows are compared at the T_a their checkpoints execute, which is not always the
    same (MoDex-BC executes 16 since issue #9's test-time selection; a MoDex fine-tuned at 8
    keeps 8), so a table that mixes them says so."""
    steps = {r.title: checkpoint_action_steps(r.checkpoint) for r in cols if r.status == "ok"}
    parts = [f"{title} {ta} / {tp}" for title, v in steps.items() if v for ta, tp in [v]]
    if not parts:
        return []
    mixed = len({v[0] for v in steps.values() if v}) > 1
    return [
        "",
        "Actions executed / predicted per policy decision (T_a / T_p, each checkpoint's "
        "own): "
        + "; ".join(parts)
        + "."
        + (" **The chunked columns execute different T_a.**" if mixed else ""),
    ]


def invalid_rows(result: MethodResult) -> list[dict[str, Any]]:
    return [x for x in result.rows if not x.get("valid", True)]


def refuse_if_invalid(result: MethodResult, strict: bool) -> MethodResult:
    """Under a strict profile, a method with trials that could not run is *refused*: no rate
    is reported for it (its rows stay in ``episodes.csv`` and the trials are listed in the
    failure file); otherwise those trials count as failures and are listed."""
    bad = invalid_rows(result)
    if strict and result.status == "ok" and bad:
        result.status = "refused"
        result.error = (
            f"{len(bad)} of {len(result.rows)} trials could not run; the strict "
            "profile reports no rate that includes them (listed in the failure file)"
        )
    return result


def write_failures(out: Path, protocol: str, results: list[MethodResult], stages) -> None:
    lines = [
        f"Failure breakdown, protocol `{protocol}` (trials per cause, final step; a trial "
        "counts once, under its first cause):",
        "",
        "| method | stage | trials | successes | " + " | ".join(FAILURE_KINDS) + " |",
        "|---|---|---|---|" + "---|" * len(FAILURE_KINDS),
    ]
    for r in results:
        if r.status not in ("ok", "refused"):
            continue
        for stage in stages:
            rows = [x for x in r.rows if x["stage"] == stage]
            kinds = [failure_kind(x) for x in rows]
            lines.append(
                f"| {r.title} | {stage} | {len(rows)} | {kinds.count(None)} | "
                + " | ".join(str(kinds.count(k)) for k in FAILURE_KINDS)
                + " |"
            )
    listed = [(r, x) for r in results if r.status in ("ok", "refused") for x in invalid_rows(r)]
    lines += ["", f"Trials that could not run: {len(listed)}."]
    if listed:
        lines += [
            "",
            "| method | trial (seed/stage/OS/trial/env seed/history) | error |",
            "|---|---|---|",
        ]
        lines += [
            f"| {r.title} | {spec_id(x)} | {str(x.get('error', '')).replace('|', '/')} |"
            for r, x in listed
        ]
    (out / f"failures_{protocol}.md").write_text("\n".join(lines) + "\n")


def write_commands(out: Path, results: list[MethodResult]) -> None:
    """``commands_all.md``: each column's stage-2/3 success and OS respected on the ``all``
    protocol, split into commands that can be done after the start's history and those that
    cannot (:mod:`benchmarks.all_protocol_split`; the rows' ``start_history``). Columns whose
    rows predate that field (an old cache) are left out and named."""
    from benchmarks.all_protocol_split import split_rates, split_table

    ok = [
        r
        for r in results
        if r.status in ("ok", "refused") and r.rows and any(x["stage"] > 1 for x in r.rows)
    ]
    have = [r for r in ok if all("start_history" in x for x in r.rows)]
    if not have:
        return
    lines = [
        "Protocol `all`, stages 2-3 split by whether the commanded OS can still be done "
        "after the start's history (the protocol's feasible sequences, "
        "`seqgrasp_env/protocol.py`): success % / OS respected % (trials). A policy that "
        "ignores the command can lift the object on the infeasible ones with the free "
        "fingers; one that obeys it fails them.",
        "",
    ]
    lines.append(
        split_table([r.title for r in have], [split_rates(r.rows) for r in have], first="method")
    )
    missing = [r.title for r in ok if r not in have]
    if missing:
        lines.append(
            f"Left out (rows without start_history, from an older cache): {', '.join(missing)}."
        )
    (out / "commands_all.md").write_text("\n".join(lines).rstrip("\n") + "\n")


def write_plots(out: Path, protocol: str, results: list[MethodResult], stages, seeds) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in results if r.status == "ok"]
    if not ok:
        return
    oses = os_names()
    fig, axes = plt.subplots(1, len(ok), figsize=(2.6 * len(ok) + 1, 2.8), squeeze=False)
    for ax, r in zip(axes[0], ok):
        grid = np.full((len(stages), len(oses)), np.nan)
        for i, s in enumerate(stages):
            for j, o in enumerate(oses):
                rows = [x for x in r.rows if x["stage"] == s and x["opposition"] == o]
                if rows:
                    grid[i, j] = 100 * np.mean([x["success"] for x in rows])
        im = ax.imshow(grid, vmin=0, vmax=100, cmap="viridis")
        for i in range(len(stages)):
            for j in range(len(oses)):
                if grid[i, j] == grid[i, j]:
                    ax.text(
                        j,
                        i,
                        f"{grid[i, j]:.0f}",
                        ha="center",
                        va="center",
                        color="white" if grid[i, j] < 60 else "black",
                        fontsize=8,
                    )
        ax.set_xticks(range(len(oses)), oses)
        ax.set_yticks(range(len(stages)), [f"stage {s}" for s in stages])
        ax.set_title(r.title, fontsize=9)
    fig.colorbar(im, ax=axes[0].tolist(), label="success %")
    fig.savefig(out / f"heatmap_{protocol}.png", dpi=120, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(1.2 * len(ok) * len(stages) / 2 + 3, 3))
    width = 0.8 / len(ok)
    for i, r in enumerate(ok):
        st = [stage_stats(r.rows, s, seeds) for s in stages]
        ax.bar(
            np.arange(len(stages)) + i * width,
            [x["mean"] for x in st],
            width,
            yerr=[x["std"] for x in st],
            label=r.title,
            capsize=2,
        )
    ax.set_xticks(np.arange(len(stages)) + 0.4 - width / 2, [f"stage {s}" for s in stages])
    ax.set_ylabel("success %")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(f"protocol {protocol}")
    fig.savefig(out / f"bars_{protocol}.png", dpi=120, bbox_inches="tight")
    plt.close(fig)


def write_outputs(
    out: Path,
    by_protocol: dict[str, list[MethodResult]],
    cfgs: dict[str, EvalConfig],
    profile: str,
    table2: dict[str, list[MethodResult]] | None = None,
) -> None:
    out.mkdir(parents=True, exist_ok=True)
    all_rows = []
    for protocol, results in by_protocol.items():
        cfg = cfgs[protocol]
        if results:  # Table 1 was asked for
            write_table1(out, protocol, results, cfg.stages, cfg.seeds)
            write_failures(out, protocol, results, cfg.stages)
            write_plots(out, protocol, results, cfg.stages, cfg.seeds)
        if table2 and table2.get(protocol):
            write_table1(
                out,
                protocol,
                table2[protocol],
                cfg.stages,
                cfg.seeds,
                table="table2",
                paper=PAPER_TABLE2,
            )
        # Each evaluated column once: a Table 2 column that is also a Table 1 column is Table 1's.
        columns = []
        for r in results + (table2 or {}).get(protocol, []):
            if (r.method, r.checkpoint) not in {(c.method, c.checkpoint) for c in columns}:
                columns.append(r)
        if protocol == "all":
            write_commands(out, columns)
        for r in columns:
            all_rows += [
                {"method": r.method, "variant": r.name, "protocol": protocol, **row}
                for row in r.rows
            ]
            write_column_report(out, protocol, r, cfg)
    if all_rows:
        fields = list(dict.fromkeys(k for row in all_rows for k in row))
        with open(out / "episodes.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fields)
            w.writeheader()
            w.writerows(all_rows)
    import importlib.metadata as md

    any_cfg = next(iter(cfgs.values()))
    manifest = {
        "profile": profile,
        "commit": package_commit(),
        "context": {p: run_context(c) for p, c in cfgs.items()},
        "seeds": list(any_cfg.seeds),
        "stages": list(any_cfg.stages),
        "oppositions": list(any_cfg.oppositions),
        "trials_per_os": any_cfg.trials_per_os,
        "start_seed": any_cfg.start_seed,
        "episode_specs_sha256": {
            p: hashlib.sha256(json.dumps([spec_id(s) for s in trial_specs(c)]).encode()).hexdigest()
            for p, c in cfgs.items()
        },
        # seed/stage/OS/trial/env seed/history of every trial, in protocol order
        "episode_specs": {p: [spec_id(s) for s in trial_specs(c)] for p, c in cfgs.items()},
        # the frozen manifest: env defaults, dataset and bank digests (seqgrasp_env/assets)
        "frozen_manifest": _frozen_manifest(),
        "methods": {p: [_result_entry(r) for r in rs] for p, rs in by_protocol.items()},
        "table2": {p: [_result_entry(r) for r in rs] for p, rs in (table2 or {}).items()},
        "libraries": {
            n: _version(md, n)
            for n in (
                "mujoco",
                "gymnasium",
                "torch",
                "numpy",
                "stable-baselines3",
                "ompl",
                "dm-control",
            )
        },
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def write_column_report(out: Path, protocol: str, r: MethodResult, cfg: EvalConfig) -> None:
    """``OUT/reports/<column>_<protocol>/``: the column's rows in the report a standalone
    ``python -m modex_policies.evaluate`` run writes (summary.md/.csv, metrics.json,
    episodes.csv, provenance.json), so a checkpoint's ``*.eval.md`` can be made from a harness
    run without evaluating it twice (the harness rows are the standalone rows). Nothing for a
    column without rows."""
    from modex_policies.core.evaluate import summarize, write_report

    if r.status != "ok" or not r.rows:
        return
    ckpt = Path(r.checkpoint) if r.checkpoint else None
    cfg = with_policy_sensor(cfg, checkpoint_sensor(ckpt))
    write_report(
        out / "reports" / f"{r.name}_{protocol}",
        r.rows,
        summarize(r.rows, cfg),
        cfg,
        method=f"{r.title} ({protocol})",
        trained_on=_trained_on(ckpt),
    )


def _frozen_manifest() -> dict[str, Any]:
    from seqgrasp_env.data.manifest import manifest_path

    path = manifest_path()
    return json.loads(path.read_text()) if path.exists() else {}


def _result_entry(r: MethodResult) -> dict[str, Any]:
    path = Path(r.checkpoint) if r.checkpoint else None
    return {
        "name": r.name,
        "method": r.method,
        "checkpoint": r.checkpoint,
        "point_cloud_cameras": list(result_cameras(r)),
        "checkpoint_sha256": sha256_file(path) if path and path.exists() else None,
        # the manifest the policy was trained under (the results ran on "frozen_manifest")
        "trained_on_manifest": _trained_on(path),
        "status": r.status,
        "error": r.error,
        "wall_s": round(r.wall_s, 1),
    }


def _trained_on(path: Path | None) -> str | None:
    """The checkpoint's ``trained_on_manifest`` (``None`` without a readable checkpoint)."""
    from modex_policies.core.checkpoint import CheckpointError, trained_on_manifest

    if path is None or not path.exists():
        return None
    try:
        return trained_on_manifest(path)
    except (CheckpointError, ValueError):
        return None


def _version(md, name: str) -> str:
    try:
        return md.version(name)
    except md.PackageNotFoundError:
        return "not installed"


# ---------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.tables", description=__doc__.splitlines()[0]
    )
    p.add_argument("--profile", choices=sorted(PROFILES), default="quick")
    p.add_argument(
        "--methods",
        nargs="+",
        default=list(DEFAULT_METHODS),
        help="registered method names (default: the paper's columns and the ceiling)",
    )
    p.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="use PATH for method or Table 2 variant NAME instead of the shipped "
        "checkpoint (repeatable)",
    )
    p.add_argument("--protocols", nargs="+", choices=("feasible", "all"))
    p.add_argument("--stages", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--oppositions", nargs="+", default=os_names())
    p.add_argument("--seeds", type=int, nargs="+")
    p.add_argument("--trials", type=int, help="trials per OS per stage per seed")
    p.add_argument(
        "--tables",
        type=int,
        nargs="+",
        choices=(1, 2),
        default=[1, 2],
        help="which tables (2: the ablation variants; unshipped ones are listed as not available)",
    )
    p.add_argument(
        "--sequences",
        type=int,
        help="full-sequence trials (SeqGrasp-Sequence-v0) per seed for the Table 1 "
        "methods; 0: none (profile default: quick 0, paper 20)",
    )
    p.add_argument(
        "--clutter",
        action="store_true",
        help="also run the full sequences in the clutter scene (all three objects on "
        "the table at reset) for the methods that do not read the partial cloud "
        "(full_sequence_clutter.md)",
    )
    p.add_argument(
        "--robust",
        action="store_true",
        help="also evaluate the Table 1 methods on SeqGrasp-Robust-v0 (same trials) "
        "and write the drop from nominal (robustness_<protocol>.md)",
    )
    p.add_argument(
        "--unseen",
        action="store_true",
        help="also evaluate the Table 1 methods with targets from the held-out object "
        "set (same trials) and write the drop (unseen_<protocol>.md)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse to report a method with any trial that could not run (the "
        "paper profile always does)",
    )
    p.add_argument("--workers", type=int, default=2)
    p.add_argument(
        "--backend",
        choices=("pool", "ray"),
        default="pool",
        help="pool: local worker processes; ray: the same trials as Ray tasks (identical rows)",
    )
    p.add_argument(
        "--ray-address",
        default=None,
        help="Ray cluster for --backend ray (default: a local ray.init(num_cpus=workers))",
    )
    p.add_argument("--out", type=Path, default=Path("runs/tables"))
    p.add_argument("--no-progress", action="store_true")
    return p


def parse_overrides(overrides: list[str]) -> dict[str, Path]:
    """``NAME=PATH`` items; NAME is a registered method or a Table 2 variant."""
    from modex_policies.core.registry import get_method

    variants = {v.name for v in TABLE2}
    given = {}
    for item in overrides:
        name, sep, path = item.partition("=")
        if not sep or not path:
            raise ValueError(f"--checkpoint takes NAME=PATH, got {item!r}")
        given[name if name in variants else get_method(name).name] = Path(path)
    return given


def check_variant_checkpoint(variant: Variant, path: Path) -> None:
    """Refuse (ValueError naming the key) a checkpoint that is not the ablation its Table 2
    column names; a missing file is left to the column's *not available*."""
    from modex_policies.core.checkpoint import checkpoint_facts

    if not path.is_file():
        return
    known = checkpoint_facts(path)
    wrong = [
        f"{k} = {known[k]!r} (the column needs {v!r})"
        for k, v in variant.requires
        if k in known and known[k] != v
    ]
    if wrong:
        raise ValueError(
            f"{shown_path(path)} is not a {variant.title!r} checkpoint: " + "; ".join(wrong)
        )


def table2_checkpoints(overrides: list[str]) -> list[tuple[Variant, Path]]:
    """Table 2's columns with their checkpoints (an override replaces the shipped path), each
    checked to be the ablation its column names."""
    given = parse_overrides(overrides)
    out = [(v, given.get(v.name, REPO / v.checkpoint)) for v in TABLE2]
    for v, path in out:
        check_variant_checkpoint(v, path)
    return out


def checkpoints_for(methods, overrides: list[str]) -> dict[str, Path | None]:
    from modex_policies.core.registry import get_method

    given = parse_overrides(overrides)
    out = {}
    for m in methods:
        spec = get_method(m)  # unknown names fail here, listing the registered ones
        if spec.name in given:
            out[spec.name] = given[spec.name]
        elif spec.needs_checkpoint:
            shipped = SHIPPED.get(spec.name)
            out[spec.name] = (
                (REPO / shipped) if shipped else Path(f"<no shipped checkpoint for {m}>")
            )
        else:
            out[spec.name] = None
    return out


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    prof = PROFILES[args.profile]
    if args.clutter and (prof.sequences if args.sequences is None else args.sequences) < 1:
        print(
            "error: --clutter plays full sequences: give --sequences N (N >= 1; the "
            f"{args.profile} profile plays none)",
            file=sys.stderr,
        )
        return 2
    try:
        ckpts = checkpoints_for(args.methods, args.checkpoint) if 1 in args.tables else {}
        variants = table2_checkpoints(args.checkpoint) if 2 in args.tables else []
        base = EvalConfig(
            stages=tuple(args.stages),
            oppositions=tuple(args.oppositions),
            trials_per_os=args.trials or prof.trials_per_os,
            seeds=tuple(args.seeds or prof.seeds),
            workers=args.workers,
            backend=args.backend,
            ray_address=args.ray_address,
            show_progress=not args.no_progress,
        )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cfgs = {p: replace(base, protocol=p) for p in (args.protocols or prof.protocols)}
    cache = args.out / "cache"
    strict = prof.strict or args.strict

    def evaluate(*a, **kw) -> MethodResult:
        return refuse_if_invalid(evaluate_method(*a, **kw), strict)

    def sequences(*a, **kw) -> MethodResult:
        return refuse_if_invalid(evaluate_sequences(*a, **kw), strict)

    by_protocol = {
        p: [evaluate(m, c, cfg, cache) for m, c in ckpts.items()] for p, cfg in cfgs.items()
    }
    table2 = (
        {
            p: [evaluate(v.method, c, cfg, cache, name=v.name, title=v.title) for v, c in variants]
            for p, cfg in cfgs.items()
        }
        if variants
        else None
    )
    write_outputs(args.out, by_protocol, cfgs, args.profile, table2)
    if args.robust and ckpts:
        from seqgrasp_env.registration import ROBUST_ENV_ID

        for p, cfg in cfgs.items():
            rcfg = replace(cfg, env_id=ROBUST_ENV_ID)
            robust = [evaluate(m, c, rcfg, cache) for m, c in ckpts.items()]
            write_robustness(args.out, p, by_protocol[p], robust, cfg.stages, cfg.seeds)
            print((args.out / f"robustness_{p}.md").read_text())
    if args.unseen and ckpts:
        from seqgrasp_env.unseen import UNSEEN_NAMES

        for p, cfg in cfgs.items():
            # Both sides on the model with the mesh objects (it collides with libccd, see
            # seqgrasp_env/models/scene.py), so the drop is the objects', not the collider's.
            with_meshes = {**cfg.env_kwargs, "extra_objects": UNSEEN_NAMES}
            train = replace(cfg, env_kwargs=with_meshes)
            held_out = replace(cfg, env_kwargs={**with_meshes, "object_set": UNSEEN_NAMES})
            nominal = [evaluate(m, c, train, cache) for m, c in ckpts.items()]
            unseen = [evaluate(m, c, held_out, cache) for m, c in ckpts.items()]
            write_robustness(
                args.out,
                p,
                nominal,
                unseen,
                cfg.stages,
                cfg.seeds,
                kind="unseen",
                caption=UNSEEN_CAPTION,
            )
            print((args.out / f"unseen_{p}.md").read_text())
    n_seq = prof.sequences if args.sequences is None else args.sequences
    if n_seq > 0 and ckpts:
        seq_results = [
            sequences(m, c, base.seeds, n_seq, args.workers, cache) for m, c in ckpts.items()
        ]
        write_full_sequence(args.out, seq_results, base.seeds)
        print((args.out / "full_sequence.md").read_text())
        if args.clutter:
            clutter = [
                sequences(m, c, base.seeds, n_seq, args.workers, cache, scene="clutter")
                for m, c in ckpts.items()
            ]
            write_full_sequence(args.out, clutter, base.seeds, scene="clutter")
            print((args.out / "full_sequence_clutter.md").read_text())
    for p in cfgs:
        for t in ("table1", "table2"):
            if (args.out / f"{t}_{p}.md").exists():
                print((args.out / f"{t}_{p}.md").read_text())
    print(f"tables, failure breakdowns, plots, episodes.csv and manifest.json in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
