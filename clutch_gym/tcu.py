"""The TCU's clutch model and its inversion T_fc -> x_to_ref (paper §VIII).

The TCU believes T_fc = n mu_0 R_m F(delta(x_to, theta_ref)): a constant friction coefficient
and the cushion curve at its calibration temperature. It knows nothing of the fade or of the
kiss-point advance; that blindness is what the paper studies.
"""

from clutch_gym import layout as L
from clutch_gym._jit import njit
from clutch_gym.physics.cushion import clamp_force, deflection_for_force, kiss_point_mm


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
