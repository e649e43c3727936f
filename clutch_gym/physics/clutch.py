"""Clutch torque transmissibility, paper eq. (4): T_fc = n mu(v_s, p, theta_cm) R_m F."""

from clutch_gym import layout as L
from clutch_gym._jit import njit
from clutch_gym.physics.cushion import clamp_force
from clutch_gym.physics.friction import friction_coefficient_faded, temperature_factor


@njit
def contact_pressure_MPa(force_N, pv):
    """Mean contact pressure on one face, MPa."""
    return force_N / pv[L.GEOMETRY_FACE_AREA_M2] * 1e-6


@njit
def torque_capacity_faded(force_N, slip_rad_s, fade, pv):
    """:func:`torque_capacity` with the friction fade factor already evaluated."""
    r_m = pv[L.GEOMETRY_MEAN_RADIUS_M]
    mu = friction_coefficient_faded(r_m * slip_rad_s, contact_pressure_MPa(force_N, pv), fade, pv)
    return pv[L.GEOMETRY_FRICTION_SURFACES] * mu * r_m * force_N


@njit
def torque_capacity(force_N, slip_rad_s, theta_cm, pv):
    """Magnitude of the friction torque [N m] at clamp load F [N] and slip speed [rad/s].

    At zero slip this is the static capacity that decides stick/slip.
    """
    return torque_capacity_faded(force_N, slip_rad_s, temperature_factor(theta_cm, pv), pv)


@njit
def clutch_torque(x_to_mm, theta_cs, theta_cm, slip_rad_s, pv):
    """Eq. (4) end to end: capacity [N m] at throwout position x_to [mm], both temperatures
    [C] and slip speed [rad/s]."""
    return torque_capacity(clamp_force(x_to_mm, theta_cs, pv), slip_rad_s, theta_cm, pv)
