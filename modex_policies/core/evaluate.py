"""Moved: the evaluation protocol, runners, statistics and reports are the package
:mod:`modex_policies.evaluation`; the sensor helpers are :mod:`modex_policies.core.sensor`.

Only ``sensor_kwargs`` is kept here, for the DPPO trainer's import of it
(``modex_policies/modex/finetune.py``); that import should name ``modex_policies.core.sensor``.
"""

from modex_policies.core.sensor import sensor_kwargs

__all__ = ["sensor_kwargs"]
