"""Per-run nuisance parameters: what differs from one recording to the next in a campaign.

A real test campaign never drives the same car twice: a driver, fuel and instrumentation
change the mass, the track has its own grade, and the clutch starts each run at a facing
temperature nobody measured exactly. A campaign-wide module (one mass error for all runs)
cannot absorb a per-run spread; left unmodelled, that spread reads as mismatch. So every
recording carries these nuisance parameters, estimated jointly with the campaign-wide
modules (:func:`clutch_gym.diagnose.fit.fit_joint`), each held near what the sidecar states by a
Gaussian prior whose 95 % half-width is the sidecar's ``[tolerance]`` (or the default below):

==================  ======  ===========================================================
nuisance            unit    acts on (prior: 95 % half-width; default when not stated)
==================  ======  ===========================================================
mass_change         -       vehicle mass x (1 + value)        (tolerance.mass_kg / m;
                                                               default 3 % of the mass)
grade_rad           rad     road grade + value                (tolerance.road_grade_rad;
                                                               default 0.005 rad)
theta_cm0_offset_C  C       initial facing temperature + value (tolerance.theta_cm_C;
                                                               default 15 C when stated or
                                                               logged, 100 C when unknown)
heat_share_change   -       share of the friction work the facing takes x (1 + value)
                                                              (default 25 %)
==================  ======  ===========================================================

Defaults (assumptions): +-3 % mass is a driver and a tank of fuel on a 1300 kg car; +-0.5 %
grade is an unsurveyed, nominally flat test road; a TCU's facing-temperature estimate is good
to 10-20 C (its model ignores the pressure plate's and flywheel's own temperature, mismatch
note §2); the facing's share of the slip heat depends on the unlogged temperatures of the
flywheel and pressure plate, which differ run to run, +-25 %.

**The facing temperature is a state, not an input.** With nuisance estimation the replay's
facing temperature follows the heat balance from the fitted initial temperature, heated by the
replay's own slip power (:mod:`clutch_gym.diagnose.replay`). A logged TCU estimate is a slow,
noisy, lagging measurement of it: each of its updates contributes a residual
``(logged - model) / sqrt(sigma_log^2 + (LAG_S * d theta/dt)^2)``, where ``sigma_log`` is the
channel's own noise (from its update-to-update second differences) and the rate term carries
the unknown lag of the estimate (up to :data:`LAG_S`) into the fit as uncertainty. A few kelvin
in the steep part of the fade are then a temperature the data allow, not a friction mismatch.
"""

from __future__ import annotations

import numpy as np

from clutch_gym import layout as L

from . import replay as R

NAMES = ("mass_change", "grade_rad", "theta_cm0_offset_C", "heat_share_change")
UNITS = ("-", "rad", "C", "-")
N_NU = len(NAMES)
NU_MASS, NU_GRADE, NU_THETA0, NU_HEAT = range(N_NU)

#: Default 95 % half-widths where a sidecar states no tolerance (see the module docstring)
DEFAULT_MASS_FRACTION = 0.03
DEFAULT_GRADE_RAD = 0.005
DEFAULT_THETA_CM0_C = 15.0
UNKNOWN_THETA_CM0_C = 100.0
DEFAULT_HEAT_SHARE = 0.25
#: Largest lag of a logged temperature estimate the fit allows for, s (TCU thermal models
#: and CAN update intervals: 0.5-2.6 s, mismatch note §3.5)
LAG_S = 2.0
#: Smallest noise sigma assumed for a logged temperature estimate, C (its resolution)
MIN_TEMPERATURE_SIGMA_C = 0.5
#: Bound of the optimiser in prior sigmas (a nuisance never leaves +-3 sigma: a larger
#: common shift is a campaign-wide module's to explain)
BOUND_SIGMAS = 3.0
#: 95 % half-width -> sigma
_Z95 = 1.959963984540054


def prior_sigma(rec, params, logged_theta: bool) -> np.ndarray:
    """Prior sigma of each nuisance (physical units) of a recording, from its sidecar."""
    mass = rec.known("mass_kg")
    mass = params.vehicle.mass_kg if mass is None else mass
    tol_m = rec.tolerance("mass_kg")
    frac = tol_m / mass if tol_m is not None else DEFAULT_MASS_FRACTION
    tol_g = rec.tolerance("road_grade_rad", DEFAULT_GRADE_RAD)
    tol_t = rec.tolerance("theta_cm_C")
    if tol_t is None:
        stated = logged_theta or rec.initial("theta_cm_C") is not None
        tol_t = DEFAULT_THETA_CM0_C if stated else UNKNOWN_THETA_CM0_C
    return np.array([frac, tol_g, tol_t, DEFAULT_HEAT_SHARE]) / _Z95


def apply(pv: np.ndarray, cv: np.ndarray, values: np.ndarray) -> None:
    """Put nuisance ``values`` (physical units) into a parameter row and correction vector."""
    pv[L.VEHICLE_MASS_KG] *= 1.0 + values[NU_MASS]
    pv[L.VEHICLE_ROAD_GRADE_RAD] += values[NU_GRADE]
    cv[R.CV_THETA_CM0_OFFSET] += values[NU_THETA0]
    cv[R.CV_HEAT_SHARE] += values[NU_HEAT]


class TemperatureLog:
    """The logged facing-temperature estimate as a measurement: its update instants, values
    and noise sigma (see the module docstring)."""

    def __init__(self, t: np.ndarray, raw: np.ndarray):
        raw = np.asarray(raw, float)
        changes = np.flatnonzero(np.diff(raw) != 0.0) + 1
        # every sample a new value: a fast channel; subsample it to one value per 0.5 s so it
        # does not outweigh the speeds
        if changes.size > 0.2 * raw.size:
            period = float(np.median(np.diff(t)))
            changes = np.arange(1, raw.size, max(int(round(0.5 / period)), 1))
        self.index = np.r_[0, changes].astype(np.int64)
        self.value = raw[self.index]
        d2 = np.diff(self.value, 2)
        if d2.size >= 3:
            mad = np.median(np.abs(d2 - np.median(d2)))
            sigma = mad / 0.6744897501960817 / np.sqrt(6.0)
        else:
            sigma = 0.0
        self.sigma = float(max(sigma, MIN_TEMPERATURE_SIGMA_C))

    def residuals(self, t: np.ndarray, theta_model: np.ndarray) -> np.ndarray:
        """Standardised residuals of the log's updates against the model's facing temperature."""
        rate = np.gradient(theta_model, t)[self.index]
        scale = np.sqrt(self.sigma ** 2 + (LAG_S * rate) ** 2)
        return (self.value - theta_model[self.index]) / scale


def describe(d, values: np.ndarray, half: np.ndarray) -> dict:
    """One recording's nuisance estimates in physical units with 95 % intervals."""
    mass0 = d.pv[L.VEHICLE_MASS_KG]
    grade0 = d.pv[L.VEHICLE_ROAD_GRADE_RAD]
    m = mass0 * (1.0 + values[NU_MASS])
    return {
        "mass_kg": {"value": float(m),
                    "ci95": [float(m - mass0 * half[NU_MASS]), float(m + mass0 * half[NU_MASS])],
                    "stated": float(mass0)},
        "road_grade_rad": {"value": float(grade0 + values[NU_GRADE]),
                           "ci95": [float(grade0 + values[NU_GRADE] - half[NU_GRADE]),
                                    float(grade0 + values[NU_GRADE] + half[NU_GRADE])],
                           "stated": float(grade0)},
        "theta_cm0_C": {"value": float(d.theta_cm0 + values[NU_THETA0]),
                        "ci95": [float(d.theta_cm0 + values[NU_THETA0] - half[NU_THETA0]),
                                 float(d.theta_cm0 + values[NU_THETA0] + half[NU_THETA0])],
                        "stated": float(d.theta_cm0)},
        "heat_share_factor": {"value": float(1.0 + values[NU_HEAT]),
                              "ci95": [float(1.0 + values[NU_HEAT] - half[NU_HEAT]),
                                       float(1.0 + values[NU_HEAT] + half[NU_HEAT])]},
    }
