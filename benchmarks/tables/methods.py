"""The harness's columns: the paper's numbers, the methods of Table 1 and their shipped
checkpoints, the ablation variants of Table 2, the profiles, and the checkpoint overrides."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from modex_policies.core.registry import get_method
from modex_policies.core.shipped import CheckpointNotFound, checkpoint_path, default_checkpoint
from modex_policies.evaluation.cache import shown_path

#: Paper Table 1 (modex_paper.tex, tab:sim_sr_pen): success % (mean, std over 3 seeds; SeqDiffuser
#: has no std in the paper). The paper's evaluation draws stage-2/3 starts like our ``all``
#: protocol or ``feasible`` (it does not say, docs/reproduction.md), so both tables show it.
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
#: The shipped checkpoint of each Table 1 method, by its name in
#: :data:`modex_policies.core.shipped.SHIPPED_FILES` (found in the source tree's
#: ``checkpoints/`` or the installed ``seqgrasp-checkpoints``; a file found nowhere makes its
#: column "not available").
SHIPPED = {
    "modex-bc": "modex-bc",
    "modex": "modex",
    "bc-rnn": "bc-rnn",
    "ppo": "ppo",
    "seqdiffuser": "seqdiffuser",
}


@dataclass(frozen=True)
class Variant:
    """A Table 2 column: a registered method with a given checkpoint (a shipped checkpoint's
    name, or a path).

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
    #: test-time settings of a labelled variant (``EvalConfig.test_time``); none for Table 2
    test_time: tuple[tuple[str, Any], ...] = ()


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
        "modex-bc-no-history",
        (("method", "modex-bc"), ("use_history", False), ("use_os_conditioning", True)),
    ),
    Variant(
        "modex-bc-no-os",
        "w/o OS conditioning (ours)",
        "modex-bc",
        "modex-bc-no-os-conditioning",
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
        "modex-no-grasp",
        (("method", "modex"), *_BOTH_INPUTS, ("reward_without", "grasp")),
    ),
    Variant(
        "modex-no-maintain",
        "DPPO w/o r_maintain",
        "modex",
        "modex-no-maintain",
        (("method", "modex"), *_BOTH_INPUTS, ("reward_without", "maintain")),
    ),
)
#: Labelled variants (beyond the paper): a Table 1 method's own file with one test-time setting
#: changed, each shown beside its method's column, never in its place (issue 39). BC-RNN's
#: robomimic rollout zeroes the LSTM state every 10 steps, which puts a 4-9 cm jump into the
#: commanded pose; ``window`` re-runs the LSTM over the last 10 steps at every step.
#: SeqDiffuser's MuJoCo ranking of 32 sampled grasps is ours, not the paper's; ``first`` sends
#: the first sample to the planner (one step toward the paper's generator + planner).
VARIANTS: tuple[Variant, ...] = (
    Variant(
        "bc-rnn-window",
        "BC-RNN, LSTM over the last 10 steps",
        "bc-rnn",
        SHIPPED["bc-rnn"],
        (("method", "bc-rnn"),),
        (("rollout", "window"),),
    ),
    Variant(
        "seqdiffuser-first",
        "SeqDiffuser, first sample unranked",
        "seqdiffuser",
        SHIPPED["seqdiffuser"],
        (("method", "seqdiffuser"),),
        (("rank_candidates", False),),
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


@dataclass(frozen=True)
class Profile:
    trials_per_os: int
    seeds: tuple[int, ...]
    protocols: tuple[str, ...]
    sequences: int  # full-sequence trials per seed (modex_policies/evaluation/sequences.py)
    # Strict: a method with any trial that could not run (no start state, an exception) gets
    # no rate in the tables, only the listing of those trials (the protocol's strict rule).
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


def parse_overrides(overrides: list[str]) -> dict[str, Path]:
    """``NAME=PATH`` items; NAME is a registered method or a Table 2 variant, PATH a file or a
    shipped checkpoint's name."""

    variants = {v.name for v in TABLE2 + VARIANTS}
    given = {}
    for item in overrides:
        name, sep, path = item.partition("=")
        if not sep or not path:
            raise ValueError(f"--checkpoint takes NAME=PATH, got {item!r}")
        try:
            file = checkpoint_path(path)
        except CheckpointNotFound as e:
            raise ValueError(f"--checkpoint {item}: {e}") from None
        given[name if name in variants else get_method(name).name] = file
    return given


def _default(spec: str) -> Path:
    """A column's shipped checkpoint (a path that does not exist where it is found nowhere)."""
    try:
        return default_checkpoint(spec)
    except CheckpointNotFound as e:  # an override folder that is no folder
        raise ValueError(str(e)) from None


def check_overrides(overrides: list[str], methods, tables, variants: list[Variant] = ()) -> None:
    """Refuse (ValueError naming NAME and PATH) a ``--checkpoint NAME=PATH`` whose file does
    not exist, or whose NAME is no column of this run (not among ``methods``, nor a Table 2
    column when Table 2 is asked for): an explicit checkpoint is never silently left out."""
    given = parse_overrides(overrides)
    columns = {get_method(m).name for m in methods}
    columns |= {v.name for v in TABLE2} if 2 in tables else set()
    # a chosen labelled variant runs its method's file: both names are columns
    columns |= {n for v in variants for n in (v.name, v.method)}
    for name, path in given.items():
        if name not in columns:
            raise ValueError(
                f"--checkpoint {name}={path}: {name} is no column of this run (methods: "
                f"{', '.join(sorted(columns)) or 'none'})"
            )
        if not path.is_file():
            raise ValueError(f"--checkpoint {name}={path}: {path} does not exist")


def check_variant_checkpoint(variant: Variant, path: Path) -> None:
    """Refuse (ValueError naming the key) a checkpoint that is not the ablation its Table 2
    column names; a missing file is left to the column's *not available*."""
    from modex_policies.core.checkpoint import checkpoint_facts  # imports torch: only when used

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
    out = [(v, given.get(v.name) or _default(v.checkpoint)) for v in TABLE2]
    for v, path in out:
        check_variant_checkpoint(v, path)
    return out


def variant_base_name(v: Variant) -> str:
    """The cell name of a labelled variant's method column (its file, settings as trained)."""
    return f"{v.name}-base"


def chosen_variants(names) -> list[Variant]:
    """The labelled variants ``names`` (``"all"``: every one); an unknown or missing name is a
    ValueError listing the variants."""
    known = {v.name: v for v in VARIANTS}
    unknown = [n for n in names if n != "all" and n not in known]
    if not names or unknown:
        raise ValueError(
            f"--variants {' '.join(unknown) or '(none given)'}: name labelled variants "
            f"({', '.join(known)}) or all"
        )
    return [v for v in VARIANTS if "all" in names or v.name in names]


def variant_checkpoints(overrides: list[str], chosen: list[Variant]) -> list[tuple[Variant, Path]]:
    """The ``chosen`` labelled variants (:func:`chosen_variants`) with their files: the
    variant's own override, else its method's, else the method's shipped file; each checked to
    be of its method."""
    given = parse_overrides(overrides)
    out = [(v, given.get(v.name) or given.get(v.method) or _default(v.checkpoint)) for v in chosen]
    for v, path in out:
        check_variant_checkpoint(v, path)
    return out


def checkpoints_for(methods, overrides: list[str]) -> dict[str, Path | None]:

    given = parse_overrides(overrides)
    out = {}
    for m in methods:
        spec = get_method(m)  # unknown names fail here, listing the registered ones
        if spec.name in given:
            out[spec.name] = given[spec.name]
        elif spec.needs_checkpoint:
            shipped = SHIPPED.get(spec.name)
            out[spec.name] = (
                _default(shipped) if shipped else Path(f"<no shipped checkpoint for {m}>")
            )
        else:
            out[spec.name] = None
    return out
