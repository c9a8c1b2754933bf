"""Automatic OS and grasp-order selection: object kind and size from point clouds
(:mod:`.perception`), plans from measured success rates (:mod:`.selector`), the rates fit on
the expert collections (:mod:`.fit`). Measured by ``python -m benchmarks.selection``."""

from modex_policies.selection.perception import (
    ObjectEstimate,
    ObjectEstimator,
    Surveyor,
    cloud_features,
)
from modex_policies.selection.selector import (
    FixedSequenceSelector,
    Plan,
    RandomSelector,
    RateSelector,
    SuccessRates,
    feasible_completions,
    feasible_next,
    is_feasible,
)

__all__ = [
    "ObjectEstimate",
    "ObjectEstimator",
    "Surveyor",
    "cloud_features",
    "FixedSequenceSelector",
    "Plan",
    "RandomSelector",
    "RateSelector",
    "SuccessRates",
    "feasible_completions",
    "feasible_next",
    "is_feasible",
]
