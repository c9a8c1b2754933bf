"""The package code keeps the shape a reader can follow: small modules and functions, no import
cycles, lazy imports only where they keep a heavy dependency out of a light import, no repeated
blocks, no issue numbers in the code (history lives in git and docs/changelog.md).

All checks are static (``ast`` over the source), so they cost a second or two; the duplicate
check runs pylint's similarity checker, six lines minimum.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("seqgrasp_env", "modex_policies", "baselines", "benchmarks")
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 60
#: Third-party packages heavy or optional enough that a light module imports them lazily.
HEAVY = {
    "torch", "ray", "ompl", "matplotlib", "minari", "h5py", "imageio", "safetensors",
    "stable_baselines3", "tensorboard", "dm_control", "dm_env", "diffusers", "scipy", "trimesh",
    "mujoco",  # a native library: `import seqgrasp_env` registers the envs without loading it
}  # fmt: skip


@cache
def modules() -> dict[str, Path]:
    """{dotted module name: file} of every package module."""
    found = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


@cache
def tree(name: str) -> ast.Module:
    return ast.parse(modules()[name].read_text())


def _type_checking_nodes(mod: ast.Module) -> set[int]:
    """ids of import nodes under ``if TYPE_CHECKING:`` (never executed)."""
    skip = set()
    for node in ast.walk(mod):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for n in ast.walk(node)}
    return skip


def _resolve(name: str, node: ast.ImportFrom | ast.Import) -> list[str]:
    """The imported names as dotted module names (``from a import b`` -> ``a.b`` if a module)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:
        pkg = name.split(".")
        is_pkg = modules()[name].name == "__init__.py"
        anchor = pkg if is_pkg else pkg[:-1]
        anchor = anchor[: len(anchor) - (node.level - 1)]
        base = ".".join([*anchor, base] if base else anchor)
    out = []
    for alias in node.names:
        sub = f"{base}.{alias.name}"
        out.append(sub if sub in modules() else base)
    return out


@cache
def imports(name: str) -> tuple[tuple[str, bool, int], ...]:
    """(imported module, inside a function, line) of every executed import of a module."""
    mod = tree(name)
    skip = _type_checking_nodes(mod)
    in_function = set()
    for node in ast.walk(mod):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            in_function |= {id(n) for n in ast.walk(node)}
    found = []
    for node in ast.walk(mod):
        if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in skip:
            for target in _resolve(name, node):
                found.append((target, id(node) in in_function, node.lineno))
    return tuple(found)


def project_edges(name: str, lazy: bool | None = None) -> set[str]:
    """Project modules ``name`` imports (``lazy``: only in-function / only top-level / both)."""
    return {
        t for t, inside, _ in imports(name) if t in modules() and lazy in (None, inside)
    }  # fmt: skip


@cache
def heavy_at_import(name: str) -> frozenset[str]:
    """The HEAVY packages importing ``name`` loads (its top-level imports, transitively)."""
    seen, todo, heavy = set(), [name], set()
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        heavy |= {t.split(".")[0] for t, inside, _ in imports(m) if not inside} & HEAVY
        todo += project_edges(m, lazy=False)
    return frozenset(heavy)


def test_no_module_over_500_lines():
    long = {n: len(p.read_text().splitlines()) for n, p in modules().items()}
    over = {n: k for n, k in long.items() if k > MAX_MODULE_LINES}
    assert not over, f"modules over {MAX_MODULE_LINES} lines: {over}"


def test_no_function_over_60_lines():
    over = []
    for name in modules():
        for node in ast.walk(tree(name)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    over.append(f"{name}:{node.lineno} {node.name} ({n} lines)")
    assert not over, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(over)


def import_cycles() -> list[list[str]]:
    """Strongly connected components (size > 1, or a self-import) of the project's import graph,
    in-function imports included: an import moved into a function still makes a cycle."""
    graph = {n: project_edges(n) - {n} for n in modules()}
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(10000, sys.getrecursionlimit()))
    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    cycles = import_cycles()
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_lazy_project_imports_only_keep_a_heavy_dependency_out_of_a_light_module():
    bad = []
    for name in modules():
        for target, inside, line in imports(name):
            # Justified only if the target brings a heavy package the module does not load.
            if inside and target in modules() and heavy_at_import(target) <= heavy_at_import(name):
                bad.append(f"{name}:{line} imports {target} inside a function")
    assert not bad, (
        "in-function imports of project modules that keep no heavy dependency out of a light "
        "import (move them to the top of the module):\n" + "\n".join(bad)
    )


ISSUE_REFERENCE = re.compile(r"(?i)\bissue\s*#\s*\d+|\(#\d+\)")


@pytest.mark.parametrize("folder", [*PACKAGES, "scripts"])
def test_code_cites_no_issue_numbers(folder):
    hits = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in sorted((ROOT / folder).rglob("*"))
        if p.suffix in (".py", ".sh")
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if ISSUE_REFERENCE.search(line)
    ]
    assert not hits, "issue numbers in code (history belongs in git):\n" + "\n".join(hits)


def test_no_block_of_six_lines_is_repeated():
    """pylint's similarity checker (imports, signatures, docstrings and comments ignored)."""
    proc = subprocess.run(
        [sys.executable, "-m", "pylint", "--disable=all", "--enable=duplicate-code",
         "--min-similarity-lines=6", "--ignore-imports=y", "--ignore-signatures=y",
         "--ignore-docstrings=y", "--ignore-comments=y", "--score=n", *PACKAGES],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-2000:]
