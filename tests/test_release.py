"""The release's numbers agree wherever they are written: the version of both distributions, the
changelog's entry, the citation, and the Python versions claimed against the ones linted for."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import seqgrasp_env

ROOT = Path(__file__).resolve().parents[1]
DIST = ROOT / "packages" / "seqgrasp-checkpoints"


def _project(folder: Path) -> dict:
    return tomllib.loads((folder / "pyproject.toml").read_text())


def test_one_version_everywhere():
    version = _project(ROOT)["project"]["version"]
    assert seqgrasp_env.__version__ == version
    assert _project(DIST)["project"]["version"] == version
    init = (DIST / "seqgrasp_checkpoints" / "__init__.py").read_text()
    assert f'__version__ = "{version}"' in init
    assert re.search(rf"^version: {re.escape(version)}$", (ROOT / "CITATION.cff").read_text(), re.M)
    assert re.search(
        rf"^## {re.escape(version)}\b", (ROOT / "docs" / "changelog.md").read_text(), re.M
    )


def test_the_python_claimed_is_the_one_tested_and_linted_for():
    project = _project(ROOT)
    assert project["project"]["requires-python"] == ">=3.11,<3.12"
    assert _project(DIST)["project"]["requires-python"] == project["project"]["requires-python"]
    assert project["tool"]["ruff"]["target-version"] == "py311"
    classifiers = project["project"]["classifiers"]
    assert [
        c for c in classifiers if re.fullmatch(r"Programming Language :: Python :: 3\.\d+", c)
    ] == ["Programming Language :: Python :: 3.11"]


def test_the_license_files_ship_with_both_distributions():
    project = _project(ROOT)["project"]
    assert project["license"] == _project(DIST)["project"]["license"] == "Apache-2.0"
    for name in project["license-files"]:
        assert (ROOT / name).is_file(), name
    assert "Apache License" in (ROOT / "LICENSE").read_text()
    notice = (ROOT / "NOTICE").read_text()
    assert "MuJoCo Menagerie" in notice and "BSD 2-Clause" in notice
