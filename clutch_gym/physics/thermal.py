"""Temperatures: cushion spring by paper eq. (1)-(3), facings by an optional heat balance.

Eq. (3): (C/(U+H)) dtheta_cs/dt + theta_cs = (U theta_cm + H theta_a)/(U+H), a first-order
lag with time constant C/(U+H) (7.14 s with the paper's values). It is stepped exactly for a
facing temperature held over the step (zero-order hold), so the response is the analytic one.

The paper imposes theta_cm per scenario. With ``thermal_dynamics`` the facings instead heat
from their share of the slip power and cool to ambient through a lumped conductance.
"""

import numpy as np

from clutch_gym import layout as L
from clutch_gym._jit import njit


@njit
def cushion_time_constant_s(pv):
    """C / (U + H) of eq. (3), s."""
    return pv[L.THERMAL_CUSHION_HEAT_CAPACITY_J_K] / (
        pv[L.THERMAL_CONDUCTANCE_FACING_CUSHION_W_K] + pv[L.THERMAL_CONDUCTANCE_CUSHION_AIR_W_K])


@njit
def cushion_steady_state_C(theta_cm, theta_a, pv):
    """Right-hand side of eq. (3): the cushion temperature the facings and air settle it to."""
    u = pv[L.THERMAL_CONDUCTANCE_FACING_CUSHION_W_K]
    h = pv[L.THERMAL_CONDUCTANCE_CUSHION_AIR_W_K]
    return (u * theta_cm + h * theta_a) / (u + h)


@njit
def implied_ambient_C(theta_cm, theta_cs, pv):
    """Air temperature that makes (theta_cm, theta_cs) a steady state of eq. (1).

    The paper imposes temperature pairs; running eq. (3) with this ambient keeps each pair
    exactly as imposed (physics_params.md §1 item 4 tables these ambients).
    """
    u = pv[L.THERMAL_CONDUCTANCE_FACING_CUSHION_W_K]
    h = pv[L.THERMAL_CONDUCTANCE_CUSHION_AIR_W_K]
    return ((u + h) * theta_cs - u * theta_cm) / h


@njit
def cushion_temperature_step(theta_cs, theta_cm, theta_a, dt, pv):
    """Exact step of eq. (3) over dt [s] with theta_cm and theta_a held."""
    target = cushion_steady_state_C(theta_cm, theta_a, pv)
    return target + (theta_cs - target) * np.exp(-dt / cushion_time_constant_s(pv))


@njit
def facing_temperature_step(theta_cm, theta_a, friction_power_W, dt, pv):
    """Facing heat balance over dt [s]: C_f dtheta/dt = share P_slip - h (theta - theta_a).

    Stepped exactly for the power held over the step.
    """
    c = pv[L.THERMAL_FACING_HEAT_CAPACITY_J_K]
    g = pv[L.THERMAL_FACING_COOLING_W_K]
    heat = pv[L.THERMAL_FACING_HEAT_SHARE] * friction_power_W
    if g > 0.0:
        target = theta_a + heat / g
        return target + (theta_cm - target) * np.exp(-dt * g / c)
    return theta_cm + dt * heat / c
