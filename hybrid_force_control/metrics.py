"""Closed-loop metrics of a force/position run, from sampled signals.

Definitions (f is the normal force on the wall, e = f - f_d, samples at t_k = k dt):
- settling_time_s:     the time after which |e| stays within 5 % of f_d (None if it never does)
- overshoot_pct:       peak of e / f_d x 100 after f first reaches f_d (None if it never does)
- iae:                 integral of |e| dt over the run (trapezoidal), N s
- rms_force_error_N:   RMS of e from first contact (f > 0) on
- final_force_error_N: mean |e| over the last second
- y_rms_error_m:       RMS of y - y_d for t >= 1 s
- x_rms_error_m:       RMS of x - x_d for t >= 1 s, x_d being where the wall force equals f_d
- peak_torque_Nm:      max |tau| over both joints
- units_final, units_max: RAN hidden-unit count at the end and at most
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SETTLING_BAND = 0.05  # fraction of f_d
TRACKING_FROM = 1.0  # s, start of the window for the RMS tracking errors
FINAL_WINDOW = 1.0  # s, length of the final-error window


@dataclass(frozen=True)
class Signals:
    """The sampled signals the metrics need; all arrays have N rows."""

    t: np.ndarray  # (N,) s
    f: np.ndarray  # (N,) N, normal force on the wall
    r: np.ndarray  # (N, 2) m, tool position
    y_d: np.ndarray  # (N,) m
    tau: np.ndarray  # (N, 2) N m
    n_units: np.ndarray  # (N,)
    f_d: float  # N
    x_d: float  # m


def _rms(v: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(v**2))) if v.size else None


def compute(s: Signals) -> dict[str, float | int | None]:
    """The metrics of the module docstring, as a flat dict of plain numbers."""
    e = s.f - s.f_d
    outside = np.flatnonzero(np.abs(e) > SETTLING_BAND * s.f_d)
    if outside.size == 0:
        settling = float(s.t[0])
    elif outside[-1] + 1 < s.t.size:
        settling = float(s.t[outside[-1] + 1])
    else:
        settling = None
    reached = np.flatnonzero(s.f >= s.f_d)
    overshoot = float(np.max(e[reached[0]:]) / s.f_d * 100.0) if reached.size else None
    contact = np.flatnonzero(s.f > 0.0)
    late = s.t >= TRACKING_FROM
    final = s.t > s.t[-1] - FINAL_WINDOW
    return {
        "settling_time_s": settling,
        "overshoot_pct": overshoot,
        "iae": float(np.trapezoid(np.abs(e), s.t)),
        "rms_force_error_N": _rms(e[contact[0]:]) if contact.size else None,
        "final_force_error_N": float(np.mean(np.abs(e[final]))),
        "y_rms_error_m": _rms(s.r[late, 1] - s.y_d[late]),
        "x_rms_error_m": _rms(s.r[late, 0] - s.x_d),
        "peak_torque_Nm": float(np.max(np.abs(s.tau))),
        "units_final": int(s.n_units[-1]),
        "units_max": int(np.max(s.n_units)),
    }
