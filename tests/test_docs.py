"""Every ```python block of README.md and the documentation pages (docs/**/*.md) runs as written.

Each block is executed on its own, in a fresh namespace, with the repository root as the working
directory and ``MUJOCO_GL=egl``, so documentation snippets stay self-contained and runnable.
Tracebacks point at the Markdown file and line of the failing statement.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]

_FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})\s*([\w+-]*)")


def python_blocks(path: Path) -> list[tuple[int, str]]:
    """The ```python blocks of a Markdown file as (first code line, 1-based; source)."""
    blocks, lines = [], path.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, lang = m.group(1), m.group(2), m.group(3).lower()
        start, body = i + 1, []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence):
            line = lines[i]
            body.append(line[len(indent) :] if line.startswith(indent) else line)
            i += 1
        i += 1  # closing fence
        if lang in ("python", "py", "python3"):
            blocks.append((start + 1, "\n".join(body) + "\n"))
    return blocks


def _cases():
    for path in DOC_FILES:
        for index, (line, source) in enumerate(python_blocks(path)):
            rel = path.relative_to(ROOT).as_posix()
            yield pytest.param(rel, line, source, id=f"{rel}-block{index}-line{line}")


CASES = list(_cases())


def test_docs_have_python_blocks():
    files = {c.values[0] for c in CASES}
    assert "README.md" in files, "the README's quick-start snippet was not found"


def test_fence_parser(tmp_path):
    import textwrap

    md = textwrap.dedent("""\
        text
        ```python
        a = 1
        ```
        ```bash
        echo no
        ```
          ```python
          b = 2
          ```
        """)
    path = tmp_path / "probe.md"
    path.write_text(md)
    assert python_blocks(path) == [(3, "a = 1\n"), (9, "b = 2\n")]


@pytest.mark.parametrize(("doc", "line", "source"), CASES)
def test_doc_snippet_runs(doc, line, source, monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("MUJOCO_GL", "egl")
    # Pad so that line numbers in a traceback are those of the Markdown file.
    code = compile("\n" * (line - 1) + source, str(ROOT / doc), "exec")
    namespace = {"__name__": "__doc_snippet__"}
    exec(code, namespace)  # noqa: S102 - the repository's own documentation
    for value in namespace.values():  # close environments the snippet opened
        close = getattr(value, "close", None)
        if callable(close) and type(value).__module__.startswith(("gymnasium", "seqgrasp_env")):
            close()


# ---- the documented commands exist and parse their flags ------------------------------------

_COMMAND = re.compile(r"python3? (-m [A-Za-z_][\w.]*|benchmarks/\w+\.py)")
COMMAND_FILES = [
    *DOC_FILES,
    ROOT / "checkpoints" / "README.md",
    *sorted((ROOT / "scripts").glob("*.sh")),
]


def documented_commands() -> list[str]:
    found = {m.group(1) for f in COMMAND_FILES for m in _COMMAND.finditer(f.read_text())}
    return sorted(found)


@pytest.mark.parametrize("command", documented_commands())
def test_documented_command_answers_help(command):
    """``python -m X --help`` / ``python benchmarks/X.py --help`` for every command the docs and
    scripts name: the module exists, imports and parses its command line."""
    import os
    import subprocess
    import sys

    args = command.split() if command.startswith("-m") else [command]
    proc = subprocess.run(
        [sys.executable, *args, "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env=dict(os.environ, MUJOCO_GL="egl"),
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "usage:" in proc.stdout


# ---- generated content and the paths the code names ----------------------------------------


def test_readme_table1_block_equals_the_generated_tables():
    """The README's block between ``<!-- table1:begin -->`` and ``<!-- table1:end -->`` is the
    content of results/v1/tables/table1_{feasible,all}.md; ``python -m benchmarks.readme_table``
    rewrites it."""
    from benchmarks import readme_table

    text, changed = readme_table.render(ROOT / "README.md", ROOT / "results" / "v1" / "tables")
    assert not changed, "README's Table 1 block is stale: run python -m benchmarks.readme_table"


def test_readme_table_rewrites_only_its_block(tmp_path):
    from benchmarks import readme_table

    tables = tmp_path / "tables"
    tables.mkdir()
    for name in readme_table.TABLE1_FILES:
        (tables / name).write_text(f"| {name} |\n")
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{readme_table.BEGIN}\nstale\n{readme_table.END}\noutro\n")
    assert readme_table.main(["--readme", str(readme), "--tables", str(tables), "--check"]) == 1
    assert readme_table.main(["--readme", str(readme), "--tables", str(tables)]) == 0
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith(f"{readme_table.END}\noutro\n")
    assert "| table1_headline.md |" in text and "stale" not in text
    assert readme_table.main(["--readme", str(readme), "--tables", str(tables), "--check"]) == 0
    (tables / "table1_headline.md").unlink()
    assert readme_table.main(["--readme", str(readme), "--tables", str(tables)]) == 2
    readme.write_text("no markers\n")
    with pytest.raises(ValueError, match="exactly one"):
        readme_table.render(readme, tables)


def test_site_hook_finds_the_results_the_pages_include(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("hooks", ROOT / "scripts" / "mkdocs_hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.md").write_text(
        'x\n    --8<-- "results/v1/tables/t1.md"\n![p](results/v1/tables/bars.png)\n'
    )
    (tmp_path / "sub" / "b.md").write_text("![q](../results/v1/tables/heat.png) --8<-- no\n")
    tables, plots = hooks.referenced_results(tmp_path)
    assert tables == {"results/v1/tables/t1.md"}
    assert plots == {"results/v1/tables/bars.png", "results/v1/tables/heat.png"}
    real_tables, real_plots = hooks.referenced_results(ROOT / "docs")
    assert "results/v1/tables/table1_feasible.md" in real_tables and real_plots


#: ``docs/...`` paths in code, tests, scripts and the checkpoints' README; ``git show C:docs/x``
#: names a file of the history and a URL's ``/docs/`` is not ours.
_DOCS_PATH = re.compile(r"(?<![\w:/.-])docs/[\w./-]*\w\.(?:md|png|mp4|css|csv|json)")


def test_docs_paths_named_in_the_repository_exist():
    sources = [ROOT / "Makefile", ROOT / "README.md", ROOT / "checkpoints" / "README.md"]
    for folder in ("seqgrasp_env", "modex_policies", "baselines", "benchmarks", "tests"):
        sources += sorted((ROOT / folder).rglob("*.py"))
    sources += sorted((ROOT / "scripts").glob("*"))
    sources += sorted((ROOT / "docs").rglob("*.md"))
    missing = {
        f"{src.relative_to(ROOT)}: {m}"
        for src in sources
        if src.is_file()
        for m in _DOCS_PATH.findall(src.read_text(encoding="utf-8", errors="replace"))
        if not (ROOT / m).is_file()
    }
    assert not missing, sorted(missing)


def test_site_shows_sphinx_roles_as_code():
    import importlib.util

    path = ROOT / "scripts" / "griffe_sphinx_roles.py"
    spec = importlib.util.spec_from_file_location("roles", path)
    roles = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(roles)
    text = "a :class:`~seqgrasp_env.state.StageState`, :func:`run_sequence`, :py:data:`x.Y` end"
    assert roles.strip_roles(text) == "a `StageState`, `run_sequence`, `x.Y` end"
