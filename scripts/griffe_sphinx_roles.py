"""Griffe extension of the documentation site (``mkdocs.yml``, mkdocstrings ``extensions``).

The code's docstrings cross-reference with Sphinx roles (``:class:`~seqgrasp_env.state.State```,
``:meth:`stage_state```, ``:data:`UNSEEN_NAMES```), which Markdown would show as raw text. This
extension rewrites each role into an inline code span of the name (the last dotted part for a
``~`` target, as Sphinx shows it) when griffe loads a docstring; the code is not changed.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

#: ``:role:`target``` with an optional leading ``~`` (Sphinx: show the last component only).
_ROLE = re.compile(r":(?:py:)?(?:class|meth|func|data|attr|mod|obj|exc):`(~?)([^`]+)`")


def strip_roles(text: str) -> str:
    """``:class:`~a.b.C``` -> ```C```, ``:func:`a.f``` -> ```a.f```."""
    return _ROLE.sub(
        lambda m: f"`{m.group(2).rsplit('.', 1)[-1] if m.group(1) else m.group(2)}`", text
    )


class SphinxRoles(griffe.Extension):
    """Rewrites the Sphinx roles of every loaded docstring (:func:`strip_roles`)."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = strip_roles(obj.docstring.value)
