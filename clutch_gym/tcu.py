"""The TCU's clutch model and its inversion T_fc -> x_to_ref (paper §VIII).

The TCU believes T_fc = n mu_0 R_m F(delta(x_to, theta_ref)): a constant friction coefficient
and the cushion curve at its calibration temperature. It knows nothing of the fade or of the
kiss-point advance; that blindness is what the paper studies.
"""

from clutch_gym import layout as L
from clutch_gym._jit import njit
from clutch_gym.physics.clutch import torque_capacity
from clutch_gym.physics.cushion import (
    clamp_force,
    deflection_for_force,
    kiss_point_mm,
    softening_factor,
)


@njit
def nominal_torque(x_to_mm, pv):
    """The TCU's torque map [N m] at throwout position x_to [mm]."""
    force = clamp_force(x_to_mm, pv[L.TCU_CALIBRATION_TEMPERATURE_C], pv)
    return (pv[L.GEOMETRY_FRICTION_SURFACES] * pv[L.FRICTION_NOMINAL]
            * pv[L.GEOMETRY_MEAN_RADIUS_M] * force)


@njit
def position_for_torque(torque_Nm, pv):
    """x_to_ref [mm] that the TCU commands for a clutch-torque request [N m].

    Exact inverse of :func:`nominal_torque` on [0, n mu_0 R_m F_max]; 0 N m maps to the kiss
    point of the calibration temperature.
    """
    force = torque_Nm / (pv[L.GEOMETRY_FRICTION_SURFACES] * pv[L.FRICTION_NOMINAL]
                         * pv[L.GEOMETRY_MEAN_RADIUS_M])
    kiss = kiss_point_mm(pv[L.TCU_CALIBRATION_TEMPERATURE_C], pv)
    return kiss + deflection_for_force(force, pv) * pv[L.CUSHION_LEVER_RATIO]


@njit
def position_for_torque_thermal(torque_Nm, theta_cm, theta_cs, slip_rad_s, pv):
    """x_to_ref [mm] for a clutch-torque request [N m] on the *temperature-aware* torque map.

    Beyond the paper (its conclusion asks for it): invert eq. (4) itself at the measured
    facing and cushion temperatures and slip speed, so the fade and the kiss-point advance are
    compensated. The clamp load is found by bisection (torque rises monotonically with load);
    a request above what the hot clutch can carry gets the fully closed clutch.
    """
    lo, hi = 0.0, pv[L.CUSHION_MAX_FORCE_N]
    if torque_Nm <= 0.0:
        hi = 0.0
    elif torque_capacity(hi, slip_rad_s, theta_cm, pv) > torque_Nm:
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            if torque_capacity(mid, slip_rad_s, theta_cm, pv) < torque_Nm:
                lo = mid
            else:
                hi = mid
    force = hi
    softening = softening_factor(theta_cs, pv)
    delta = deflection_for_force(force / softening, pv)
    if force >= pv[L.CUSHION_MAX_FORCE_N] * softening:
        delta = pv[L.CUSHION_TRAVEL_MM]
    x = kiss_point_mm(theta_cs, pv) + delta * pv[L.CUSHION_LEVER_RATIO]
    return min(max(x, pv[L.ACTUATOR_STROKE_MIN_MM]), pv[L.ACTUATOR_STROKE_MAX_MM])
