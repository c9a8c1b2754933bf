"""What the env layer's command lines share.

Each command's flags come from a config dataclass through ``tyro.cli`` (one attribute docstring
per field is that flag's help); tyro reports a missing or malformed flag, and a ``ValueError``
from the dataclass's ``__post_init__``, with exit status 2. :func:`fail` refuses what only the
command can check (files, paths) the same way.
"""

from __future__ import annotations

import sys
from typing import NoReturn


def fail(message: str) -> NoReturn:
    """Print ``error: <message>`` to stderr and exit with status 2, as argparse's errors do."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)
