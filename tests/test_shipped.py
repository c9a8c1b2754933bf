"""Shipped checkpoints by name (``modex_policies.core.shipped``): the override folder, the source
tree, the installed ``seqgrasp-checkpoints`` distribution, the errors, and real paths unchanged.
The wheel itself is built and installed by ``scripts/wheel_test.sh`` (CI), not here."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from modex_policies.core import shipped
from modex_policies.core.shipped import (
    ENV_VAR,
    SHIPPED_FILES,
    CheckpointNotFound,
    resolve_checkpoint,
    search_places,
)

ROOT = Path(__file__).resolve().parents[1]
MODEX = SHIPPED_FILES["modex"]


def _folder(path: Path, *files: str) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    for f in files:
        (path / f).write_bytes(b"x")
    return path


def _tree(path: Path, *files: str) -> Path:
    """A source checkout: pyproject.toml beside checkpoints/."""
    _folder(path / "checkpoints", *files)
    (path / "pyproject.toml").write_text("[project]\n")
    return path


def _no_dist(name):
    return None


def _dist_finder(folder: Path):
    """A module finder that sees the checkpoints distribution in ``folder``."""
    import importlib.machinery

    def find(name):
        assert name == shipped.DIST_PACKAGE
        spec = importlib.machinery.ModuleSpec(name, None, is_package=True)
        spec.submodule_search_locations = [str(folder)]
        return spec

    return find


def test_the_override_folder_comes_first(tmp_path):
    override = _folder(tmp_path / "override", MODEX)
    tree = _tree(tmp_path / "repo", MODEX)
    dist = _folder(tmp_path / "dist", MODEX)
    places = search_places({ENV_VAR: str(override)}, tree, _dist_finder(dist))
    assert resolve_checkpoint("modex", places) == override / MODEX
    # a file the override lacks comes from the next place
    places = search_places({ENV_VAR: str(_folder(tmp_path / "empty"))}, tree, _no_dist)
    assert resolve_checkpoint("modex", places) == tree / "checkpoints" / MODEX


def test_an_override_that_is_no_folder_is_refused(tmp_path):
    tree = _tree(tmp_path / "repo", MODEX)
    places = search_places({ENV_VAR: str(tmp_path / "typo")}, tree, _no_dist)
    with pytest.raises(
        CheckpointNotFound, match=r"\$SEQGRASP_CHECKPOINTS = .*typo is not a folder"
    ):
        resolve_checkpoint("modex", places)


def test_the_installed_distribution_outside_a_checkout(tmp_path):
    dist = _folder(tmp_path / "dist", MODEX)
    site = tmp_path / "site-packages"  # a wheel install: no pyproject.toml, no checkpoints/
    places = search_places({}, site, _dist_finder(dist))
    assert resolve_checkpoint("modex", places) == dist / MODEX


def test_the_real_finder_sees_an_installed_package(tmp_path, monkeypatch):
    package = _folder(tmp_path / "site" / shipped.DIST_PACKAGE, "__init__.py", MODEX)
    monkeypatch.delitem(sys.modules, shipped.DIST_PACKAGE, raising=False)
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    places = search_places({}, tmp_path / "not-a-checkout")
    assert resolve_checkpoint("modex", places) == package / MODEX


def test_the_source_tree_before_the_distribution(tmp_path):
    """A file retrained into the tree is used, not an older installed copy."""
    tree = _tree(tmp_path / "repo", MODEX)
    dist = _folder(tmp_path / "dist", MODEX)
    places = search_places({}, tree, _dist_finder(dist))
    assert resolve_checkpoint("modex", places) == tree / "checkpoints" / MODEX
    # a folder called checkpoints/ without the repository's pyproject.toml is no checkout
    (tree / "pyproject.toml").unlink()
    assert resolve_checkpoint("modex", search_places({}, tree, _dist_finder(dist))) == dist / MODEX


def test_a_name_found_nowhere_names_every_place_and_the_install(tmp_path):
    places = search_places({}, tmp_path / "site", _no_dist)
    with pytest.raises(CheckpointNotFound) as e:
        resolve_checkpoint("modex-bc", places)
    text = str(e.value)
    assert "'modex-bc' (modex_bc_cpu.safetensors)" in text
    assert "$SEQGRASP_CHECKPOINTS (unset)" in text
    assert "source tree's checkpoints/ (not running from a source checkout)" in text
    assert "seqgrasp-checkpoints distribution (not installed)" in text
    assert "python -m build packages/seqgrasp-checkpoints" in text


def test_an_unknown_bare_name_lists_the_names(tmp_path):
    places = search_places({}, _tree(tmp_path / "repo", MODEX), _no_dist)
    with pytest.raises(CheckpointNotFound, match=r"modx does not exist.*no shipped.*modex-bc"):
        resolve_checkpoint("modx", places)


def test_real_paths_are_used_as_given(tmp_path, monkeypatch):
    tree = _tree(tmp_path / "repo", MODEX)
    places = search_places({}, tree, _no_dist)
    file = _folder(tmp_path / "runs") / "policy.safetensors"
    file.write_bytes(b"x")
    assert resolve_checkpoint(file, places) == file
    assert resolve_checkpoint(str(file), places) == file
    for missing in (tmp_path / "gone.safetensors", "runs/gone", "gone.safetensors"):
        assert resolve_checkpoint(missing, places) == Path(missing)  # the loader reports it
    # an existing file wins over the name it shares
    monkeypatch.chdir(_folder(tmp_path / "cwd", "modex"))
    assert resolve_checkpoint("modex", places) == Path("modex")
    assert resolve_checkpoint(Path("modex"), places) == Path("modex")


def test_the_table2_column_name_is_an_alias(tmp_path):
    tree = _tree(tmp_path / "repo", SHIPPED_FILES["modex-bc-no-os-conditioning"])
    places = search_places({}, tree, _no_dist)
    assert resolve_checkpoint("modex-bc-no-os", places) == resolve_checkpoint(
        "modex-bc-no-os-conditioning", places
    )


def test_every_shipped_file_has_a_name_and_every_column_one():
    """The names cover exactly the files in checkpoints/ (the wheel ships those), the Table 1
    names are the registered methods, and every Table 2 column's checkpoint is a name."""
    from benchmarks.tables import methods
    from modex_policies.core.registry import methods as registered

    assert sorted(SHIPPED_FILES.values()) == sorted(
        p.name for p in (ROOT / "checkpoints").glob("*.safetensors")
    )
    assert set(methods.SHIPPED) <= set(registered())
    assert all(methods.SHIPPED[m] == m for m in methods.SHIPPED)
    for v in methods.TABLE2:
        assert shipped.shipped_name(v.checkpoint) == v.checkpoint
        assert shipped.shipped_name(v.name) is not None, v.name


def test_the_repository_resolves_names_and_load_policy_takes_them(monkeypatch):
    from benchmarks.tables import methods
    from modex_policies.core.checkpoint import checkpoint_metadata, load_policy

    monkeypatch.delenv(ENV_VAR, raising=False)
    assert shipped.checkpoint_path("modex") == ROOT / "checkpoints" / MODEX
    assert checkpoint_metadata("modex")["method"] == "modex"
    assert load_policy("modex-bc").method == "modex-bc"
    given = methods.parse_overrides(["modex-no-grasp=modex-no-grasp"])
    assert given == {"modex-no-grasp": ROOT / "checkpoints" / SHIPPED_FILES["modex-no-grasp"]}
    with pytest.raises(ValueError, match="--checkpoint modex=modx: .*no shipped checkpoint name"):
        methods.parse_overrides(["modex=modx"])


def test_a_pip_user_without_the_checkpoints_gets_not_available_and_a_hint(
    tmp_path, monkeypatch, capsys
):
    from benchmarks import tables
    from modex_policies.evaluation import cli as evaluate

    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setattr(shipped, "SOURCE_ROOT", tmp_path / "site-packages")
    monkeypatch.setattr(shipped, "DIST_PACKAGE", "no_such_checkpoints_package")
    sweep = ["--stages", "1", "--oppositions", "f1", "--trials", "1", "--workers", "1"]
    out = tmp_path / "t"
    args = ["--methods", "modex", "--tables", "1", "--no-progress", "--out", str(out), *sweep]
    assert tables.main(args) == 0
    md = (out / "table1_feasible.md").read_text()
    assert "MoDex: not available: checkpoint <not installed>/modex_cpu.safetensors missing" in md
    assert "install the seqgrasp-checkpoints distribution" in md
    # the evaluation command refuses the name with the same places and hint, before any trial
    capsys.readouterr()
    assert evaluate.main(["--checkpoint", "modex", "--out", str(tmp_path / "e")]) == 2
    err = capsys.readouterr().err
    assert "shipped checkpoint 'modex'" in err and "seqgrasp-checkpoints distribution" in err
