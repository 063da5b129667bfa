"""Elementwise math for the control core, on Python floats (one run) or numpy arrays (a batch).

The core's step functions are written on scalar components (q1, q2, ...) with the elementary
functions of an `Ops`. With SCALAR, every value is a Python float and a step function costs a
few microseconds (numpy's per-call overhead on 2x2 arrays cost ten times more); with
VECTOR, every value is an array over a batch of runs, so one call steps the whole batch.
Both run the same lines, so a batch lane and a single run compute the same formula.

Branches that depend on the state (contact or not, learning or not) are written with
`where`, which evaluates both sides: the formulas guard their own denominators instead of
relying on a branch.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np


class Ops(NamedTuple):
    """The elementary functions a step uses."""

    sin: Callable
    cos: Callable
    tanh: Callable
    exp: Callable
    sqrt: Callable
    acos: Callable
    atan2: Callable
    hypot: Callable
    abs: Callable
    maximum: Callable
    minimum: Callable
    where: Callable


def _where(condition, a, b):
    return a if condition else b


def _maximum(a, b):  # builtin max, for two floats, at a third of its call cost
    return b if b > a else a


def _minimum(a, b):
    return b if b < a else a


SCALAR = Ops(
    sin=math.sin, cos=math.cos, tanh=math.tanh, exp=math.exp, sqrt=math.sqrt, acos=math.acos,
    atan2=math.atan2, hypot=math.hypot, abs=abs, maximum=_maximum, minimum=_minimum, where=_where,
)

VECTOR = Ops(
    sin=np.sin, cos=np.cos, tanh=np.tanh, exp=np.exp, sqrt=np.sqrt, acos=np.arccos,
    atan2=np.arctan2, hypot=np.hypot, abs=np.abs, maximum=np.maximum, minimum=np.minimum, where=np.where,
)


# VECTOR's functions whose float64 results are not exactly rounded, so that numpy's SIMD targets
# may round them differently: the rest (abs, maximum, minimum, sqrt, where) are exact everywhere.
INEXACT = ("sin", "cos", "tanh", "exp", "acos", "atan2", "hypot")


def inexact_loops() -> dict[str, dict]:
    """numpy's float64 loops of VECTOR's inexact functions on this CPU, by ufunc name, as
    numpy.lib.introspect.opt_func_info gives them ({types: {"current": target, "available":
    targets}}; a ufunc without dispatched loops is absent). ImportError on a numpy without it."""
    from numpy.lib.introspect import opt_func_info

    names = sorted({getattr(VECTOR, name).__name__ for name in INEXACT})
    info = opt_func_info(func_name="^(" + "|".join(names) + ")$", signature="float64")
    return {name: {types: loop for types, loop in info.get(name, {}).items() if set(types) == {"d"}} for name in names}


def dispatch() -> str:
    """numpy's version and the SIMD target its runtime dispatch runs each of VECTOR's inexact
    functions on, for float64 on this CPU, e.g. "numpy 2.4.6 (arccos, ..., tanh on X86_V4;
    hypot on baseline)". X86_V3 is AVX2, X86_V4 AVX-512, "baseline" the loop built for every CPU
    the wheel supports. The targets round differently in the last bits, so a batch lane's
    numbers, and with them a sweep's borderline runs, can differ between two CPUs (README "Monte
    Carlo robustness sweep")."""
    try:
        loops = inexact_loops()
    except ImportError:  # an older numpy (setup.py allows 1.26) has no public way to name them
        return f"numpy {np.__version__} (its loops not named: no numpy.lib.introspect.opt_func_info)"
    by_target: dict[str, list[str]] = {}
    for name, types in loops.items():
        target = next((loop["current"] for loop in types.values()), "baseline")
        by_target.setdefault("baseline" if target.startswith("baseline") else target, []).append(name)
    return f"numpy {np.__version__} (" + "; ".join(f"{', '.join(fs)} on {target}" for target, fs in by_target.items()) + ")"


def clip(ops: Ops, x, lo, hi):
    """x limited to [lo, hi]."""
    if ops is SCALAR:
        return lo if x < lo else (hi if x > hi else x)
    return ops.minimum(ops.maximum(x, lo), hi)
