"""``python -m benchmarks.tables`` / ``seqgrasp-bench``: the command line (tyro, from
:class:`TablesCommand`) and the sweep it runs."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Literal

import tyro

from benchmarks.selection import MAX_SEEDS as SELECTION_MAX_SEEDS
from benchmarks.selection import run_selection, selection_report
from benchmarks.tables.extra_tables import UNSEEN_CAPTION, write_full_sequence, write_robustness
from benchmarks.tables.harness import (
    evaluate_method,
    evaluate_sequences,
    invalid_rows,
    refuse_if_invalid,
)
from benchmarks.tables.methods import (
    DEFAULT_METHODS,
    PROFILES,
    check_overrides,
    checkpoints_for,
    chosen_variants,
    table2_checkpoints,
    variant_base_name,
    variant_checkpoints,
)
from benchmarks.tables.outputs import write_outputs
from benchmarks.tables.rebuild import rebuild
from benchmarks.tables.store import ROWS_FILE, RUN_FILE, Cell, write_run
from modex_policies.core.registry import get_method
from modex_policies.evaluation.cache import MethodResult, package_commit
from modex_policies.evaluation.cli import RunOptions
from modex_policies.evaluation.guards import EXIT_INVALID, check_writable
from modex_policies.evaluation.protocol import EvalConfig
from seqgrasp_env.npzio import atomic_write_bytes
from seqgrasp_env.opposition import os_names
from seqgrasp_env.outputs import OutputBusyError, OutputLock
from seqgrasp_env.registration import ROBUST_ENV_ID
from seqgrasp_env.unseen import UNSEEN_NAMES

Protocol = Literal["feasible", "all"]


@dataclass(kw_only=True)
class TablesCommand(RunOptions):
    """The paper's Table 1 (per-stage success of every method) in one command, on the method
    registry and the paper's evaluation protocol."""

    profile: Literal["quick", "paper"] = "quick"
    """quick: 2 trials per OS and stage, one seed, feasible; paper: the paper's protocol
    (20 trials x 3 seeds, feasible + all, strict)."""
    methods: tuple[str, ...] = DEFAULT_METHODS
    """Registered method names (default: the paper's columns and the ceiling)."""
    checkpoint: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """NAME=PATH: use PATH for method or Table 2 variant NAME instead of the shipped
    checkpoint (repeatable)."""
    protocol: Annotated[tuple[Protocol, ...] | None, tyro.conf.arg(aliases=("--protocols",))] = None
    """Protocols to run (default: the profile's)."""
    stages: tuple[int, ...] = (1, 2, 3)
    """Grasp stages to evaluate."""
    oppositions: tuple[str, ...] = tuple(os_names())
    """OSes to evaluate."""
    seeds: tuple[int, ...] | None = None
    """Evaluation seeds (default: the profile's)."""
    trials: int | None = None
    """Trials per OS per stage per seed (default: the profile's)."""
    tables: tuple[Literal[1, 2], ...] = (1, 2)
    """Which tables (2: the ablation variants; unshipped ones are listed as not available);
    --tables with no number runs none (e.g. a --selection run of its own)."""
    sequences: int | None = None
    """Full-sequence trials (SeqGrasp-Sequence-v0) per seed for the Table 1 methods; 0: none
    (profile default: quick 0, paper 20)."""
    clutter: bool = False
    """Also run the full sequences in the clutter scene (all three objects on the table at
    reset) for the methods that do not read the partial cloud (full_sequence_clutter.md)."""
    robust: bool = False
    """Also evaluate the Table 1 methods on SeqGrasp-Robust-v0 (same trials) and write the drop
    from nominal (robustness_<protocol>.md)."""
    unseen: bool = False
    """Also evaluate the Table 1 methods with targets from the held-out object set (same
    trials) and write the drop (unseen_<protocol>.md)."""
    variants: tuple[str, ...] | None = None
    """Also evaluate these labelled variants (beyond the paper; 'all' for every one:
    bc-rnn-window, BC-RNN re-running its LSTM over the last 10 steps; seqdiffuser-first,
    SeqDiffuser's first sample unranked), each beside its method's column with the same file
    (variants_<protocol>.md)."""
    selection: tuple[str, ...] | None = None
    """Methods whose plans are compared in full-sequence mode: the OS and grasp-order
    selector against a random valid plan and the best fixed sequence (benchmarks.selection,
    on the run's evaluation seeds; selection_<method>.md), e.g. expert modex."""
    selection_per_seed: int = 70
    """Selection sequences per seed and arm (3 x 70 >= 200)."""
    backend: Literal["pool", "ray"] = "pool"
    """pool: local worker processes; ray: the same trials as Ray tasks (identical rows)."""
    out: Path = Path("runs/tables")
    """Output folder (tables, failure breakdowns, plots, episodes.csv, manifest.json, cache/);
    with --from-results, where the rebuilt tables go (default FROM_RESULTS/tables)."""
    from_results: Path | None = None
    """A results folder (results/v1): rebuild every table from its committed per-trial rows,
    running nothing (the evaluation options are not used)."""

    def __post_init__(self) -> None:
        if self.trials is not None and self.trials < 1:
            raise ValueError(f"--trials must be >= 1 (trials per OS per stage), got {self.trials}")
        if self.sequences is not None and self.sequences < 0:
            raise ValueError(f"--sequences must be >= 0 (0: none), got {self.sequences}")
        if not 1 <= self.selection_per_seed < 1000:
            raise ValueError(
                f"--selection-per-seed must be in 1..999 (the seed block), got "
                f"{self.selection_per_seed}"
            )


class Sweep:
    """One harness run: the command, its protocols' configs and the cached evaluations."""

    def __init__(
        self, cmd: TablesCommand, base: EvalConfig, ckpts: dict, variants: list, labelled=()
    ):
        prof = PROFILES[cmd.profile]
        self.cmd, self.base, self.ckpts, self.variants = cmd, base, ckpts, variants
        self.labelled = list(labelled)  # (Variant, file) of the labelled variants
        # the --selection methods' files
        self.selection_ckpts = checkpoints_for(cmd.selection or (), list(cmd.checkpoint))
        self.cfgs = {p: replace(base, protocol=p) for p in (cmd.protocol or prof.protocols)}
        self.cache = cmd.out / "cache"
        self.strict = prof.strict or cmd.strict
        self.n_seq = prof.sequences if cmd.sequences is None else cmd.sequences
        self.invalid: list[str] = []  # "column (what): k of n" of every column with such trials
        self.cells: list[Cell] = []  # every (kind, protocol, result) for run.json / rows.jsonl.gz
        self.commit = package_commit()  # the code the trials ran with, read before any ran

    def _checked(self, result: MethodResult, what: str) -> MethodResult:
        result = refuse_if_invalid(result, self.strict)
        bad = invalid_rows(result)
        if bad:
            self.invalid.append(f"{result.title} ({what}): {len(bad)} of {len(result.rows)}")
        return result

    def evaluate(self, m, c, cfg: EvalConfig, what: str = "", kind="stage", **kw) -> MethodResult:
        result = self._checked(evaluate_method(m, c, cfg, self.cache, **kw), cfg.protocol + what)
        self.cells.append((kind, cfg.protocol, result))
        return result

    def sequences(self, m, c, **kw) -> MethodResult:
        seeds, workers = self.base.seeds, self.cmd.workers
        result = evaluate_sequences(m, c, seeds, self.n_seq, workers, self.cache, **kw)
        scene = kw.get("scene", "sequential")
        self.cells.append(
            ("sequence" if scene == "sequential" else f"sequence-{scene}", "", result)
        )
        return self._checked(result, f"full sequence, {scene}")

    def tables(self) -> None:
        """Table 1 and Table 2 under every protocol, and the files beside them."""
        by_protocol = {
            p: [self.evaluate(m, c, cfg) for m, c in self.ckpts.items()]
            for p, cfg in self.cfgs.items()
        }
        table2 = None
        if self.variants:
            table2 = {
                p: [
                    self.evaluate(v.method, c, cfg, name=v.name, title=v.title)
                    for v, c in self.variants
                ]
                for p, cfg in self.cfgs.items()
            }
        labelled = None
        if self.labelled:
            labelled = {p: self.beside(cfg) for p, cfg in self.cfgs.items()}
        write_outputs(self.cmd.out, by_protocol, self.cfgs, self.cmd.profile, table2, labelled)
        self.by_protocol = by_protocol

    def beside(self, cfg: EvalConfig) -> list[MethodResult]:
        """Each labelled variant's method column (the same file, settings as trained), then the
        variant. The method column is a cell of its own (``<variant>-base``), so the variants
        table always compares one file with itself, whatever Table 1 publishes for the
        method (its cached trials are Table 1's when the file is)."""
        columns = []
        for v, c in self.labelled:
            base = variant_base_name(v)
            columns.append(
                self.evaluate(v.method, c, cfg, name=base, title=get_method(v.method).title)
            )
            with_setting = replace(cfg, test_time=v.test_time)
            columns.append(self.evaluate(v.method, c, with_setting, name=v.name, title=v.title))
        return columns

    def robustness(self) -> None:
        out = self.cmd.out
        for p, cfg in self.cfgs.items():
            rcfg = replace(cfg, env_id=ROBUST_ENV_ID)
            robust = [
                self.evaluate(m, c, rcfg, ", robust", kind="robust") for m, c in self.ckpts.items()
            ]
            write_robustness(out, p, self.by_protocol[p], robust, cfg.stages, cfg.seeds)
            print((out / f"robustness_{p}.md").read_text())

    def unseen(self) -> None:
        out = self.cmd.out
        for p, cfg in self.cfgs.items():
            # Both sides on the model with the mesh objects (it collides with libccd, see
            # seqgrasp_env/models/scene.py), so the drop is the objects', not the collider's.
            with_meshes = {**cfg.env_kwargs, "extra_objects": UNSEEN_NAMES}
            train = replace(cfg, env_kwargs=with_meshes)
            held_out = replace(cfg, env_kwargs={**with_meshes, "object_set": UNSEEN_NAMES})
            nominal = [
                self.evaluate(m, c, train, kind="unseen-nominal") for m, c in self.ckpts.items()
            ]
            unseen = [
                self.evaluate(m, c, held_out, ", unseen", kind="unseen")
                for m, c in self.ckpts.items()
            ]
            write_robustness(
                out, p, nominal, unseen, cfg.stages, cfg.seeds, kind="unseen",
                caption=UNSEEN_CAPTION,
            )  # fmt: skip
            print((out / f"unseen_{p}.md").read_text())

    def selections(self) -> None:
        """Each --selection method's three arms (cells of kind ``selection``, the arm in the
        protocol field) and its report."""
        for m, c in self.selection_ckpts.items():
            results, _, _ = run_selection(
                m, c, self.base.seeds, self.cmd.selection_per_seed, self.cmd.workers, self.cache
            )
            for arm, r in results.items():
                self.cells.append(("selection", arm, self._checked(r, f"selection, {arm}")))
            title = next(iter(results.values())).title
            text = selection_report(title, results, self.base.seeds)
            atomic_write_bytes(self.cmd.out / f"selection_{m}.md", text.encode())
            print(text)

    def run(self) -> None:
        """Every table the command asks for, then the tables printed."""
        cmd = self.cmd
        self.tables()
        if cmd.robust and self.ckpts:
            self.robustness()
        if cmd.unseen and self.ckpts:
            self.unseen()
        if self.n_seq > 0 and self.ckpts:
            self.full_sequences()
        if self.selection_ckpts:
            self.selections()
        for p in self.cfgs:
            for t in ("table1", "table2", "variants"):
                if (cmd.out / f"{t}_{p}.md").exists():
                    print((cmd.out / f"{t}_{p}.md").read_text())
        tables = {"table1": list(self.ckpts), "table2": [v.name for v, _ in self.variants]}
        if self.labelled:
            tables["variants"] = [
                n for v, _ in self.labelled for n in (variant_base_name(v), v.name)
            ]
        manifest = json.loads((cmd.out / "manifest.json").read_text())
        write_run(cmd.out, self.cells, {**manifest, "commit": self.commit}, tables)
        print(
            f"tables, failure breakdowns, plots, episodes.csv, manifest.json and the run's rows "
            f"({RUN_FILE}, {ROWS_FILE}: python -m benchmarks.tables.publish) in {cmd.out}"
        )

    def full_sequences(self) -> None:
        out, seeds = self.cmd.out, self.base.seeds
        write_full_sequence(out, [self.sequences(m, c) for m, c in self.ckpts.items()], seeds)
        print((out / "full_sequence.md").read_text())
        if self.cmd.clutter:
            clutter = [self.sequences(m, c, scene="clutter") for m, c in self.ckpts.items()]
            write_full_sequence(out, clutter, seeds, scene="clutter")
            print((out / "full_sequence_clutter.md").read_text())


def prepare(cmd: TablesCommand) -> Sweep:
    """The sweep of a command; ValueError for bad input (unknown method, wrong checkpoint)."""
    prof = PROFILES[cmd.profile]
    if cmd.clutter and (prof.sequences if cmd.sequences is None else cmd.sequences) < 1:
        raise ValueError(
            "--clutter plays full sequences: give --sequences N (N >= 1; the "
            f"{cmd.profile} profile plays none)"
        )
    columns = (*(cmd.methods if 1 in cmd.tables else ()), *(cmd.selection or ()))
    # names checked first: --variants naming none is an error
    chosen = chosen_variants(cmd.variants) if cmd.variants is not None else []
    if cmd.selection is not None and not cmd.selection:
        raise ValueError("--selection: name the methods whose plans are compared (e.g. expert)")
    if cmd.selection and cmd.split != "evaluation":
        raise ValueError(
            "--selection plays the selection's own evaluation trials (env seeds from 400000); "
            "it has no development split"
        )
    check_overrides(list(cmd.checkpoint), columns, cmd.tables, chosen)
    seeds = prof.seeds if cmd.seeds is None else tuple(cmd.seeds)
    if cmd.selection and not all(0 <= s < SELECTION_MAX_SEEDS for s in seeds):
        raise ValueError(
            f"--selection runs on evaluation seeds 0..{SELECTION_MAX_SEEDS - 1} (larger ones "
            f"reach the object estimator's fit range), got {seeds}"
        )
    ckpts = checkpoints_for(cmd.methods, list(cmd.checkpoint)) if 1 in cmd.tables else {}
    variants = table2_checkpoints(list(cmd.checkpoint)) if 2 in cmd.tables else []
    labelled = variant_checkpoints(list(cmd.checkpoint), chosen)
    base = EvalConfig(
        stages=tuple(cmd.stages),
        oppositions=tuple(cmd.oppositions),
        trials_per_os=prof.trials_per_os if cmd.trials is None else cmd.trials,
        seeds=prof.seeds if cmd.seeds is None else tuple(cmd.seeds),
        workers=cmd.workers,
        backend=cmd.backend,
        ray_address=cmd.ray_address,
        show_progress=cmd.show_progress,
        split=cmd.split,
    )
    return Sweep(cmd, base, ckpts, variants, labelled)


def run(cmd: TablesCommand) -> int:
    """Run the sweep and print its tables; the exit status (1: columns with trials that could
    not run, after every column is done, unless --allow-invalid; 2: bad input, an output that
    cannot be written or is busy included, all found before the first trial)."""
    if cmd.from_results is not None:
        return run_rebuild(cmd)
    try:
        check_writable(cmd.out, "folder", "--out")
        sweep = prepare(cmd)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        with OutputLock(cmd.out):  # a second run into this folder is refused, not mixed in
            sweep.run()
    except OutputBusyError as e:
        print(f"error: --out {e}", file=sys.stderr)
        return 2
    if sweep.invalid and not cmd.allow_invalid:
        print(
            "error: trials could not run in " + "; ".join(sweep.invalid) + " (failures in every "
            "rate, listed in the failures files); --allow-invalid accepts such a run",
            file=sys.stderr,
        )
        return EXIT_INVALID
    return 0


def run_rebuild(cmd: TablesCommand) -> int:
    """``--from-results``: the tables of a results folder from its rows (2: unreadable)."""
    out = cmd.out if cmd.out != Path("runs/tables") else cmd.from_results / "tables"
    try:
        check_writable(out, "folder", "--out")
        written = rebuild(cmd.from_results, out)
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{len(written)} files rebuilt from {cmd.from_results} into {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(tyro.cli(TablesCommand, args=argv, prog="python -m benchmarks.tables"))
