"""The benchmark version: what a result is comparable with.

A result is comparable with another when both were measured on the same frozen data and env
defaults (the manifest, whose id is its hash and which every checkpoint records) and under the
same protocol: the same trial specs (seeds, stages, OSes, trials, start histories) for both
protocol variants and both trial splits. ``seqgrasp_env/assets/benchmark.json`` names the
version (v1) with the manifest id and a digest of that protocol; every ``provenance.json`` and
the tables' manifest carry the version. A change of env defaults or of the protocol fails
``tests/test_benchmark_version.py`` until the file names a new version (v2) and its digests, so
results of two versions are never mixed in one table.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

from modex_policies.evaluation.protocol import TRIAL_SPLITS, EvalConfig, spec_id, trial_specs
from seqgrasp_env.data.manifest import assets_dir
from seqgrasp_env.protocol import PROTOCOLS

#: EvalConfig fields that say where and how fast trials run, not which trials: not protocol.
RUNTIME_FIELDS = ("workers", "backend", "num_envs", "ray_address", "torch_threads",
                  "show_progress", "strict", "env_kwargs")  # fmt: skip
#: EvalConfig fields that set how the evaluated policy acts, not which trials: not protocol
#: (a labelled variant's test-time settings; n_action_steps predates this list and stays in
#: v1's digest with its default, None).
POLICY_FIELDS = ("test_time",)


def benchmark_path() -> Path:
    return assets_dir() / "benchmark.json"


def benchmark_record(path: str | Path | None = None) -> dict[str, Any]:
    """The recorded version, manifest id and protocol digest."""
    path = Path(path) if path is not None else benchmark_path()
    record = json.loads(path.read_text())
    missing = {"version", "manifest", "protocol_sha256"} - set(record)
    if missing:
        raise ValueError(f"{path}: benchmark record lacks {sorted(missing)}")
    return record


def benchmark_version() -> str:
    return benchmark_record()["version"]


def protocol_definition() -> dict[str, Any]:
    """Everything that decides which trials a result is made of, as plain data."""
    defaults = {
        k: v
        for k, v in dataclasses.asdict(EvalConfig()).items()
        if k not in RUNTIME_FIELDS + POLICY_FIELDS
    }
    specs = {
        f"{protocol}/{split}": [
            spec_id(s) for s in trial_specs(EvalConfig(protocol=protocol, split=split))
        ]
        for protocol in PROTOCOLS
        for split in TRIAL_SPLITS
    }
    return {"defaults": defaults, "splits": TRIAL_SPLITS, "protocols": PROTOCOLS, "specs": specs}


def protocol_digest() -> str:
    blob = json.dumps(protocol_definition(), sort_keys=True, default=list).encode()
    return hashlib.sha256(blob).hexdigest()
