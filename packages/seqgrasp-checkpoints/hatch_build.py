"""Build hook of ``seqgrasp-checkpoints``: the sdist and the wheel take the shipped checkpoints
from the repository's ``checkpoints/`` (two folders up), so the binary files live in git once.

Building from the repository, the files come from ``../../checkpoints``; the sdist carries
them in its own ``checkpoints/``, so a wheel built from the sdist (what ``python -m build``
does) takes them from there. The bytes are copied as they are: every file's sha256 stays the
repository's. ``legacy/`` (earlier files' logs and evaluations) stays in the repository.
"""

from __future__ import annotations

from pathlib import Path

from hatchling.builders.hooks.plugin.interface import BuildHookInterface

#: The shipped files: each checkpoint at the top of checkpoints/, its training log and, where
#: it has one, its evaluation.
PATTERNS = ("*.safetensors", "*.log.csv", "*.eval.md")
PACKAGE = "seqgrasp_checkpoints"
#: The repository's license files, shipped with the data they cover.
LEGAL = ("LICENSE", "NOTICE")


def sources(root: Path) -> tuple[Path, Path]:
    """(folder of the checkpoint files, folder of the license files) for a build in ``root``:
    an unpacked sdist holds both itself, the repository's package folder finds them two up."""
    if (root / "checkpoints").is_dir():
        return root / "checkpoints", root
    repo = root.parent.parent
    return repo / "checkpoints", repo


class CustomBuildHook(BuildHookInterface):
    def initialize(self, version: str, build_data: dict) -> None:
        if self.target_name == "wheel" and version == "editable":
            return  # a source checkout finds checkpoints/ itself (modex_policies.core.shipped)
        folder, legal = sources(Path(self.root))
        files = sorted(f for pattern in PATTERNS for f in folder.glob(pattern))
        if not any(f.suffix == ".safetensors" for f in files):
            raise RuntimeError(
                f"no checkpoint files in {folder}: build seqgrasp-checkpoints from the "
                "repository (packages/seqgrasp-checkpoints) or from its sdist"
            )
        missing = [name for name in LEGAL if not (legal / name).is_file()]
        if missing:
            raise RuntimeError(f"{', '.join(missing)} missing in {legal}")
        inside = "checkpoints" if self.target_name == "sdist" else PACKAGE
        include = build_data["force_include"]
        include.update({str(f): f"{inside}/{f.name}" for f in files})
        # the sdist's root (where the wheel build's license discovery looks); the wheel's package
        top = "" if self.target_name == "sdist" else f"{PACKAGE}/"
        include.update({str(legal / name): f"{top}{name}" for name in LEGAL})
