"""Automatic OS and grasp-order selection: feasibility, rates, the cloud estimator,
the benchmark's planning."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from modex_policies.selection.perception import ObjectEstimator, Surveyor, cloud_features
from modex_policies.selection.selector import (
    FixedSequenceSelector,
    RandomSelector,
    RateSelector,
    SuccessRates,
    feasible_completions,
    feasible_next,
    is_feasible,
)
from seqgrasp_env.objects import OBJECT_NAMES, get_object
from seqgrasp_env.protocol import FEASIBLE_STAGE3


def test_feasible_next_follows_the_hand():
    assert sorted(feasible_next([])) == ["f1", "f2", "f3", "f4"]
    assert "f4" not in feasible_next(["f3"])  # the ring twice
    assert "f3" not in feasible_next(["f4"])
    assert feasible_next(["f1", "f3"]) == []  # f2 after f1 and f3, f4 after f3: none left
    assert set(feasible_next(["f2", "f1"])) == {"f3", "f4"}
    assert not is_feasible(["f2"], "f2")  # never an OS twice
    assert feasible_completions(["f2", "f1"]) == [("f3",), ("f4",)]


SELECTORS = [RateSelector(), RandomSelector(3), FixedSequenceSelector(("f2", "f1", "f3"))]


@pytest.mark.parametrize("selector", SELECTORS, ids=lambda s: s.name)
def test_selectors_never_return_an_infeasible_plan(selector):
    rng = np.random.default_rng(0)
    for _ in range(60):
        objs = list(rng.choice(OBJECT_NAMES, size=int(rng.integers(3, 6)), replace=False))
        plan = selector.plan(objs)
        assert plan.sequence in FEASIBLE_STAGE3
        assert len(set(plan.order)) == 3 and all(0 <= i < len(objs) for i in plan.order)
        hist = list(plan.sequence[:1])  # re-planning from a partial history stays feasible
        if isinstance(selector, FixedSequenceSelector) and hist != ["f2"]:
            continue
        tail = selector.plan(objs[:2], hist)
        assert (*hist, *tail.sequence) in FEASIBLE_STAGE3 and len(tail.order) == 2


def test_selector_refuses_bad_input():
    sel = RateSelector()
    with pytest.raises(ValueError, match="only 2 candidate"):
        sel.plan(["box_m", "sphere_s"])
    with pytest.raises(ValueError, match="not a prefix of a feasible"):
        sel.plan(["box_m"], ["f1", "f3"])
    with pytest.raises(ValueError, match="already in the grasp history"):
        sel.plan(["box_m"], ["f1", "f1"])
    with pytest.raises(ValueError, match="not a feasible sequence"):
        FixedSequenceSelector(("f1", "f3", "f2"))
    with pytest.raises(ValueError, match="unknown object"):
        SuccessRates.from_records([([], "f1", "teapot", True)])


def test_rates_shrink_object_to_kind_to_pair():
    recs = [([], "f1", "sphere_s", True)] * 8 + [([], "f1", "box_m", False)] * 8
    r = SuccessRates.from_records(recs)
    assert r.rate([], "f2") == pytest.approx(0.5)  # no data: the prior
    pair = r.rate([], "f1")
    assert pair == pytest.approx((8 + 4 * 0.5) / (16 + 4))
    assert (
        r.rate([], "f1", "sphere_s") > r.rate([], "f1", "sphere_m") > pair
    )  # kind informs an unseen size
    assert r.rate([], "f1", "box_m") < r.rate([], "f1", "box_s") < pair


def test_rate_selector_assigns_objects_to_the_stages_they_succeed_at():
    # f2 -> f1 fails with cylinders and works with spheres; the third grasp always works.
    recs = []
    for seq in FEASIBLE_STAGE3:
        for k in range(3):
            for obj in ("sphere_m", "cylinder_m", "box_m"):
                ok = not (seq[:2] == ("f2", "f1") and k == 1 and obj == "cylinder_m")
                good_seq = seq[:2] == ("f2", "f1")
                recs += [(list(seq[:k]), seq[k], obj, ok and (good_seq or k == 0))] * 6
    rates = SuccessRates.from_records(recs)
    plan = RateSelector(rates).plan(["cylinder_m", "sphere_m", "box_m"])
    assert plan.sequence[:2] == ("f2", "f1")
    assert plan.order[1] != 0  # the cylinder is not the f1 grasp after f2
    best = max(
        itertools.product(itertools.permutations(range(3)), FEASIBLE_STAGE3),
        key=lambda c: rates.sequence_rate(
            c[1], [["cylinder_m", "sphere_m", "box_m"][i] for i in c[0]]
        ),
    )
    assert plan.score == pytest.approx(
        rates.sequence_rate(best[1], [["cylinder_m", "sphere_m", "box_m"][i] for i in best[0]])
    )


def test_rates_file_round_trip_and_errors(tmp_path):
    r = SuccessRates.from_records([([], "f1", "box_m", True), (["f1"], "f2", "sphere_s", False)])
    r.save(tmp_path / "r.json")
    back = SuccessRates.load(tmp_path / "r.json")
    assert back.counts == r.counts and back.rate(["f1"], "f2", "sphere_s") == r.rate(
        ["f1"], "f2", "sphere_s"
    )
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt JSON"):
        SuccessRates.load(tmp_path / "bad.json")
    (tmp_path / "foreign.json").write_text(json.dumps({"kind": "something else"}))
    with pytest.raises(ValueError, match="not a SeqGrasp success-rate file"):
        SuccessRates.load(tmp_path / "foreign.json")
    with pytest.raises(FileNotFoundError, match="modex_policies.selection.fit"):
        SuccessRates.load(tmp_path / "missing.json")
    d = json.loads((tmp_path / "r.json").read_text())
    d["counts"]["f1"] = [5, 2]  # more successes than trials
    (tmp_path / "edited.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="damaged.*0 <= successes <= trials"):
        SuccessRates.load(tmp_path / "edited.json")
    del d["kinds"]
    (tmp_path / "partial.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"lacks \['kinds'\]"):
        SuccessRates.load(tmp_path / "partial.json")


def test_plan_score_is_the_product_of_the_stage_rates():
    recs = (
        [([], "f2", "sphere_m", True)] * 6
        + [(["f2"], "f1", "box_m", True)] * 3
        + [(["f2"], "f1", "box_m", False)] * 1
        + [(["f2", "f1"], "f3", "cylinder_m", False)] * 2
    )
    r = SuccessRates.from_records(recs)
    # f2 with sphere_m: pair (6+2)/(6+4) = 0.8, kind = (6 + 4*0.8)/10 = 0.92, object the same
    # shrink again: (6 + 4*0.92)/10 = 0.968
    assert r.rate([], "f2", "sphere_m") == pytest.approx(0.968)
    p2 = r.rate(["f2"], "f1", "box_m")
    pair = (3 + 2) / (4 + 4)
    kind = (3 + 4 * pair) / 8
    assert p2 == pytest.approx((3 + 4 * kind) / 8)
    p3 = r.rate(["f2", "f1"], "f3", "cylinder_m")
    assert r.sequence_rate(
        ("f2", "f1", "f3"), ["sphere_m", "box_m", "cylinder_m"]
    ) == pytest.approx(0.968 * p2 * p3)


def test_shipped_rates_cover_every_feasible_sequence():
    r = SuccessRates.load()
    for seq in FEASIBLE_STAGE3:
        for k in range(3):
            assert r.counts["->".join(seq[: k + 1])][1] >= 20, seq[: k + 1]  # measured, not prior
    assert r.best_fixed_sequence() in FEASIBLE_STAGE3


def test_cloud_features_refuse_bad_clouds():
    with pytest.raises(ValueError, match=r"shape \(M, 3\)"):
        cloud_features(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="NaN"):
        cloud_features(np.full((10, 3), np.nan))
    with pytest.raises(ValueError, match="distinct points"):
        cloud_features(np.zeros((512, 3)))


def test_estimator_names_objects_from_their_clouds():
    est = ObjectEstimator.fit_from_env(clouds_per_object=3)
    surveyor = Surveyor()
    try:
        names = [
            est.estimate(surveyor.cloud(o, 123_000 + 7 * i)).name
            for i, o in enumerate(OBJECT_NAMES)
        ]
    finally:
        surveyor.close()
    truth = list(OBJECT_NAMES)
    kinds = np.mean([get_object(a).kind == get_object(b).kind for a, b in zip(names, truth)])
    exact = np.mean([a == b for a, b in zip(names, truth)])
    assert kinds == 1.0 and exact >= 0.9, list(zip(truth, names))


def test_selection_benchmark_plans_share_objects_and_are_feasible():
    from benchmarks.selection import draw_objects, plan_trials
    from modex_policies.evaluation.stats import paired_bootstrap as paired_difference

    est = ObjectEstimator.fit_from_env(clouds_per_object=2)
    specs, records = plan_trials([0], 3, est, SuccessRates.load())
    assert [len(v) for v in specs.values()] == [3, 3, 3]
    for t in range(3):
        objs = draw_objects(specs["selector"][t].env_seed)
        assert len(set(objs)) == 3 and records[t]["objects"] == objs
        for arm, sp in specs.items():
            assert sorted(sp[t].targets.split(">")) == sorted(objs), arm
            assert tuple(sp[t].sequence.split(">")) in FEASIBLE_STAGE3
            assert sp[t].env_seed == specs["selector"][t].env_seed  # paired by trial
    d = paired_difference([True, True, False, False], [False, True, False, True])
    assert d["diff"] == pytest.approx(0.0) and d["lo"] < 0 < d["hi"]
    assert paired_difference([True] * 5, [False] * 5)["lo"] == pytest.approx(100.0)


def test_selection_seeds_stay_out_of_the_estimator_fit_range():
    from benchmarks.selection import main

    with pytest.raises(SystemExit, match="must be in 0..9"):
        main(["--seeds", "10", "--out", "/tmp/never-written"])


def test_the_harness_runs_the_selection_and_the_rows_rebuild_its_report(tmp_path, capsys):
    """``--selection expert``: three arms as cells of kind ``selection`` whose rows carry the
    objects and their estimates; published and rebuilt, the report reads as the live one."""
    import json

    from benchmarks import tables
    from benchmarks.tables.publish import PublishCommand, publish
    from benchmarks.tables.rebuild import rebuild
    from benchmarks.tables.store import RUN_FILE, read_run

    out = tmp_path / "run"
    args = ["--tables", "1", "--methods", "expert", "--stages", "1", "--oppositions", "f1",
            "--trials", "1", "--seeds", "0", "--workers", "1", "--no-progress",
            "--selection", "expert", "--selection-per-seed", "2", "--out", str(out)]  # fmt: skip
    assert tables.main(args) == 0
    live = (out / "selection_expert.md").read_text()
    assert "best fixed sequence" in live and "| 2 |" in live
    record, rows = read_run(out)
    arms = sorted(c["protocol"] for c in record["cells"] if c["kind"] == "selection")
    assert arms == ["fixed", "random", "selector"]
    sel = rows[("selection", "selector", "expert")]
    assert len(sel) == 2 and all(len(r["objects"]) == 3 == len(r["estimated"]) for r in sel)
    fixed = {r["sequence"] for r in rows[("selection", "fixed", "expert")]}
    assert len(fixed) == 1  # one fixed sequence for every trial
    publish(PublishCommand(out, tmp_path / "v1", "r"))
    rebuild(tmp_path / "v1", tmp_path / "t")
    rebuilt = (tmp_path / "t" / "selection_expert.md").read_text().rstrip("\n").split("\n\n")
    assert rebuilt[-1].startswith("Rows: ") and rebuilt[-1].count("Expert (privileged)") == 1
    assert "\n\n".join(rebuilt[:-1]) + "\n" == live.rstrip("\n") + "\n"
    assert json.loads((out / RUN_FILE).read_text())["benchmark"] == "v1"
    assert tables.main([*args[:-1], str(tmp_path / "bad"), "--seeds", "10"]) == 2
    assert "0..9" in capsys.readouterr().err
