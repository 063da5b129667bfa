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


def clip(ops: Ops, x, lo, hi):
    """x limited to [lo, hi]."""
    if ops is SCALAR:
        return lo if x < lo else (hi if x > hi else x)
    return ops.minimum(ops.maximum(x, lo), hi)
