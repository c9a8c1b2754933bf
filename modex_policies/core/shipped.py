"""The shipped checkpoints by name: ``load_policy("modex")`` and ``--checkpoint modex`` find the
file the repository ships in ``checkpoints/``, wherever the package is installed.

A name (:data:`SHIPPED_FILES`) is looked up in these places, in this order:

1. the folder named by the environment variable :data:`ENV_VAR` (``SEQGRASP_CHECKPOINTS``), an
   override: a folder holding the files, e.g. a copy on a cluster's shared disk. Set, it must be
   a folder; a file it lacks is looked up in the next places;
2. the source tree's ``checkpoints/``, when this code runs from a checkout (an editable install
   or ``PYTHONPATH``): the tree's files are the ones its docs and tables describe, and a file
   retrained and copied there is used at once rather than shadowed by an older installed copy;
3. the ``seqgrasp-checkpoints`` distribution (package :data:`DIST_PACKAGE`), which a pip user
   installs beside ``seqgrasp``: its wheel holds the same files, built from the repository's
   ``checkpoints/`` (``packages/seqgrasp-checkpoints``), found with
   ``importlib.util.find_spec`` (nothing of it is imported).

Anything that is not a name is used as given, exactly as before names existed: an existing file
(even one called ``modex``), and any path with a folder or a suffix
(``checkpoints/modex_cpu.safetensors``, ``runs/x/policy.safetensors``).
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

#: Environment variable naming a folder of checkpoint files, searched first.
ENV_VAR = "SEQGRASP_CHECKPOINTS"
#: The import name of the checkpoints distribution (``seqgrasp-checkpoints``).
DIST_PACKAGE = "seqgrasp_checkpoints"
DIST_NAME = "seqgrasp-checkpoints"
#: The repository root when this file is in a checkout (``modex_policies/core/shipped.py``).
SOURCE_ROOT = Path(__file__).resolve().parents[2]

#: Name -> file of every shipped checkpoint (``checkpoints/README.md`` says what each one is).
#: The Table 1 files are named by their registered method; the Table 2 ablations by their
#: column, spelt out (``modex-bc-no-os-conditioning``, the file's own stem).
SHIPPED_FILES: dict[str, str] = {
    "modex": "modex_cpu.safetensors",
    "modex-bc": "modex_bc_cpu.safetensors",
    "bc-rnn": "bc_rnn_cpu.safetensors",
    "ppo": "ppo_cpu.safetensors",
    "seqdiffuser": "seqdiffuser_cpu.safetensors",
    "modex-bc-no-history": "modex_bc_no_history_cpu.safetensors",
    "modex-bc-no-os-conditioning": "modex_bc_no_os_conditioning_cpu.safetensors",
    "modex-no-grasp": "modex_no_grasp_cpu.safetensors",
    "modex-no-maintain": "modex_no_maintain_cpu.safetensors",
}
#: Other spellings: the Table 2 harness's column name of the w/o OS conditioning file.
ALIASES: dict[str, str] = {"modex-bc-no-os": "modex-bc-no-os-conditioning"}


class CheckpointNotFound(FileNotFoundError):
    """A checkpoint name or path that resolves to no file (a ``FileNotFoundError``, so every
    caller that reports a missing file reports this one too)."""


@dataclass(frozen=True)
class Place:
    """One place a shipped checkpoint is looked up in.

    Attributes:
        label: how messages name it (``$SEQGRASP_CHECKPOINTS``, ...).
        folder: the folder, or ``None`` where the place is absent.
        absent: why it is absent (``unset``, ``not installed``, ...), for messages.
        required: a folder given here that is not a folder is an error, not a place to skip (an
            override naming no folder is a mistake to report, not to ignore).
    """

    label: str
    folder: Path | None
    absent: str = ""
    required: bool = False

    def describe(self) -> str:
        if self.folder is None:
            return f"{self.label} ({self.absent})"
        return f"{self.label} ({self.folder})"


def shipped_name(spec: str | os.PathLike) -> str | None:
    """The canonical shipped name ``spec`` spells (an alias resolved), or ``None``."""
    text = os.fspath(spec)
    text = ALIASES.get(text, text)
    return text if text in SHIPPED_FILES else None


def search_places(
    environ: Mapping[str, str] | None = None,
    source_root: Path | None = None,
    find_spec: Callable = importlib.util.find_spec,
) -> list[Place]:
    """The places, in lookup order (the module docstring): of this process by default, or of
    the given environment, source root and module finder."""
    environ = os.environ if environ is None else environ
    source_root = SOURCE_ROOT if source_root is None else source_root
    override = environ.get(ENV_VAR) or None
    places = [
        Place(
            f"${ENV_VAR}",
            None if override is None else Path(override).expanduser(),
            absent="unset",
            required=override is not None,
        )
    ]
    # a checkout: the repository's pyproject beside the packages (a wheel install has neither)
    checkout = (source_root / "pyproject.toml").is_file() and (source_root / "checkpoints").is_dir()
    places.append(
        Place(
            "the source tree's checkpoints/",
            source_root / "checkpoints" if checkout else None,
            absent="not running from a source checkout",
        )
    )
    spec = find_spec(DIST_PACKAGE)
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    places.append(
        Place(
            f"the {DIST_NAME} distribution",
            Path(locations[0]) if locations else None,
            absent="not installed",
        )
    )
    return places


def install_hint(filename: str = "the files") -> str:
    """How to get the shipped checkpoints where the package cannot find them."""
    return (
        f"install the {DIST_NAME} distribution (build its wheel from the repository with "
        f"`python -m build packages/{DIST_NAME}` and pip install the wheel it writes to "
        f"packages/{DIST_NAME}/dist/), or set {ENV_VAR} to a folder holding {filename}"
    )


def locate(filename: str, places: Sequence[Place]) -> Path | None:
    """The first of ``places`` that holds ``filename``, or ``None``.

    Raises:
        CheckpointNotFound: a required place (a set ``SEQGRASP_CHECKPOINTS``) is not a folder.
    """
    for place in places:
        if place.folder is None:
            continue
        if not place.folder.is_dir():
            if place.required:
                raise CheckpointNotFound(
                    f"{place.label} = {place.folder} is not a folder: set it to a folder "
                    "holding the checkpoint files, or unset it"
                )
            continue
        if (place.folder / filename).is_file():
            return place.folder / filename
    return None


def resolve_checkpoint(spec: str | os.PathLike, places: Sequence[Place]) -> Path:
    """The file ``spec`` names: a shipped name looked up in ``places``, anything else as given.

    Raises:
        CheckpointNotFound: a shipped name in none of ``places`` (the message lists them and
            how to install the files), or a bare word that is neither a file nor a name.
    """
    path = Path(spec)
    if path.is_file():
        return path
    name = shipped_name(spec)
    if name is None:
        text = os.fspath(spec)
        if text and "/" not in text and os.sep not in text and not path.suffix:
            raise CheckpointNotFound(
                f"policy checkpoint {text} does not exist, and {text!r} is no shipped "
                f"checkpoint name (one of: {', '.join(SHIPPED_FILES)})"
            )
        return path
    filename = SHIPPED_FILES[name]
    found = locate(filename, places)
    if found is None:
        raise CheckpointNotFound(
            f"shipped checkpoint {name!r} ({filename}) is in none of the places searched: "
            + "; ".join(p.describe() for p in places)
            + f". To use it, {install_hint(filename)}"
        )
    return found


def checkpoint_path(spec: str | os.PathLike) -> Path:
    """:func:`resolve_checkpoint` in this process's places (:func:`search_places`)."""
    return resolve_checkpoint(spec, search_places())


def default_checkpoint(spec: str | os.PathLike) -> Path:
    """A column's default checkpoint: like :func:`checkpoint_path`, but a shipped name found
    nowhere gives the path it would have in the first place searched that exists (the source
    tree's ``checkpoints/<file>`` in a checkout), a path that does not exist, so the column is
    *not available* (with :func:`missing_hint`) rather than a crash."""
    name = shipped_name(spec)
    if name is None:
        return Path(spec)
    places = search_places()
    filename = SHIPPED_FILES[name]
    found = locate(filename, places)
    if found is not None:
        return found
    folders = [p.folder for p in places if p.folder is not None and p.folder.is_dir()]
    return (folders[0] if folders else Path("<not installed>")) / filename


def missing_hint(path: str | os.PathLike) -> str:
    """For a missing file that is a shipped checkpoint, where it was looked for and how to
    install it (``""`` for any other file)."""
    filename = Path(path).name
    if filename not in SHIPPED_FILES.values():
        return ""
    searched = "; ".join(p.describe() for p in search_places())
    return f" (a shipped checkpoint; searched: {searched}; {install_hint(filename)})"
