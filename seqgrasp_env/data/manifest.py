"""The frozen manifest: env defaults, dataset, banks, in a file of the repository that every
later result names.

``seqgrasp_env/assets/manifest.json`` records

* ``env``: what ``gym.make("SeqGrasp-v0")`` builds: registration kwargs and horizon, the default
  config dataclasses (scene incl. arm actuation and OSC gains, reward, point cloud, placement),
  MuJoCo options and model sizes, and a digest of the compiled model's physical arrays;
* ``banks``: the sha256 of the packaged training and evaluation init-state banks;
* ``dataset``: per stage the episode count, successes and a digest over (file name, sha256) of
  every episode file of the collection it was frozen from, plus the code commit that collected it;
* ``episodes``: the name of the episode-spec list beside it (``manifest_episodes.csv``: stage,
  job, object, OS, history, seed, success, steps, sha256 per episode file).

Its id (:func:`manifest_id`, the first 12 hex digits of the file's sha256) is written into every
evaluation and training output. ``--check`` compares the env, the packaged banks and (with
``--dataset``) a local collection against the manifest and exits 1 naming every difference;
``tests/test_manifest.py`` runs the env and bank checks, so a change of an env default or of a
packaged bank cannot land without re-freezing (``--write``), which changes the id.

    python -m seqgrasp_env.data.manifest --check [--dataset data/demos]
    python -m seqgrasp_env.data.manifest --write --dataset data/demos
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import platform
import subprocess
import sys
from dataclasses import dataclass
from importlib import metadata, resources
from pathlib import Path

import gymnasium as gym
import numpy as np
import tyro

from seqgrasp_env.bank import default_bank_path, default_eval_bank_path
from seqgrasp_env.data import episode_files as ef
from seqgrasp_env.npzio import atomic_write_bytes

MANIFEST_VERSION = 1
#: Model arrays whose values define the physics (rounded before hashing, so the digest does not
#: depend on float printing or on MuJoCo fields unrelated to the dynamics).
_MODEL_ARRAYS = (
    "body_mass",
    "body_inertia",
    "body_pos",
    "body_quat",
    "geom_type",
    "geom_size",
    "geom_friction",
    "geom_pos",
    "geom_quat",
    "geom_condim",
    "geom_contype",
    "geom_conaffinity",
    "jnt_type",
    "jnt_range",
    "dof_damping",
    "dof_armature",
    "dof_frictionloss",
    "actuator_gainprm",
    "actuator_biasprm",
    "actuator_ctrlrange",
)
_OPT_FIELDS = (
    "timestep",
    "iterations",
    "ls_iterations",
    "solver",
    "cone",
    "impratio",
    "integrator",
    "gravity",
    "tolerance",
    "noslip_iterations",
    "disableflags",
    "enableflags",
)


def assets_dir() -> Path:
    return Path(str(resources.files("seqgrasp_env") / "assets"))


def manifest_path() -> Path:
    return assets_dir() / "manifest.json"


def episodes_path() -> Path:
    return assets_dir() / "manifest_episodes.csv"


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _plain(value):
    """JSON-able form of config values (tuples -> lists, numpy -> python)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def model_digest(model) -> str:
    h = hashlib.sha256()
    for name in _MODEL_ARRAYS:
        arr = np.asarray(getattr(model, name), dtype=np.float64)
        h.update(name.encode())
        h.update(np.round(arr, 9).tobytes())
    return h.hexdigest()[:16]


def env_defaults() -> dict:
    """What ``gym.make("SeqGrasp-v0")`` builds, as plain JSON-able values (the id is
    registered by seqgrasp_env/__init__, which importing this module ran)."""
    env = gym.make("SeqGrasp-v0")
    try:
        base = env.unwrapped
        m = base.model
        return {
            "id": env.spec.id,
            "max_episode_steps": env.spec.max_episode_steps,
            "kwargs": _plain(dict(env.spec.kwargs)),
            "frame_skip": base.frame_skip,
            "dt": base.dt,
            "point_cloud": base.use_point_cloud,
            "scene": _plain(dataclasses.asdict(base.physics.scene_config)),
            "reward": _plain(dataclasses.asdict(base.reward_config)),
            "point_cloud_config": _plain(dataclasses.asdict(base.sensor.config)),
            "placement": _plain(dataclasses.asdict(base.task.placement)),
            "mujoco_options": {
                f: _plain(np.asarray(getattr(m.opt, f)).tolist()) for f in _OPT_FIELDS
            },
            "model_sizes": {k: int(getattr(m, k)) for k in ("nq", "nv", "nu", "nbody", "ngeom")},
            "model_digest": model_digest(m),
        }
    finally:
        env.close()


def episode_rows(root: str | Path) -> list[dict]:
    """One row per episode file of a collection folder (the episode-spec list)."""
    rows = []
    for stage in (1, 2, 3):
        for f in ef.stage_files(root, stage):
            head = ef.read_header(f)
            rows.append(
                {
                    "stage": stage,
                    "job": f.stem,
                    "object": str(head["object"]),
                    "opposition": str(head["opposition"]),
                    "history": ef.format_sequence(
                        str(h) for h in np.atleast_1d(head["history"]) if str(h)
                    ),
                    "seed": int(head["seed"]),
                    "success": int(bool(head["success"])),
                    "sha256": sha256_file(f),
                }
            )
    return rows


def dataset_summary(rows: list[dict]) -> dict:
    out = {}
    for stage in (1, 2, 3):
        sel = [r for r in rows if r["stage"] == stage]
        h = hashlib.sha256("".join(f"{r['job']} {r['sha256']}\n" for r in sel).encode())
        out[f"stage{stage}"] = {
            "episodes": len(sel),
            "successes": sum(r["success"] for r in sel),
            "digest": h.hexdigest()[:16],
        }
    return out


def bank_hashes() -> dict:
    return {
        name: {"file": p.name, "sha256": sha256_file(p) if p.exists() else None}
        for name, p in (("training", default_bank_path()), ("evaluation", default_eval_bank_path()))
    }


#: Packages whose version can change a trial's outcome: a measured example, six stage-2 expert
#: episodes of the first paper-size collection (mujoco 4.0.1, another machine) that fail here,
#: at the same commit, with mujoco 4.1.0, and one of them succeeds again with 4.0.1 on this CPU.
_STACK_PACKAGES = ("mujoco", "numpy", "torch")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def software_stack() -> dict[str, str]:
    """What the numbers were computed with besides the code: Python, the packages that set the
    floating-point path (MuJoCo, NumPy, torch) and the CPU. Contact-rich episodes are chaotic, so
    two stacks can disagree on single trials with identical code, seeds and start states."""
    stack = {"python": platform.python_version(), "machine": platform.machine(), "cpu": cpu_model()}
    for name in _STACK_PACKAGES:
        try:
            stack[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            stack[name] = "not installed"
    return stack


def stack_notes(manifest: dict) -> list[str]:
    """Where the running stack differs from the one the manifest's data was collected on (not
    differences of the frozen content: the same env and data give trial-level deviations only)."""
    frozen = manifest.get("dataset", {}).get("frozen_on")
    if not frozen:
        return []
    now = software_stack()
    return [
        f"frozen (freeze.sh runs on the collecting machine) with {k} {frozen[k]}, running "
        f"{now.get(k)}: single expert and policy outcomes may differ"
        for k in sorted(frozen)
        if now.get(k) != frozen[k]
    ]


def _git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def load_manifest(path: str | Path | None = None) -> dict:
    path = Path(path) if path is not None else manifest_path()
    if not path.exists():
        raise ValueError(
            f"manifest {path} does not exist; freeze one with "
            "`python -m seqgrasp_env.data.manifest --write --dataset data/demos`"
        )
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"manifest {path} is not valid JSON: {e}") from e
    if data.get("version") != MANIFEST_VERSION:
        raise ValueError(
            f"manifest {path} has version {data.get('version')!r}, expected {MANIFEST_VERSION}"
        )
    return data


def manifest_id(path: str | Path | None = None) -> str:
    """Short id of the manifest file (first 12 hex digits of its sha256); "none" without one."""
    path = Path(path) if path is not None else manifest_path()
    return sha256_file(path)[:12] if path.exists() else "none"


def write_manifest(dataset: str | Path, collected_at: str | None = None) -> dict:
    """Freeze: write manifest.json and manifest_episodes.csv (atomically) from the current env,
    the packaged banks and the collection folder ``dataset``."""
    rows = episode_rows(dataset)
    if not rows:
        raise ValueError(f"no episode files under {dataset}")
    manifest = {
        "version": MANIFEST_VERSION,
        "env": env_defaults(),
        "banks": bank_hashes(),
        "dataset": {
            "source": str(dataset),
            "collected_with_commit": collected_at or _git_commit(),
            "frozen_on": software_stack(),
            **dataset_summary(rows),
        },
        "episodes": episodes_path().name,
    }
    buf = io.StringIO()
    writer = csv.DictWriter(buf, list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(episodes_path(), buf.getvalue().encode())
    atomic_write_bytes(
        manifest_path(), (json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode()
    )
    return manifest


def _diff(path: str, want, have, out: list[str]) -> None:
    if isinstance(want, dict) and isinstance(have, dict):
        for k in sorted(set(want) | set(have)):
            _diff(f"{path}.{k}", want.get(k), have.get(k), out)
    elif want != have:
        out.append(f"{path}: manifest {want!r}, now {have!r}")


def check_manifest(dataset: str | Path | None = None, path: str | Path | None = None) -> list[str]:
    """Differences between the manifest and the env / packaged banks / ``dataset`` (if given)."""
    manifest = load_manifest(path)
    problems: list[str] = []
    _diff("env", manifest["env"], env_defaults(), problems)
    _diff("banks", manifest["banks"], bank_hashes(), problems)
    if dataset is not None:
        frozen = {k: v for k, v in manifest["dataset"].items() if k.startswith("stage")}
        _diff("dataset", frozen, dataset_summary(episode_rows(dataset)), problems)
    return problems


@dataclass(frozen=True)
class ManifestConfig:
    """Check or write the frozen manifest (one of --check, --write)."""

    check: bool = False
    """compare the env, packaged banks and --dataset (if given) with it; exit 1 if they differ"""
    write: bool = False
    """re-freeze the manifest from the current env, banks and --dataset"""
    dataset: str | None = None
    """collection folder (data/demos)"""
    collected_at: str | None = None
    """with --write: the commit that collected the data (default HEAD)"""

    def __post_init__(self) -> None:
        if self.check == self.write:
            raise ValueError("give one of --check or --write")
        if self.write and self.dataset is None:
            raise ValueError("--write needs --dataset")


def main(argv=None) -> int:
    args = tyro.cli(ManifestConfig, args=argv, prog="python -m seqgrasp_env.data.manifest")
    try:
        if args.write:
            write_manifest(args.dataset, args.collected_at)
            print(f"wrote {manifest_path()} (id {manifest_id()}) and {episodes_path()}")
            return 0
        problems = check_manifest(args.dataset)
        notes = stack_notes(load_manifest())
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for p in problems:
        print(p)
    for n in notes:
        print(f"note: {n}")
    print(
        f"manifest {manifest_id()}: "
        + ("matches" if not problems else f"{len(problems)} difference(s)")
    )
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
