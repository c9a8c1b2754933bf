"""``python -m benchmarks.tables``: the paper's Table 1 (per-stage success of every method) in one
command, on the method registry and the paper's evaluation protocol.

    python -m benchmarks.tables                  # quick: shipped checkpoints, 2 trials/OS/stage
    python -m benchmarks.tables --profile paper  # 4 OS x 3 stages x 20 trials x 3 seeds, both
    python -m benchmarks.tables --methods expert modex-bc \
        --checkpoint modex-bc=runs/x/policy.safetensors

Every method runs on the very same trial specs (env seeds, stage-2/3 histories and start
states: :func:`modex_policies.evaluation.protocol.trial_specs`), through the shared trial runner.

**Cache.** Each trial's row is appended (flushed and fsynced) to
``OUT/cache/<method>-<key>.jsonl`` as it finishes, where ``key`` hashes the method, the
checkpoint's sha256, the manifest id (env defaults, data and banks), the start-state bank's
sha256, the env options, the protocol and the digest of the code that produces rows
(:func:`modex_policies.evaluation.cache.row_code_digest`: the files the trial runners really
import, found by walking their import graph, so not docs, tests, trainers or these tables);
rows are matched to trials by their spec. An interrupted run (even SIGKILL) resumes with the
trials it lacks; a re-run with
one more method evaluates only that method; a change of any key component starts a new cache
file instead of mixing results.

**Failure isolation.** A method whose checkpoint is missing is listed as *not available*; one
that raises (at load or in a worker) is listed as *failed* with its error; the others complete.

**Outputs** (``OUT/``): ``reports/<column>_<protocol>/`` (each column's rows as a standalone
evaluation report: summary.md, metrics.json, episodes.csv),
``table1_<protocol>.{md,csv,tex}`` (mean +- std over seeds, the best method on the policy
observation per row in bold (not the expert or SeqDiffuser, which read
privileged inputs), the paper's number beside ours, Wilson 95 % intervals in the CSV and
Markdown), ``failures_<protocol>.md`` (per method and stage: could not run, no feasible grasp,
planner failure, held object dropped, target not lifted, lifted in hand but not 10 cm / not
held), ``heatmap_<protocol>.png`` (per-OS success), ``bars_<protocol>.png`` (per stage),
``commands_all.md`` (protocol ``all``: stages 2-3 split into commands that can and cannot be
done after the start's history, :mod:`benchmarks.all_protocol_split`), ``episodes.csv`` (every
trial of every method), ``manifest.json`` (what it ran on), and the run's cells in the results
format, ``run.json`` and ``rows.jsonl.gz`` (every stage, robustness, unseen and full-sequence
trial; :mod:`benchmarks.tables.store`).

**Results folder.** ``python -m benchmarks.tables.publish OUT --into results/v1 --name RUN
--training-seed K`` adds a run's rows to the committed results; ``python -m benchmarks.tables
--from-results results/v1`` rebuilds every table from those rows alone, running nothing
(:mod:`benchmarks.tables.rebuild`; schema in ``results/README.md``). A column published for
several training seeds shows their mean, the std over evaluation seeds and, in brackets, the
std over training seeds.

**Table 2** (``--tables 1 2``, the default): the paper's ablation columns (:data:`TABLE2`),
written as ``table2_<protocol>.{md,csv,tex}``; a variant whose checkpoint is not shipped is
listed as *not available*.

**Backends**: local worker processes (``--backend pool``, default) or Ray tasks
(``--backend ray``: a local ``ray.init(num_cpus=workers)``, or ``--ray-address`` for a
cluster). Trials are seeded per trial, so both give identical rows for the same specs.

**Full sequence** (``--sequences N`` per seed; paper profile 20): every Table 1 method through
whole 3-object episodes of SeqGrasp-Sequence-v0 (:mod:`modex_policies.evaluation.sequences`),
written as ``full_sequence.{md,csv}`` (% ending with >= 1, 2, 3 objects grasped), cached the
same way; ``--clutter`` adds the same trials in the clutter scene (all three objects on the
table from the start) for the methods that do not read the partial cloud
(``full_sequence_clutter.{md,csv}``).

**Robustness** (``--robust``): the Table 1 methods again on SeqGrasp-Robust-v0
(:mod:`seqgrasp_env.robustness`: depth noise, dropout, camera error, mass and friction, action
latency, seeded per trial), the same trial specs, written as ``robustness_<protocol>.{md,csv}``
with the drop from nominal per method and stage.

**Unseen objects** (``--unseen``): the Table 1 methods with every target drawn from the
held-out set (:mod:`seqgrasp_env.unseen`), the same trial specs and start states, written as
``unseen_<protocol>.{md,csv}`` with the drop from the training objects.

The README video: ``python -m benchmarks.sequence_video``.

The package: :mod:`~benchmarks.tables.methods` (columns, profiles, checkpoints),
:mod:`~benchmarks.tables.harness` (one method through the cache),
:mod:`~benchmarks.tables.table_writers`, :mod:`~benchmarks.tables.extra_tables`,
:mod:`~benchmarks.tables.failures`, :mod:`~benchmarks.tables.plots`,
:mod:`~benchmarks.tables.outputs` and :mod:`~benchmarks.tables.cli` (the command line).
"""

from benchmarks.tables.cli import TablesCommand, main

__all__ = ["TablesCommand", "main"]
