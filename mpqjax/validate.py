"""Range checks for configs and settings: one ValueError naming the field and its allowed range.

They run on concrete (host) values only and use NumPy, so calling them inside a jitted function
traces nothing; traced values are not checked.
"""

from __future__ import annotations

from typing import Any, Iterable

import jax
import numpy as np


def check_range(name: str, value: Any, low=None, high=None, low_open: bool = False) -> None:
    """Raises ValueError unless every entry of a concrete ``value`` is finite and in the range."""
    if isinstance(value, jax.core.Tracer):
        return
    v = np.asarray(value, dtype=np.float64)
    bad = ~np.isfinite(v)
    if low is not None:
        bad |= (v <= low) if low_open else (v < low)
    if high is not None:
        bad |= v > high
    if bool(np.any(bad)):
        lo = "(" if low_open else "["
        rng = f"{lo}{low if low is not None else '-inf'}, " + (f"{high}]" if high is not None else "inf)")
        raise ValueError(f"{name} must be in {rng}, got {value!r}")


def check_positive_ints(owner: str, obj: Any, names: Iterable[str]) -> None:
    """Raises ValueError unless each ``obj.<name>`` is an integer >= 1."""
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{owner}.{name} must be an integer >= 1, got {value!r}")
