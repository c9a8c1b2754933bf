"""The frozen manifest: env defaults and packaged banks match it, differences are named."""

import csv
import json

import pytest

from seqgrasp_env.data.manifest import (
    check_manifest,
    episodes_path,
    load_manifest,
    manifest_id,
    manifest_path,
    software_stack,
    stack_notes,
)


def test_env_defaults_and_packaged_banks_match_the_manifest():
    # A change of an env default, of the physics or of a packaged bank must re-freeze the
    # manifest (python -m seqgrasp_env.data.manifest --write ...), which changes its id.
    assert check_manifest() == []


def test_episode_list_matches_the_dataset_summary():
    manifest = load_manifest()
    with open(episodes_path()) as f:
        rows = list(csv.DictReader(f))
    for stage in (1, 2, 3):
        sel = [r for r in rows if int(r["stage"]) == stage]
        frozen = manifest["dataset"][f"stage{stage}"]
        assert len(sel) == frozen["episodes"] > 0
        assert sum(int(r["success"]) for r in sel) == frozen["successes"]
        assert all(len(r["sha256"]) == 64 for r in sel)


def test_a_changed_default_is_named(tmp_path):
    manifest = json.loads(manifest_path().read_text())
    manifest["env"]["frame_skip"] += 1
    manifest["banks"]["evaluation"]["sha256"] = "0" * 64
    path = tmp_path / "manifest.json"
    path.write_text(json.dumps(manifest))
    problems = check_manifest(path=path)
    assert any(p.startswith("env.frame_skip:") for p in problems)
    assert any(p.startswith("banks.evaluation.sha256:") for p in problems)
    assert manifest_id(path) != manifest_id()


def test_bad_manifest_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_manifest(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_manifest(bad)
    bad.write_text(json.dumps({"version": 99}))
    with pytest.raises(ValueError, match="version 99"):
        load_manifest(bad)


def test_software_stack_names_the_running_versions():
    import mujoco
    import numpy as np

    stack = software_stack()
    assert stack["mujoco"] == mujoco.__version__
    assert stack["numpy"] == np.__version__
    assert stack["cpu"] and stack["python"].count(".") == 2


def test_a_different_collection_stack_is_a_note_not_a_difference(tmp_path):
    # Another MuJoCo changes single trials, not the frozen env or data: --check names it as a
    # note and still matches.
    manifest = json.loads(manifest_path().read_text())
    manifest["dataset"]["frozen_on"] = {**software_stack(), "mujoco": "0.0.1"}
    notes = stack_notes(manifest)
    assert len(notes) == 1 and "mujoco 0.0.1" in notes[0]
    manifest["dataset"]["frozen_on"] = software_stack()
    assert stack_notes(manifest) == []
    path = tmp_path / "manifest.json"
    path.write_text(json.dumps(manifest))
    assert check_manifest(path=path) == check_manifest()
