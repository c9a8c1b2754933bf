"""benchmarks.training_seeds: mean and std over training seeds from evaluation folders, and
refusals of folders that do not belong together."""

import json

import numpy as np
import pytest

from benchmarks import training_seeds


def _eval_folder(path, rates, protocol="feasible"):
    """A minimal modex_policies.evaluate output: rates[stage - 1][eval seed]."""
    path.mkdir(parents=True)
    metrics = {
        f"eval/stage{s}/seed{e}/success_rate": rates[s - 1][e]
        for s in (1, 2, 3)
        for e in range(len(rates[0]))
    }
    (path / "metrics.json").write_text(json.dumps(metrics))
    (path / "provenance.json").write_text(
        json.dumps(
            {
                "protocol": protocol,
                "bank_sha256": "ab",
                "manifest": "m1",
                "seeds": [0, 1],
                "start_seed": 100000,
                "trials_per_os": 20,
            }
        )
    )
    return path


def test_mean_and_std_over_training_seeds(tmp_path, capsys):
    a = _eval_folder(tmp_path / "a", [[0.8, 0.6], [0.5, 0.3], [0.2, 0.0]])
    b = _eval_folder(tmp_path / "b", [[0.6, 0.6], [0.1, 0.3], [0.2, 0.2]])
    agg = training_seeds.aggregate([training_seeds.load_run(a), training_seeds.load_run(b)])
    np.testing.assert_allclose(agg["per_run"][:, 0], [0.7, 0.6])
    np.testing.assert_allclose(agg["mean"][:3], [0.65, 0.3, 0.15])
    np.testing.assert_allclose(agg["std_training"][:3], [0.05, 0.1, 0.05])
    np.testing.assert_allclose(agg["std_cells"][0], np.std([0.8, 0.6, 0.6, 0.6]))
    # The average row: the mean over stages of each (run, eval seed) cell, then as above.
    np.testing.assert_allclose(agg["per_run"][:, 3], [(0.7 + 0.4 + 0.1) / 3, (0.6 + 0.2 + 0.2) / 3])
    out = tmp_path / "t.md"
    assert training_seeds.main([str(a), str(b), "--out", str(out)]) == 0
    assert "**65.00 +- 5.00**" in out.read_text()


def test_folders_that_do_not_belong_together_are_refused(tmp_path, capsys):
    a = _eval_folder(tmp_path / "a", [[0.8, 0.6]] * 3)
    other = _eval_folder(tmp_path / "o", [[0.8, 0.6]] * 3, protocol="all")
    assert training_seeds.main([str(a), str(other)]) == 2
    assert "another protocol" in capsys.readouterr().err
    assert training_seeds.main([str(a), str(a)]) == 2
    assert "twice" in capsys.readouterr().err
    assert training_seeds.main([str(a)]) == 2
    assert "at least two" in capsys.readouterr().err
    assert training_seeds.main([str(a), str(tmp_path / "missing")]) == 2
    assert "metrics.json missing" in capsys.readouterr().err
    (tmp_path / "a" / "metrics.json").write_text("{")
    with pytest.raises(ValueError, match="corrupt"):
        training_seeds.load_run(a)
