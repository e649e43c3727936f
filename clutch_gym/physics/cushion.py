"""Cushion-spring load-deflection and the thermal kiss-point advance (paper §III, Fig. 1).

The throwout bearing (x_to, 0 = open) drives the pressure plate through the diaphragm
fingers, x_pp = x_to / lever_ratio. The cushion is compressed once the pressure plate has
taken up the clearance; thermal expansion of the stack shrinks that clearance, so a hot clutch
kisses earlier (paper §IX-B). The curve is progressive, F = F_max (e^{a d/d_max} - 1)/(e^a - 1),
and flat at F_max once the cushion is fully compressed (clutch closed).
"""

import numpy as np

from clutch_gym import layout as L
from clutch_gym._jit import njit


@njit
def clearance_mm(theta_cs, pv):
    """Pressure-plate travel from open to the kiss point at cushion temperature theta_cs [C]."""
    return pv[L.CUSHION_CLEARANCE_REF_MM] - pv[L.CUSHION_EXPANSION_MM_PER_K] * (
        theta_cs - pv[L.CUSHION_REFERENCE_TEMPERATURE_C])


@njit
def kiss_point_mm(theta_cs, pv):
    """Throwout-bearing position [mm] where the facings start to carry load."""
    return clearance_mm(theta_cs, pv) * pv[L.CUSHION_LEVER_RATIO]


@njit
def deflection_mm(x_to_mm, theta_cs, pv):
    """Cushion deflection delta [mm] (negative: clutch open) at throwout position x_to."""
    return x_to_mm / pv[L.CUSHION_LEVER_RATIO] - clearance_mm(theta_cs, pv)


@njit
def softening_factor(theta_cs, pv):
    """Load factor of the hot cushion spring, 1 - k max(theta_cs - onset, 0) (1 = cold)."""
    return 1.0 - pv[L.CUSHION_SOFTENING_PER_K] * np.maximum(
        theta_cs - pv[L.CUSHION_SOFTENING_ONSET_C], 0.0)


#: Smallest share of the file's progressivity a hot cushion keeps (a > 0: the curve's formula)
MIN_PROGRESSIVITY_SHARE = 0.05


@njit
def progressivity(theta_cs, pv):
    """The load curve's progressivity a at cushion temperature theta_cs [C] (the file's at the
    reference temperature, changing by ``progressivity_per_K`` per kelvin; kept > 0)."""
    share = 1.0 + pv[L.CUSHION_PROGRESSIVITY_PER_K] * (
        theta_cs - pv[L.CUSHION_REFERENCE_TEMPERATURE_C])
    return pv[L.CUSHION_PROGRESSIVITY] * np.maximum(share, MIN_PROGRESSIVITY_SHARE)


@njit
def cushion_force(delta_mm, theta_cs, pv):
    """Axial clamp load F [N] at deflection delta [mm] and cushion temperature theta_cs [C]."""
    travel = pv[L.CUSHION_TRAVEL_MM]
    a = progressivity(theta_cs, pv)
    d = np.minimum(np.maximum(delta_mm, 0.0), travel)
    return (pv[L.CUSHION_MAX_FORCE_N] * np.expm1(a * d / travel) / np.expm1(a)
            * softening_factor(theta_cs, pv))


@njit
def clamp_force(x_to_mm, theta_cs, pv):
    """F_fc(delta_f(x_pp(x_to, theta_cs), theta_cs)) of eq. (4), N."""
    return cushion_force(deflection_mm(x_to_mm, theta_cs, pv), theta_cs, pv)


@njit
def deflection_for_force(force_N, pv):
    """Inverse of :func:`cushion_force` at the reference temperature: delta [mm] for F [N].

    Force outside [0, F_max] has no deflection; it is clipped to the curve's ends (0 = kiss
    point, F_max = fully compressed), which are the only physical answers.
    """
    travel = pv[L.CUSHION_TRAVEL_MM]
    a = pv[L.CUSHION_PROGRESSIVITY]
    f = np.minimum(np.maximum(force_N / pv[L.CUSHION_MAX_FORCE_N], 0.0), 1.0)
    return travel / a * np.log1p(f * np.expm1(a))
