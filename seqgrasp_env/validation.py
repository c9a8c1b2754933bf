"""Checks of what users hand the env: one small function per kind of input, reused everywhere.

Each raises ``TypeError`` for a value of the wrong kind and ``ValueError`` for one of the right
kind out of range, naming the input; none touches any state, so a caller can run them all
before it changes anything (a refused ``reset`` leaves the previous episode running).
Only numpy is imported here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from numbers import Real
from typing import Any

import numpy as np

#: Joint angles of a start state may sit this far (rad) outside the joint ranges: contacts
#: push a joint slightly past its limit (the shipped banks reach 2 mm / 0.004 rad).
JOINT_RANGE_TOLERANCE = 0.05
#: How far a quaternion's norm may be from 1.
QUAT_NORM_TOLERANCE = 1e-3


def check_mapping(value: Any, name: str) -> dict:
    """``value`` as a dict; ``None`` is the empty one."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise TypeError(
            f"{name} must be a dict (a mapping of names to values) or None, got "
            f"{type(value).__name__} {_show(value)}"
        )
    return dict(value)


def check_int(value: Any, name: str, low: int, high: int | None = None) -> int:
    """An integer in [low, high] (``high=None``: no upper bound); Python or numpy ints only,
    bools, floats (even ``2.0``) and arrays refused."""
    if high is None:
        span = f"an int >= {low}"
    elif high - low < 10:
        span = f"one of {list(range(low, high + 1))}"
    else:
        span = f"an int in [{low}, {high}]"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be {span}, got {type(value).__name__} {_show(value)}")
    if value < low or (high is not None and value > high):
        raise ValueError(f"{name} must be {span}, got {value!r}")
    return int(value)


def check_real(
    value: Any,
    name: str,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """A finite real number (no bool) in the interval from ``low`` to ``high``, each end
    closed unless ``low_open`` / ``high_open``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {_show(value)}")
    x = float(value)
    below = x <= low if low_open else x < low
    above = x >= high if high_open else x > high
    if not math.isfinite(x) or below or above:
        raise ValueError(f"{name} must be {_interval(low, high, low_open, high_open)}, got {x!r}")
    return x


def check_numeric_array(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape``; strings, bools, complex numbers and
    objects refused rather than converted (``["0.5"] * 22`` or ``1 + 2j`` are no targets)."""
    arr = check_real_dtype(np.asarray(value), name)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise ValueError(f"{name} holds NaN or inf at indices {bad}")
    return arr


def check_real_dtype(arr: np.ndarray, name: str) -> np.ndarray:
    """``arr`` itself if its dtype is an integer or float one (not bool, complex, str, object)."""
    if arr.dtype.kind not in "iuf":
        raise TypeError(f"{name} must hold real numbers, got an array of dtype {arr.dtype}")
    return arr


def check_sequence(value: Any, name: str) -> list:
    """A list of items: a single string is one item (never split into its characters)."""
    if isinstance(value, str):
        return [value]
    if isinstance(value, Mapping) or not _iterable(value):
        raise TypeError(f"{name} must be a list, got {type(value).__name__} {_show(value)}")
    return list(value)


def check_name_list(value: Any, name: str) -> list[str]:
    """A list of names (str); a single string is one name."""
    names = check_sequence(value, name)
    for v in names:
        if not isinstance(v, str):
            raise TypeError(f"{name} must hold names (str), got {type(v).__name__} {_show(v)}")
    return names


def check_within(
    values: np.ndarray, low: np.ndarray, high: np.ndarray, name: str, tolerance: float = 0.0
) -> None:
    """Every entry of ``values`` in [low - tolerance, high + tolerance]."""
    bad = np.flatnonzero((values < low - tolerance) | (values > high + tolerance))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{name} entries {bad.tolist()} are out of range: entry {i} is {values[i]:.6g}, "
            f"allowed [{low[i]:.4g}, {high[i]:.4g}] (tolerance {tolerance})"
        )


def check_unit_quaternions(quats: np.ndarray, name: str) -> None:
    """Rows of ``quats`` (K, 4) of norm 1 (up to :data:`QUAT_NORM_TOLERANCE`)."""
    norms = np.linalg.norm(np.reshape(quats, (-1, 4)), axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > QUAT_NORM_TOLERANCE)
    if bad.size:
        raise ValueError(
            f"{name}: the quaternions of rows {bad.tolist()} have norms "
            f"{np.round(norms[bad], 6).tolist()}, not 1 (pos, quat wxyz with a unit quat)"
        )


def _interval(low: float, high: float, low_open: bool, high_open: bool) -> str:
    """Words for the finite numbers between ``low`` and ``high``."""
    if math.isinf(low) and math.isinf(high):
        return "finite"
    if math.isinf(high):
        return f"finite and {'>' if low_open else '>='} {low}"
    if math.isinf(low):
        return f"finite and {'<' if high_open else '<='} {high}"
    return f"in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"


def _show(value: Any) -> str:
    """A short repr for an error message."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _iterable(value: Any) -> bool:
    try:
        iter(value)
    except TypeError:
        return False
    return True
