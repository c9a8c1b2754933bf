"""Hooks of the documentation site (``mkdocs.yml``, ``hooks:``).

The results pages show what ``python -m benchmarks.tables --from-results results/v1`` writes into
``results/v1/tables/``: Markdown tables, included with pymdownx.snippets
(``--8<-- "results/v1/tables/NAME.md"``), and plots (``![...](results/v1/tables/NAME.png)``).
Those files are generated, never edited by hand, and live outside ``docs/``. Two hooks:

* :func:`on_config` reads every page for such references and stops the build with one message
  naming each missing file and the command that writes it (snippets' own error names only the
  first, and a missing plot would otherwise be a broken-image warning);
* :func:`on_files` adds the referenced plots to the site under the same relative path, so the
  pages' links resolve in the built site.
"""

from __future__ import annotations

import re
from pathlib import Path

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File

#: The folder the harness regenerates (``python -m benchmarks.tables --from-results results/v1``).
RESULTS_PREFIX = "results/v1/tables/"
_SNIPPET = re.compile(r'^\s*-{1,}8<-{1,}\s+"(' + re.escape(RESULTS_PREFIX) + r'[^"]+)"', re.M)
_IMAGE = re.compile(r"!\[[^\]]*\]\(((?:\.\./)*" + re.escape(RESULTS_PREFIX) + r"[^)\s]+)\)")


def referenced_results(docs_dir: Path) -> tuple[set[str], set[str]]:
    """``(tables, plots)``: the results files the pages of ``docs_dir`` include or show, as
    paths from the repository root."""
    tables: set[str] = set()
    plots: set[str] = set()
    for page in sorted(docs_dir.rglob("*.md")):
        text = page.read_text(encoding="utf-8")
        tables.update(_SNIPPET.findall(text))
        plots.update(m.lstrip("./") for m in _IMAGE.findall(text))
    return tables, plots


def on_config(config):
    root = Path(config.config_file_path).parent
    tables, plots = referenced_results(Path(config.docs_dir))
    missing = sorted(p for p in tables | plots if not (root / p).is_file())
    if missing:
        raise PluginError(
            "the documentation includes generated results files that are missing: "
            + ", ".join(missing)
            + ". Write them with `python -m benchmarks.tables --from-results results/v1` "
            "(they are generated, never edited by hand)."
        )
    return config


def on_files(files, config):
    root = Path(config.config_file_path).parent
    _, plots = referenced_results(Path(config.docs_dir))
    for plot in sorted(plots):
        files.append(
            File(plot, src_dir=str(root), dest_dir=config.site_dir, use_directory_urls=False)
        )
    return files
