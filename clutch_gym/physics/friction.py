"""Friction coefficient of the facings, mu(v_s, p, theta_cm) (paper §IV, Figs. 2-3).

* Sliding speed (Fig. 3): mu rises from ``static_ratio * mu_a`` at v_s = 0 to an asymptote
  mu_a, ``1 - (1 - static_ratio) exp(-v_s / v_c)``.
* Contact pressure (Fig. 3): the asymptote is nearly linear in p,
  ``mu_a = clip(mu_ref + slope (p - p_ref), mu_min, mu_max)``.
* Facing temperature (Fig. 2, LuK R-233): a knot table, smooth from 100 to 250 C and falling
  sharply above 250 C as the phenolic resin decomposes.
"""

import numpy as np

from clutch_gym import layout as L
from clutch_gym._jit import njit
from clutch_gym.physics.tables import packed_table


@njit
def temperature_factor(theta_cm, pv):
    """Fade factor f(theta_cm) in [0, 1] from the ``friction.fade_*`` table; theta in C."""
    return packed_table(theta_cm, pv, L.FRICTION_FADE_TEMPERATURE_C, L.FRICTION_FADE_FACTOR,
                        L.FRICTION_FADE_KNOTS)


def shift_fade_table(pv, earlier_C):
    """Move the packed row's fade table ``earlier_C`` kelvin down the temperature axis, in
    place: every fade factor is reached that much earlier (a facing batch that fades at a
    lower temperature than the data sheet's, or facings running that much hotter than the
    temperature the table is read at). The real car's concealed fade and the diagnosis'
    ``fade_shift`` module both change the table through this."""
    k0 = L.FRICTION_FADE_TEMPERATURE_C
    n = int(pv[L.FRICTION_FADE_KNOTS])
    pv[k0:k0 + n] -= earlier_C
    return pv


def shifted_fade_temperatures(temperatures_C, earlier_C) -> tuple[float, ...]:
    """The parameter file's form of :func:`shift_fade_table`: the fade table's temperature
    axis (``friction.fade_temperature_C``) ``earlier_C`` kelvin down."""
    return tuple(float(t) - float(earlier_C) for t in temperatures_C)


@njit
def pressure_asymptote(pressure_MPa, pv):
    """Asymptotic (high sliding speed) mu at contact pressure p [MPa], room temperature."""
    mu = pv[L.FRICTION_ASYMPTOTE_REF] + pv[L.FRICTION_PRESSURE_SLOPE_PER_MPA] * (
        pressure_MPa - pv[L.FRICTION_PRESSURE_REF_MPA])
    return np.minimum(np.maximum(mu, pv[L.FRICTION_ASYMPTOTE_MIN]), pv[L.FRICTION_ASYMPTOTE_MAX])


@njit
def sliding_speed_factor(sliding_speed_m_s, pv):
    """Rise of mu with sliding speed, from ``static_ratio`` at rest to 1 (Fig. 3), times the
    optional linear gradient ``1 + slip_gradient * v_s`` (0 in the paper's map)."""
    v = np.abs(sliding_speed_m_s)
    rise = 1.0 - (1.0 - pv[L.FRICTION_STATIC_RATIO]) * np.exp(
        -v / pv[L.FRICTION_SLIDING_SPEED_SCALE_M_S])
    return rise * (1.0 + pv[L.FRICTION_SLIP_GRADIENT_S_PER_M] * v)


@njit
def friction_coefficient_faded(sliding_speed_m_s, pressure_MPa, fade, pv):
    """mu with the temperature factor ``fade`` = :func:`temperature_factor` given.

    The plant evaluates the fade once per control period (theta_cm is held over it).
    """
    return (pv[L.FRICTION_SCALE] * fade * pressure_asymptote(pressure_MPa, pv)
            * sliding_speed_factor(sliding_speed_m_s, pv))


@njit
def friction_coefficient(sliding_speed_m_s, pressure_MPa, theta_cm, pv):
    """mu(v_s [m/s], p [MPa], theta_cm [C]); v_s = R_m |omega_sl| (paper §V)."""
    return friction_coefficient_faded(sliding_speed_m_s, pressure_MPa,
                                      temperature_factor(theta_cm, pv), pv)
