"""Throwout-bearing actuator: unit-gain first-order lag, tau = 0.1 s (paper §VIII)."""

import numpy as np

from clutch_gym import layout as L
from clutch_gym._jit import njit


@njit
def lag_step(x, target, dt, tau):
    """Exact step of the first-order lag tau dx/dt = target - x over dt [s] (tau <= 0: the
    output is the target)."""
    if tau <= 0.0:
        return target
    return target + (x - target) * np.exp(-dt / tau)


@njit
def actuator_step(x_to_mm, x_to_ref_mm, dt, pv):
    """Exact step of tau dx/dt = x_ref - x over dt [s]; the stroke ends are hard stops."""
    x = lag_step(x_to_mm, x_to_ref_mm, dt, pv[L.ACTUATOR_TIME_CONSTANT_S])
    return np.minimum(np.maximum(x, pv[L.ACTUATOR_STROKE_MIN_MM]), pv[L.ACTUATOR_STROKE_MAX_MM])


@njit
def play_operator(y, u, width):
    """Play (backlash) of total width [mm] between input u and output y: the output follows
    only once the input has crossed half the play; returns the new output."""
    half = 0.5 * width
    if u > y + half:
        return u - half
    if u < y - half:
        return u + half
    return y
