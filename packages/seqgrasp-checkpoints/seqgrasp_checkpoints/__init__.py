"""The shipped SeqGrasp + MoDex policy checkpoints, as the data files of this package.

The ``seqgrasp`` package finds them by name (``load_policy("modex")``,
:mod:`modex_policies.core.shipped`) through ``importlib.util.find_spec``, without importing this
module; :data:`FOLDER` and :func:`files` are for a user who wants the files themselves.
"""

from pathlib import Path

__version__ = "1.0.0"

#: The folder holding the ``*.safetensors`` files (with their ``*.log.csv`` and ``*.eval.md``).
FOLDER = Path(__file__).resolve().parent


def files() -> list[Path]:
    """Every checkpoint file of this package, sorted by name."""
    return sorted(FOLDER.glob("*.safetensors"))
