"""The row cache of the benchmark harness: one JSON-lines file per method and key, rows matched
to trials by their spec, so an interrupted run resumes with the trials it lacks and a change of
anything a row depends on starts a new file instead of mixing results.

The key hashes the method, the checkpoint's sha256, the manifest, the start-state bank, the env
options, the protocol, the software stack and :func:`row_code_digest`: the bytes of every file
of this project that the trial runners really import (:func:`row_code_files` walks the import
graph from :data:`ROW_ROOTS`, the registered methods' policy modules and the registered envs'
entry points with ``ast``, lazy imports inside functions included), so an edit to a trainer,
a table writer, a test or the docs keeps every cached row and an edit to the env or a policy
does not.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import os
import subprocess
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

import seqgrasp_env  # registers the envs (registered_roots reads their entry points)
from modex_policies.core.registry import BUILTIN_PACKAGES, get_method, methods
from modex_policies.core.shipped import missing_hint
from modex_policies.evaluation.protocol import EvalConfig, spec_id
from modex_policies.evaluation.results import provenance
from seqgrasp_env.data.manifest import manifest_id, sha256_file, software_stack

REPO = Path(__file__).resolve().parents[2]
CACHE_FORMAT = 1
#: The project's own top-level packages: the import graph is followed inside these only.
PROJECT_PACKAGES = ("seqgrasp_env", "modex_policies", "baselines", "benchmarks")
#: Where the code that produces rows starts: the stage-trial runners, the full-sequence runner
#: (the selection benchmark plays its plans there: a plan is in its trials' specs, which key
#: the rows, so the planner is not row code) and the checkpoint loader. The registered methods
#: and envs are added by :func:`registered_roots` (imported by name, not by an import).
ROW_ROOTS = (
    "modex_policies.evaluation.runners",
    "modex_policies.evaluation.sequences",
    "modex_policies.core.checkpoint",
)


@dataclass
class MethodResult:
    """One method (or Table 2 variant) under one protocol: its rows, or why it has none."""

    method: str
    title: str
    checkpoint: str | None
    status: str = "ok"  # ok | failed | not available | not evaluated | refused
    name: str = ""  # the row's key in its table (Table 2 variants share a method); "" = method
    wall_s: float = 0.0  # seconds this run spent evaluating it (0 when every trial was cached)
    error: str = ""
    rows: list[dict[str, Any]] = field(default_factory=list)
    #: What the tables say about the column's checkpoint(s) (trained_on_manifest, cameras,
    #: action_steps, checkpoints), when read from a results folder rather than from the files
    #: (a published second training seed's file need not be on disk); empty: read the file.
    facts: dict[str, Any] = field(default_factory=dict)
    #: Test-time settings the column ran with (``EvalConfig.test_time``: a labelled variant).
    test_time: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.name = self.name or self.method


# ---------------------------------------------------------------------------- provenance
def package_commit() -> str:
    """The repository's commit; with uncommitted changes to tracked files, ``+dirty-<hash of
    the diff>``; ``unknown`` outside git. Provenance only (written to ``manifest.json``): the
    cache key uses :func:`row_code_digest`, so a commit that touches only docs, tests or the
    table layout keeps every cached row."""
    try:
        head = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        diff = subprocess.run(
            ["git", "-C", str(REPO), "diff", "HEAD"], capture_output=True, check=True
        ).stdout
        return head + (f"+dirty-{hashlib.sha256(diff).hexdigest()[:12]}" if diff else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


#: The code a cached row depends on: the env, the expert, every policy and baseline, the trial
#: runner (modex_policies.core) and the sequence / selection runners. The rest of benchmarks/
#: (this file's tables and plots), tests/ and docs/ format or check rows and never change one.


def module_file(name: str, root: Path = REPO) -> Path | None:
    """The file of project module ``name`` under ``root`` (``a/b.py`` or ``a/b/__init__.py``);
    None for a module outside the project (the standard library, a dependency)."""
    if name.split(".")[0] not in PROJECT_PACKAGES:
        return None
    base = root.joinpath(*name.split("."))
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.is_file():
            return f
    return None


def imported_names(path: Path, module: str) -> set[str]:
    """Every module name ``path`` (module ``module``) imports, anywhere in the file: ``import
    a.b`` gives ``a.b``; ``from a import b`` gives ``a`` and ``a.b`` (``b`` may be a module);
    relative imports are resolved against ``module``."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_bytes(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module or ""
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    return names


def _with_parents(name: str) -> list[str]:
    """``a.b.c`` -> ``a``, ``a.b``, ``a.b.c``: importing a module runs its packages too."""
    parts = name.split(".")
    return [".".join(parts[: i + 1]) for i in range(len(parts))]


def row_code_modules(roots: Iterable[str], root: Path = REPO) -> dict[str, Path]:
    """``{module: file}`` of every project module reachable from ``roots`` by imports."""
    found: dict[str, Path] = {}
    todo = [p for r in roots for p in _with_parents(r)]
    while todo:
        name = todo.pop()
        if name in found:
            continue
        f = module_file(name, root)
        if f is None:
            continue
        found[name] = f
        todo += [p for n in imported_names(f, name) for p in _with_parents(n)]
    return found


def _data_files(folder: Path) -> list[Path]:
    """The non-Python files a package folder holds (its data: banks, assets, JSON tables,
    native sources), also in sub-folders that are not packages themselves."""
    out = []
    for f in sorted(folder.iterdir()):
        if f.is_dir() and f.name != "__pycache__" and not (f / "__init__.py").exists():
            out += _data_files(f)
        elif f.is_file() and f.suffix not in (".py", ".pyc", ".pyo", ".so"):
            out.append(f)
    return out


def registered_roots() -> tuple[str, ...]:
    """Modules the runners import by name (not by an import statement): the registries'
    packages, every registered method's policy class and every registered env's entry points,
    those inside this project."""
    names = [*BUILTIN_PACKAGES, *(m.policy_class.partition(":")[0] for m in methods().values())]
    for spec in gymnasium.registry.values():
        names += [e.partition(":")[0] for e in (spec.entry_point, spec.vector_entry_point)
                  if isinstance(e, str)]  # fmt: skip
    # A user's method or env outside this project is not part of the project's row code.
    names = [n for n in names if n.split(".")[0] in PROJECT_PACKAGES]
    return tuple(names)


def row_code_files(root: Path = REPO, roots: Iterable[str] | None = None) -> list[Path]:
    """Every file a cached row depends on: the project modules reachable from ``roots`` (default
    :data:`ROW_ROOTS` and :func:`registered_roots`) and the data files of their packages."""
    roots = (*ROW_ROOTS, *registered_roots()) if roots is None else tuple(roots)
    missing = [r for r in roots if module_file(r, root) is None]
    if missing:
        raise FileNotFoundError(f"row code {', '.join(missing)} missing under {root}")
    modules = row_code_modules(roots, root)
    files = set(modules.values())
    for f in list(files):
        if f.name == "__init__.py":
            files.update(_data_files(f.parent))
    return sorted(files)


def row_code_digest(root: Path = REPO, roots: Iterable[str] | None = None) -> str:
    """sha256 of the path and bytes of every file of :func:`row_code_files` (paths from
    ``root``), read from the working tree, so uncommitted edits count and it works outside git
    too."""
    h = hashlib.sha256()
    for f in row_code_files(root, roots):
        h.update(str(f.relative_to(root)).encode() + b"\0")
        h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()[:16]


def package_context() -> dict[str, Any]:
    """What every cached row depends on: the cache format, the manifest (env defaults, data,
    banks), the package version, the digest of the code that produces rows and the software
    stack (a row computed with another MuJoCo, NumPy, torch or CPU may differ trial by trial)."""
    return {
        "cache_format": CACHE_FORMAT,
        "manifest": manifest_id(),
        "seqgrasp_version": seqgrasp_env.__version__,
        "row_code": row_code_digest(),
        "software": software_stack(),
    }


def run_context(cfg: EvalConfig) -> dict[str, Any]:
    """Everything a cached stage-trial row depends on besides the method and its trial spec."""

    return {
        **package_context(),
        "bank_sha256": provenance(cfg)["bank_sha256"],
        "protocol": cfg.protocol,
        "env_id": cfg.env_id,
        "horizon": cfg.horizon,
        "env_kwargs": {k: str(v) for k, v in cfg.env_kwargs.items()},
        # the policy's test-time settings, only when set (so the keys of every run without
        # them, the published ones included, stay what they were)
        **({"n_action_steps": cfg.n_action_steps} if cfg.n_action_steps is not None else {}),
        **({"test_time": [list(p) for p in cfg.test_time]} if cfg.test_time else {}),
    }


def cache_key(method: str, checkpoint_sha: str, context: dict[str, Any]) -> str:
    blob = json.dumps({"method": method, "checkpoint": checkpoint_sha, **context}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def read_cache(path: Path, key=None) -> dict[str, dict[str, Any]]:
    """Rows of a cache file by spec id (``key(row)``, default :func:`spec_id`); a torn last
    line (a kill mid-write) is skipped."""
    key = key or spec_id
    rows: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # only the last line can be torn: it is written again
        rows[key(row)] = row
    return rows


class CacheWriter:
    """Appends one JSON row per line, flushed and fsynced, so a SIGKILL loses at most the
    trials still running."""

    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        # A torn last line would glue onto the next row: start on a fresh line.
        if path.exists() and path.stat().st_size and not path.read_bytes().endswith(b"\n"):
            with open(path, "ab") as f:
                f.write(b"\n")
        self.file = open(path, "a")

    def __call__(self, row: dict[str, Any]) -> None:
        self.file.write(json.dumps(_jsonable(row), sort_keys=True) + "\n")
        self.file.flush()
        os.fsync(self.file.fileno())

    def close(self) -> None:
        self.file.close()


def _jsonable(row: dict[str, Any]) -> dict[str, Any]:
    return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in row.items()}


def policy_factory(method: str, checkpoint: Path | None):
    """A picklable factory of the method's policy (and its registry entry)."""
    from modex_policies.core.checkpoint import load_policy  # imports torch: only when used

    spec = get_method(method)
    if checkpoint is None:
        if spec.needs_checkpoint:
            raise ValueError(f"method {method!r} needs a checkpoint")
        return spec, spec.load_class()
    loaded = load_policy(checkpoint)  # fail fast with the checkpoint's own message
    if loaded.method != spec.name:
        raise ValueError(f"{checkpoint} holds method {loaded.method!r}, not {spec.name!r}")
    return spec, functools.partial(load_policy, checkpoint)


def shown_path(path: Path) -> str:
    """A path as the tables print it: relative to the repository when inside it, so a
    committed table names no machine's folders."""
    try:
        return str(Path(path).resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def cached_evaluation(
    method: str,
    checkpoint: Path | None,
    what: str,
    context: dict[str, Any],
    specs: list,
    key,
    run,
    cache_dir: Path,
    log=print,
    name: str = "",
    title: str = "",
) -> MethodResult:
    """One method's rows for ``specs``, from its cache file where present, running the rest
    with ``run(factory, todo, on_row)``; ``key(spec or row)`` matches rows to specs and
    ``context`` (with the checkpoint's sha256) names the cache file. A missing checkpoint makes
    the result *not available*, any exception *failed*."""
    title = title or get_method(method).title
    result = MethodResult(method, title, None if checkpoint is None else str(checkpoint), name=name)
    if checkpoint is not None and not checkpoint.exists():
        result.status, result.error = (
            "not available",
            f"checkpoint {shown_path(checkpoint)} missing{missing_hint(checkpoint)}",
        )
        return result
    try:
        _, factory = policy_factory(method, checkpoint)
        ckpt_sha = "none" if checkpoint is None else sha256_file(checkpoint)
        tag = f"{context['kind']}-" if "kind" in context else ""
        path = cache_dir / f"{method}-{tag}{cache_key(method, ckpt_sha, context)}.jsonl"
        cached = read_cache(path, key)
        # A trial that could not run may have failed for a passing cause (a worker killed, a
        # file briefly missing): it runs again, its new row read back in place of the old.
        retried = [sp for sp in specs if not cached.get(key(sp), {}).get("valid", True)]
        todo = [sp for sp in specs if key(sp) not in cached or sp in retried]
        log(
            f"{title} ({what}): {len(specs) - len(todo)} of {len(specs)} trials cached, "
            f"{len(todo)} to run"
            + (f" ({len(retried)} that could not run last time)" if retried else "")
        )
        if todo:
            writer = CacheWriter(path)
            t0 = time.perf_counter()
            try:
                run(factory, todo, writer)
            finally:
                writer.close()
                result.wall_s = time.perf_counter() - t0
            log(f"{title} ({what}): {len(todo)} trials in {result.wall_s:.0f} s")
            cached = read_cache(path, key)
        result.rows = [cached[key(sp)] for sp in specs]
    except Exception as e:  # noqa: BLE001 - one failing method must not stop the table
        result.status, result.error = "failed", f"{type(e).__name__}: {e}"
        log(f"{title} ({what}) FAILED: {result.error}")
    return result


def checkpoint_trained_on(path: Path | None) -> str | None:
    """The checkpoint's ``trained_on_manifest`` (``None`` without a readable checkpoint)."""
    # Inside the function: the checkpoint module imports torch.
    from modex_policies.core.checkpoint import (  # imports torch: only when used
        CheckpointError,
        trained_on_manifest,
    )

    if path is None or not path.exists():
        return None
    try:
        return trained_on_manifest(path)
    except (CheckpointError, ValueError):
        return None
