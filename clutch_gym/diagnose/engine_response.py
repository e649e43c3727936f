"""The engine's answer to the TCU's torque request: its transport delay and manifold lag.

A recording that logs the torque the TCU requested (``T_e_req_Nm``, its torque
intervention) beside the ECU's torque (``T_e_Nm``) shows how the engine answers a request:
the vehicle-fidelity engine delays it (``engine.torque_delay_s``), passes it through a
first-order manifold lag (``torque_lag_rise_s`` while rising, ``torque_lag_fall_s`` while
falling), adds the idle governor and holds it inside its rate limit and envelope
(``clutch_gym.physics.engine``). None of that is seen by the speed residuals the rest of
the diagnosis works on: the replay drives the model with the logged ECU torque, which comes
after all of it. A controller designed on the simulator meets every millisecond of it.

:func:`identify` replays each recording's request through the same physics functions the
plant steps (:func:`~clutch_gym.physics.engine.idle_governor`,
:func:`~clutch_gym.physics.engine.manifold_lag`,
:func:`~clutch_gym.physics.engine.engine_torque`, the delay by linear interpolation of the
request as the plant's command history does) and fits the three time constants by least
squares to the ECU torque, shifted by the input alignment's whole samples (its log's own
transport delay against the speeds, :func:`clutch_gym.diagnose.pipeline.align_inputs`):
what is left is the engine's. Samples where the idle governor acts are left out of the fit
(a governor other than the file's would be read as a lag). The 95 % intervals come from the
Jacobian, the residual variance inflated for its autocorrelation (lag-1, AR(1) factor).

The file's timing is replaced (``fitted_params.toml``) when a fitted constant lies more than
:data:`NEGLIGIBLE_S` from the file's and the file's value is outside its interval: then all
three are written, with a note. Reported under ``engine_response`` in ``diagnosis.json``;
not a module of the library (it explains no speed residual) and not part of the verdict.
"""

from __future__ import annotations

import numpy as np

from clutch_gym import layout as L
from clutch_gym._jit import njit
from clutch_gym.params import pack
from clutch_gym.physics.engine import engine_torque, idle_governor, manifold_lag

from .library import ENGINE_TIMING_NEGLIGIBLE_S

#: A fitted time constant this close to the file's leaves the file's timing in place: the
#: library's engine timing parameters are judged at the same distance (thresholds.py,
#: eleventh change: a 5 ms timing error moves a 10 ms-sampled torque by half a sample)
NEGLIGIBLE_S = ENGINE_TIMING_NEGLIGIBLE_S
#: Search ranges [s]: delay, rise lag, fall lag (the library's engine_torque_lag range)
BOUNDS = ((0.0, 0.2), (0.0, 0.4), (0.0, 0.4))
NAMES = ("torque_delay_s", "torque_lag_rise_s", "torque_lag_fall_s")
_LAYOUT = (L.ENGINE_TORQUE_DELAY_S, L.ENGINE_TORQUE_LAG_RISE_S, L.ENGINE_TORQUE_LAG_FALL_S)
#: Fewest fitted samples (a few torque steps' worth at 10 ms)
MIN_SAMPLES = 50


@njit
def replay(t, request, omega_e, te0, pv):
    """The ECU torque [N m] at each sample ``t`` [s] for the logged ``request`` [N m] and
    engine speed ``omega_e`` [rad/s], from ``te0`` at rest; ``pv`` carries the engine
    (its delay, lags, governor, rate limit and envelope). Also returns the governor's
    torque at each sample (the fit leaves out where it acts)."""
    n = t.shape[0]
    out = np.empty(n)
    gov = np.empty(n)
    delay = pv[L.ENGINE_TORQUE_DELAY_S]
    lag = te0
    te = te0
    integral = 0.0
    for k in range(n):
        dt = t[k] - t[k - 1] if k > 0 else (t[1] - t[0] if n > 1 else 0.01)
        # the request at t_k - delay, linearly interpolated (the plant's command history
        # does the same at its control period); before the log, its first value
        tq = t[k] - delay
        if tq <= t[0]:
            delayed = request[0]
        else:
            j = np.searchsorted(t, tq) - 1
            f = (tq - t[j]) / (t[j + 1] - t[j])
            delayed = (1.0 - f) * request[j] + f * request[j + 1]
        g, integral = idle_governor(omega_e[k], integral, dt, pv)
        lag = manifold_lag(delayed + g, lag, dt, pv)
        te = engine_torque(lag, te, omega_e[k], dt, pv)
        out[k] = te
        gov[k] = g
    return out, gov


def _series(rec, shift: int, pv):
    """(t, request held in [T_e^min, T_e^max] as the plant holds its command before the
    delay, omega_e, ECU torque moved ``shift`` samples earlier (the alignment)) of one
    recording, over the samples the shift leaves."""
    t = np.asarray(rec.t_s, float)
    req = np.clip(np.asarray(rec.T_e_req_Nm, float), pv[L.ENGINE_TORQUE_MIN_NM],
                  pv[L.ENGINE_TORQUE_MAX_NM])
    te = np.asarray(rec.T_e_Nm, float)
    we = np.asarray(rec.omega_e_rad_s, float)
    n = t.size - shift
    # the ECU torque of sample k + shift is the engine's at k (the log is late)
    return t[:n], req[:n], we[:n], te[shift:shift + n]


def identify(recordings, alignment: dict, params) -> dict:
    """The engine's delay and lags from every recording that logs ``T_e_req_Nm``; ``params``
    the vehicle's parameter file (its engine's envelope, governor, rate limit and the timing
    it states). Returns diagnosis.json's ``engine_response`` block."""
    from scipy.optimize import least_squares

    with_req = [r for r in recordings if getattr(r, "T_e_req_Nm", None) is not None]
    if not with_req:
        return {"identified": False,
                "why": "no recording logs the torque request (T_e_req_Nm): the engine's "
                       "delay and lag act before the logged ECU torque, which the replay "
                       "drives the model with, so nothing here can see them"}
    shift = max(0, -int(alignment.get("T_e_Nm", {}).get("samples", 0)))
    pv0 = pack(params)
    file_values = np.array([pv0[i] for i in _LAYOUT])
    series = [_series(r, shift, pv0) for r in with_req]

    def residuals(theta):
        pv = pv0.copy()
        for i, v in zip(_LAYOUT, theta, strict=True):
            pv[i] = v
        parts = []
        for t, req, we, te in series:
            model, gov = replay(t, req, we, float(te[0]), pv)
            parts.append((te - model)[gov == 0.0])
        return np.concatenate(parts)

    r_file = residuals(file_values)
    n_fit = r_file.size
    if n_fit < MIN_SAMPLES:
        return {"identified": False,
                "why": f"{n_fit} samples outside the idle governor's action < {MIN_SAMPLES}"}
    lo = np.array([b[0] for b in BOUNDS])
    hi = np.array([b[1] for b in BOUNDS])
    best = None
    # a delay is not convex in least squares: start from the file's timing, from none and
    # from a mid-range one; keep the smallest cost
    for start in (np.clip(file_values, lo, hi), np.zeros(3), np.array([0.02, 0.05, 0.02])):
        fit = least_squares(residuals, np.clip(start, lo, hi), bounds=(lo, hi),
                            diff_step=1e-3, x_scale=0.01)
        if best is None or fit.cost < best.cost:
            best = fit
    r = best.fun
    n, p = r.size, len(NAMES)
    s2 = float(r @ r) / max(n - p, 1)
    rho = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if n > 2 and np.std(r) > 0 else 0.0
    rho = min(max(rho, 0.0), 0.95)
    inflate = (1.0 + rho) / (1.0 - rho)
    jac = best.jac
    # pinv: a constant at its bound (a lag of 0) leaves a zero column, which it tolerates
    cov = np.linalg.pinv(jac.T @ jac) * s2 * inflate
    half = 1.96 * np.sqrt(np.clip(np.diag(cov), 0.0, None))
    file_rms = float(np.sqrt(np.mean(r_file ** 2)))
    fit_rms = float(np.sqrt(np.mean(r ** 2)))
    out_params = {}
    differs = []
    for k, name in enumerate(NAMES):
        v = float(best.x[k])
        ci = [float(max(v - half[k], lo[k])), float(min(v + half[k], hi[k]))]
        out_params[name] = {"value": v, "ci95": ci, "unit": "s",
                            "file": float(file_values[k])}
        if (abs(v - file_values[k]) > NEGLIGIBLE_S
                and not ci[0] <= file_values[k] <= ci[1]):
            differs.append(name)
    statement = (f"the engine answers a torque request after {1e3 * best.x[0]:.0f} ms, "
                 f"rising with a {1e3 * best.x[1]:.0f} ms and falling with a "
                 f"{1e3 * best.x[2]:.0f} ms lag (the file: {1e3 * file_values[0]:.0f} ms, "
                 f"{1e3 * file_values[1]:.0f} / {1e3 * file_values[2]:.0f} ms)")
    return {"identified": True, "statement": statement, "params": out_params,
            "differs_from_file": differs, "written": bool(differs),
            "recordings": [r.name for r in with_req], "samples": int(n),
            "ecu_torque_shift_samples": shift,
            "rms_error_Nm": {"file": file_rms, "fitted": fit_rms},
            "negligible_s": NEGLIGIBLE_S}


def to_params(params, notes: list, block: dict):
    """Write an identified engine timing that differs from the file's into the parameters
    (all three constants, with a note); otherwise return them unchanged."""
    if not block.get("written"):
        return params, notes
    # to 0.1 ms, far below what a 10 ms log resolves: a fitted 1e-10 s is a zero
    values = {name: round(block["params"][name]["value"], 4) for name in NAMES}
    note = (f"engine timing from the logged torque request: {block['statement']}; "
            f"ECU torque predicted from the request to {block['rms_error_Nm']['fitted']:.2f} "
            f"N m RMS (the file's timing: {block['rms_error_Nm']['file']:.2f})")
    return params.replace(engine=values), notes + [note]

