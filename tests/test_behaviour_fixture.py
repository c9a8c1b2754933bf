"""A refactor keeps behaviour: the fixture's runs reproduce their recorded outputs exactly.

The runs and what is compared are described in ``tests/behaviour_fixture.py``. A change that
alters an output on purpose regenerates the fixture (``python tests/behaviour_fixture.py
--write``) and says in its commit what changed and why.
"""

import difflib

import behaviour_fixture as fx
import pytest


def test_fixture_runs_reproduce_their_recorded_outputs(tmp_path):
    recorded_fingerprint = (fx.GOLDEN / "numerics_fingerprint.txt").read_text().strip()
    if fx.numerics_fingerprint() != recorded_fingerprint:
        pytest.skip(
            "this machine's torch/MuJoCo kernels compute differently from the machine that "
            "recorded the fixture (numerics fingerprint differs): regenerate it here with "
            "`python tests/behaviour_fixture.py --write` before a refactor, then compare"
        )
    produced = fx.produce(tmp_path)
    recorded = {p.name: p.read_text() for p in fx.GOLDEN.iterdir() if p.suffix != ".txt"}
    recorded |= {p.name: p.read_text() for p in fx.GOLDEN.glob("*.policy.txt")}
    assert sorted(produced) == sorted(recorded)
    changed = [name for name in produced if produced[name] != recorded[name]]
    diffs = [
        "".join(difflib.unified_diff(recorded[n].splitlines(True), produced[n].splitlines(True),
                                     f"recorded/{n}", f"produced/{n}", n=0))[:2000]
        for n in changed
    ]  # fmt: skip
    assert not changed, "outputs changed:\n" + "\n".join(diffs)
