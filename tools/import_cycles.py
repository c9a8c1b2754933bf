"""List import cycles among the project's own modules, from a static read of every ``import``.

Usage: ``python tools_import_cycles.py [ROOT] [--packages a,b,...]`` (ROOT defaults to the
current folder; packages default to every top-level folder of ROOT with an ``__init__.py``).

Every ``import x`` / ``from x import y`` statement counts, wherever it sits (module level, inside
a function, under ``if TYPE_CHECKING:``), because an import inside a function is how a cycle is
usually hidden. ``from pkg import name`` is an edge to ``pkg.name`` when that is a module, else to
``pkg``. The implicit import of parent packages (``import a.b.c`` runs ``a/__init__`` and
``a/b/__init__``) is not an edge: with it every package whose ``__init__`` imports a submodule
would be a cycle of its own (import-linter's graph leaves it out too).

Prints each cycle (a strongly connected component of two or more modules) with the import
statements that close it (``file:line``, ``[in function]`` for imports inside a function), and
exits 1 when there is any cycle.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path


def find_modules(root: Path, packages: list[str]) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file under the given top-level packages."""
    mods: dict[str, Path] = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            rel = path.relative_to(root).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def _in_function(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> bool:
    p = parents.get(node)
    while p is not None:
        if isinstance(p, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            return True
        p = parents.get(p)
    return False


def _resolve_from(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(module: str, path: Path, mods: dict[str, Path]) -> list[tuple[str, int, bool]]:
    """(imported project module, line, inside a function) for each import in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    is_package = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve_from(node, module, is_package)
            for a in node.names:
                sub = f"{base}.{a.name}"
                targets.append(sub if sub in mods else base)
        else:
            continue
        inside = _in_function(node, parents)
        seen = set()
        for t in targets:
            while t and t not in mods:  # `import a.b.x` of a non-module attribute -> a.b
                t = t.rpartition(".")[0]
            if t and t != module and t not in seen:
                seen.add(t)
                out.append((t, node.lineno, inside))
    return out


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm (iterative); components of two or more nodes, sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    comps: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, it = work[-1]
            nxt = next(it, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt]))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == node:
                        break
                if len(comp) > 1:
                    comps.append(sorted(comp))
    return sorted(comps)


def main(argv: list[str]) -> int:
    args = [a for a in argv if not a.startswith("--packages")]
    root = Path(args[0] if args else ".").resolve()
    pk = [a.split("=", 1)[1] for a in argv if a.startswith("--packages=")]
    packages = (
        pk[0].split(",")
        if pk
        else sorted(p.name for p in root.iterdir() if (p / "__init__.py").is_file())
    )
    mods = find_modules(root, packages)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    where: dict[tuple[str, str], list[str]] = {}
    inside_statements = set()
    for m, path in mods.items():
        for t, line, inside in imports_of(m, path, mods):
            graph[m].add(t)
            if inside:
                inside_statements.add((m, line))
            tag = " [in function]" if inside else ""
            where.setdefault((m, t), []).append(f"{path.relative_to(root)}:{line}{tag}")
    comps = strongly_connected(graph)
    print(
        f"{len(mods)} modules in {packages}; "
        f"{len(inside_statements)} import statements of project modules inside functions"
    )
    print(f"{len(comps)} import cycle(s)")
    for comp in comps:
        members = set(comp)
        print(f"- cycle of {len(comp)}: {', '.join(comp)}")
        for (a, b), sites in sorted(where.items()):
            if a in members and b in members:
                print(f"    {a} -> {b}: {'; '.join(sites)}")
    return 1 if comps else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
