"""Moved: the evaluation protocol, runners, statistics and reports are the package
:mod:`modex_policies.evaluation`; the sensor helpers are :mod:`modex_policies.core.sensor`.

A transition module, kept only for two importers outside this change's files:
``modex_policies/modex/finetune.py`` (``sensor_kwargs``: should import
``modex_policies.core.sensor``) and ``benchmarks/expert_success.py`` (``paired_difference``:
should import ``modex_policies.evaluation.stats``). Delete it once both say so. Any other name
is refused with the module it moved to.
"""

from __future__ import annotations

import importlib
from typing import Any

from modex_policies.core.sensor import sensor_kwargs

__all__ = ["sensor_kwargs"]

#: Names still served here (resolved on first use, so importing this module loads nothing of
#: the evaluation layer above it).
_MOVED = {"paired_difference": "modex_policies.evaluation.stats"}


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(
        f"modex_policies.core.evaluate.{name} moved to the package modex_policies.evaluation "
        "(protocol, trial, runners, vector, stats, results, report, cache, cli)"
    )
