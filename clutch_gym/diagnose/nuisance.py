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
``(logged - lag_tau(model)) / sqrt(sigma^2 + (d_tau * d lag_tau(model)/dt)^2)``, where
``lag_tau`` is the log's first-order lag, ``sigma`` its noise and ``d_tau`` what is not known
of its lag, carried into the fit as uncertainty. A few kelvin in the steep part of the fade
are then a temperature the data allow, not a friction mismatch.

**The log's lag and noise are the campaign's, taken from the data** (:func:`calibrate_logs`,
run once on the nominal replay before any fit): one TCU and one logger write every run, so
one first-order lag ``tau`` and one noise sigma describe them all. ``tau`` is the lag (on a
grid to :data:`MAX_LAG_S`) with which the nominal model temperature, lag-filtered, best explains
every run's updates when each run may still shift and scale its heating (its unknown initial
temperature and heat share); sigma is the robust spread of what is left, pooled over the
runs. The log is then compared with the *lagged* model temperature, and only the lag's own
uncertainty (its profile-likelihood 95 % half-width, at least :data:`MIN_LAG_UNCERTAINTY_S`)
enters the rate term. Before, the rate term carried a 2 s lag uncertainty: while the
facings heated at 20-60 K/s the log weighed almost nothing, and the initial-temperature and
heat-share nuisances drifted 15-20 K from the truth (to their bounds) to absorb friction
mismatch, a real fade included (proving-ground replica 1, nulls and a 5.6 % fade alike).
"""

from __future__ import annotations

import numpy as np
import scipy.signal
import scipy.stats

from clutch_gym import layout as L
from clutch_gym.physics.actuator import lag_step

from . import replay as R
from .robust import mad_sigma, second_difference_sigma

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
#: Largest lag of a logged temperature estimate the calibration considers, s (TCU thermal
#: models and CAN update intervals: 0.5-2.6 s, mismatch note §3.5)
MAX_LAG_S = 3.0
#: Lag uncertainty of a log no calibration has seen (a recording prepared outside
#: ``pipeline.align_inputs``), s: the unknown lag carried whole, as before calibration existed
UNCALIBRATED_LAG_S = 2.0
#: Step of the lag grid, s, and the smallest lag uncertainty carried into the fit (half a
#: typical 1 Hz update interval: where in its hold a sample was taken is not logged)
LAG_STEP_S = 0.05
MIN_LAG_UNCERTAINTY_S = 0.25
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
    """The logged facing-temperature estimate as a measurement: its update instants, values,
    noise sigma and lag (see the module docstring; :func:`calibrate_logs` sets the last two
    for the campaign)."""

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
        sigma = second_difference_sigma(self.value)
        self.sigma = float(max(0.0 if np.isnan(sigma) else sigma, MIN_TEMPERATURE_SIGMA_C))
        # uncalibrated: no lag modelled, an unknown one carried as uncertainty
        self.lag_s = 0.0
        self.lag_uncertainty_s = UNCALIBRATED_LAG_S

    def lagged(self, t: np.ndarray, theta_model: np.ndarray, lag_s: float | None = None):
        """The model temperature through the log's first-order lag (from rest at its first
        value)."""
        lag_s = self.lag_s if lag_s is None else lag_s
        if lag_s <= 0.0:
            return theta_model
        return first_order_lag(t, theta_model, lag_s)

    def residuals(self, t: np.ndarray, theta_model: np.ndarray) -> np.ndarray:
        """Standardised residuals of the log's updates against the model's facing temperature
        as the log would show it (lagged)."""
        seen = self.lagged(t, theta_model)
        rate = np.gradient(seen, t)[self.index]
        scale = np.sqrt(self.sigma ** 2 + (self.lag_uncertainty_s * rate) ** 2)
        return (self.value - seen[self.index]) / scale


def first_order_lag(t: np.ndarray, y: np.ndarray, tau_s: float) -> np.ndarray:
    """``y`` through a first-order lag of time constant ``tau_s``, starting at rest at
    ``y[0]``: :func:`clutch_gym.physics.actuator.lag_step` (the exact step, towards each
    sample's value) run over the whole signal at its median sample period, as one linear
    filter."""
    period = float(np.median(np.diff(t)))
    keep = float(lag_step(1.0, 0.0, period, tau_s))   # what is left of a unit step
    out, _ = scipy.signal.lfilter([1.0 - keep], [1.0, -keep], y, zi=[keep * y[0]])
    return out


def _heating_fit(value: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Residuals of the log's updates after the run's own offset and heating scale
    (value ~ a + b (seen - seen[0])): what neither the initial temperature nor the heat
    share can take."""
    rise = seen - seen[0]
    basis = np.stack([np.ones_like(rise), rise], axis=1) if np.ptp(rise) > 1e-6 else \
        np.ones((rise.size, 1))
    coef, *_ = np.linalg.lstsq(basis, value, rcond=None)
    return value - basis @ coef


def _campaign_residuals(logged, lag_s: float) -> np.ndarray:
    """Every logged update's residual against the model temperature through ``lag_s``, after
    each run's own offset and heating scale (:func:`_heating_fit`)."""
    return np.concatenate([
        _heating_fit(d.theta_log.value,
                     d.theta_log.lagged(d.t, o[:, R.O_THETA_CM], lag_s)[d.theta_log.index])
        for d, o in logged])


def calibrate_logs(recs, outputs) -> dict | None:
    """Estimate the campaign's facing-temperature log lag and noise from the nominal replay
    ``outputs`` (one per recording in ``recs``) and set them on every recording's log.

    Returns what was found (for ``diagnosis.json``'s input alignment), or None when no
    recording logs the temperature.
    """
    logged = [(d, o) for d, o in zip(recs, outputs, strict=True) if d.theta_log is not None]
    if not logged:
        return None
    lags = np.arange(0.0, MAX_LAG_S + 1e-9, LAG_STEP_S)
    sse = np.array([float(r @ r) for r in (_campaign_residuals(logged, lag) for lag in lags)])
    best = int(np.argmin(sse))
    r = _campaign_residuals(logged, lags[best])
    n_free = sum(min(2, d.theta_log.index.size) for d, _ in logged)
    dof = max(r.size - n_free - 1, 1)
    # robust spread (a few updates in a fast transient do not set the campaign's noise),
    # scaled up for the offsets and heating scales the per-run fits took
    sigma = max(mad_sigma(r) * np.sqrt(r.size / dof), MIN_TEMPERATURE_SIGMA_C)
    # profile likelihood: the lags whose SSE is within chi2(1, 95 %) sigma^2 of the best
    inside = lags[sse <= sse[best] + float(scipy.stats.chi2.ppf(0.95, 1)) * sigma ** 2]
    half = 0.5 * float(inside.max() - inside.min()) + 0.5 * LAG_STEP_S
    uncertainty = max(half, MIN_LAG_UNCERTAINTY_S)
    for d, _ in logged:
        d.theta_log.lag_s = float(lags[best])
        d.theta_log.lag_uncertainty_s = uncertainty
        d.theta_log.sigma = float(sigma)
    return {"lag_s": float(lags[best]), "lag_uncertainty_s": uncertainty,
            "sigma_C": float(sigma), "updates": int(r.size), "recordings": len(logged),
            "meaning": f"the logged facing temperature is read as the model's through a "
                       f"{lags[best]:.2f} s first-order lag (+- {uncertainty:.2f} s) with "
                       f"{sigma:.1f} C noise"}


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
