"""The benchmark version names what results are comparable with: a change of the frozen data,
the env defaults or the protocol's trials must come with a new version."""

import json

import pytest

from modex_policies.evaluation import benchmark as bm
from modex_policies.evaluation.protocol import EvalConfig
from seqgrasp_env.data.manifest import manifest_id


def test_the_recorded_version_matches_the_manifest_and_the_protocol():
    record = bm.benchmark_record()
    assert record["version"] == "v1"
    assert record["manifest"] == manifest_id(), (
        "the frozen manifest changed: name a new benchmark version in "
        "seqgrasp_env/assets/benchmark.json with the new manifest id"
    )
    assert record["protocol_sha256"] == bm.protocol_digest(), (
        "the evaluation protocol's trials changed: name a new benchmark version in "
        f"seqgrasp_env/assets/benchmark.json with protocol_sha256 {bm.protocol_digest()}"
    )


def test_a_change_of_the_protocol_changes_its_digest(monkeypatch):
    before = bm.protocol_digest()
    monkeypatch.setattr(bm, "EvalConfig", lambda **kw: EvalConfig(**{"trials_per_os": 19, **kw}))
    assert bm.protocol_digest() != before


def test_runtime_options_are_not_protocol():
    defaults = bm.protocol_definition()["defaults"]
    assert not set(bm.RUNTIME_FIELDS) & set(defaults)
    assert {"trials_per_os", "seeds", "start_seed", "bank", "split"} <= set(defaults)


def test_a_record_without_its_fields_is_refused(tmp_path):
    path = tmp_path / "benchmark.json"
    path.write_text(json.dumps({"version": "v1"}))
    with pytest.raises(ValueError, match="lacks"):
        bm.benchmark_record(path)
