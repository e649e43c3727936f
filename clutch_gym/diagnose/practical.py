"""Practical significance: the size of a residual in physical units, beside its statistics.

A test that resolves 0.3 noise sigmas over thousands of samples will call a 1 % torque error
"significant"; a calibration engineer will not act on it. Every verdict therefore states the
size of what remains in the units an engineer uses, and a mismatch is reported only when it
is large enough to matter (:data:`thresholds.PRACTICAL_STRUCTURE_SIGMA`,
:data:`thresholds.PRACTICAL_TORQUE_FRACTION`):

=========================  ==============================================================
quantity                   definition
=========================  ==============================================================
speed structure            RMS of the 0.1 s segment means of each speed residual beyond
                           white noise (``fit.structure_test``), in noise sigmas and rad/s
largest segment mean       the largest 0.1 s segment mean of each speed residual, rad/s and
                           in its own noise sigmas (sigma / sqrt(10)), and where it lies: a
                           short event (a lash, a ringing at lock-up) the RMS dilutes; judged
                           on the clutch speed (``thresholds.PRACTICAL_LOCAL_CHANNELS``)
position structure         the same of the bearing-position residual, in noise sigmas and
                           mm, and as the clutch torque it amounts to: times the RMS slope
                           of the TCU's torque map (``tcu.nominal_torque``) at the positions
                           used while slipping, N m and % of the RMS transmitted torque
implied clutch torque      J_e d(r_e)/dt while slipping, r_e the engine-speed residual in
error                      rad/s (derivative by a Savitzky-Golay filter inside each replay
                           window): the torque the model would need to add on the engine
                           side. RMS beyond the noise's own contribution, N m, and as % of
                           the RMS clutch torque transmitted while slipping
mean clutch torque error   the mean of the same while slipping, N m and %
drive torque error         J_v d(r_c)/dt while locked in gear, J_v every inertia behind the
                           clutch at the primary shaft: RMS beyond noise, N m and % of the
                           RMS engine torque while locked (reported only: the vehicle's
                           inertia turns sensor quantisation into apparent N m)
oscillation                the torque amplitude of a strong ripple or judder that
                           ``characterise`` finds (order or fixed-frequency peak against its
                           neighbours), N m and % of the RMS torque transmitted in its mode
                           (:func:`oscillation_matters`)
=========================  ==============================================================

The segment means cannot see an oscillation faster than a 0.1 s segment (a judder at 5-20 Hz,
a clutch-order ripple at 10-30 Hz): it averages out inside each segment, and the implied
clutch torque's derivative filter attenuates it. Its size is therefore the amplitude the
spectral test estimates, judged against the same PRACTICAL_TORQUE_FRACTION as a torque error:
the accuracy band of a torque model bounds the error at every instant, and a ripple leaves it
when its amplitude does.
"""

from __future__ import annotations

import numpy as np
import scipy.signal

from clutch_gym.physics.driveline import clutch_side_inertia, engine_inertia, total_ratio
from clutch_gym.tcu import nominal_torque

from . import replay as R
from . import thresholds as T
from .data import (
    LOCKED,
    SLIPPING,
    WINDOW_DERIVATIVE_ORDER,
    WINDOW_DERIVATIVE_SAMPLES,
    Prepared,
    window_derivative,
)
from .robust import second_difference_sigma


def _derivative_in_windows(d: Prepared, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(dy/dt, valid mask, noise gain) by the Savitzky-Golay filter run inside each window
    (``data.window_derivative``)."""
    out, valid = window_derivative(d, y)
    dt = float(np.median(np.diff(d.t)))
    coeffs = scipy.signal.savgol_coeffs(WINDOW_DERIVATIVE_SAMPLES, WINDOW_DERIVATIVE_ORDER,
                                        deriv=1, delta=dt)
    return out, valid, float(np.sqrt(np.sum(coeffs ** 2)))


def _white_sd(r: np.ndarray) -> float:
    sigma = second_difference_sigma(r)
    return 0.0 if np.isnan(sigma) else sigma


def _excess_rms(x: np.ndarray, noise_sd: float) -> float:
    if x.size == 0:
        return 0.0
    return float(np.sqrt(max(np.mean(x ** 2) - noise_sd ** 2, 0.0)))


#: half-step of the torque map's central difference [mm]
_SLOPE_STEP_MM = 0.01


def _map_slopes(d: Prepared, x_used: np.ndarray) -> np.ndarray:
    """|d T / d x_to| [N m/mm] of the TCU's torque map at the positions ``x_used``."""
    pv, h = d.pv, _SLOPE_STEP_MM
    return np.array([abs(nominal_torque(x + h, pv) - nominal_torque(x - h, pv)) / (2 * h)
                     for x in x_used])


def size(recs: list[Prepared], evaluation, structure: dict) -> dict:
    """The physical size of a model's residuals (see the module docstring)."""
    slip_err, slip_tq, lock_err, lock_tq = [], [], [], []
    position_slopes = []
    slip_noise, lock_noise = [], []
    sigmas: dict[str, list[float]] = {}
    for d, out, res in zip(recs, evaluation.outputs, evaluation.residuals, strict=True):
        for i, ch in enumerate(d.channels):
            sigmas.setdefault(ch.name, []).append(ch.sigma)
            if ch.name == "x_to_mm":
                sel = (d.mode == SLIPPING) & ch.use
                position_slopes.append(_map_slopes(d, out[sel, R.O_X_USED]))
            if ch.name not in ("omega_e_rad_s", "omega_c_rad_s"):
                continue
            deriv, valid, gain = _derivative_in_windows(d, res[i] * ch.sigma)
            # the residual's own white-noise level (second differences), which a quantised or
            # filtered sensor makes differ from the raw channel's
            noise = _white_sd(res[i][ch.use] * ch.sigma)
            if ch.name == "omega_e_rad_s":
                sel = valid & (d.mode == SLIPPING) & ch.use
                j = engine_inertia(d.pv)
                slip_err.append(j * deriv[sel])
                slip_tq.append(out[sel, R.O_TFC])
                slip_noise.append(np.full(int(sel.sum()), j * gain * noise))
            else:
                sel = valid & (d.mode == LOCKED) & (d.gear > 0) & ch.use
                if not sel.any():
                    continue
                gears = d.gear[sel]
                j = np.array([engine_inertia(d.pv) + clutch_side_inertia(
                    total_ratio(int(g), d.pv), d.pv) for g in gears])
                lock_err.append(j * deriv[sel])
                lock_tq.append(d.te[sel])
                lock_noise.append(j * gain * noise)

    def cat(chunks):
        return np.concatenate(chunks) if chunks else np.zeros(0)

    se, st, sn = cat(slip_err), cat(slip_tq), cat(slip_noise)
    le, lt, ln = cat(lock_err), cat(lock_tq), cat(lock_noise)
    slip_rms_tq = float(np.sqrt(np.mean(st ** 2))) if st.size else 0.0
    lock_rms_tq = float(np.sqrt(np.mean(lt ** 2))) if lt.size else 0.0
    clutch_err = _excess_rms(se, float(np.sqrt(np.mean(sn ** 2))) if sn.size else 0.0)
    drive_err = _excess_rms(le, float(np.sqrt(np.mean(ln ** 2))) if ln.size else 0.0)
    mean_err = float(np.mean(se)) if se.size else 0.0

    def pct(a, b):
        return 100.0 * a / b if b > 0 else 0.0

    slopes = cat(position_slopes)
    slope_rms = float(np.sqrt(np.mean(slopes ** 2))) if slopes.size else 0.0
    speeds = {}
    for name, v in structure["channels"].items():
        sigma = float(np.median(sigmas.get(name, [np.nan])))
        speeds[name] = {"structure_sigma": v["structure_sigma"],
                        "structure": v["structure_sigma"] * sigma, "noise_sigma": sigma,
                        "unit": "mm" if name == "x_to_mm" else "rad/s"}
        if name == "x_to_mm":
            nm = speeds[name]["structure"] * slope_rms
            speeds[name].update(torque_equivalent_Nm=nm, map_slope_rms_Nm_mm=slope_rms,
                                torque_equivalent_pct=pct(nm, slip_rms_tq))
        elif "peak" in v:
            speeds[name].update({k: v[k] for k in ("peak", "peak_sigma", "peak_recording",
                                                   "peak_time_s")})

    return {
        "channels": speeds,
        "clutch_torque_error_Nm": clutch_err,
        "clutch_torque_error_pct": pct(clutch_err, slip_rms_tq),
        "clutch_torque_mean_error_Nm": mean_err,
        "clutch_torque_mean_error_pct": pct(abs(mean_err), slip_rms_tq),
        "clutch_torque_transmitted_rms_Nm": slip_rms_tq,
        "drive_torque_error_Nm": drive_err,
        "drive_torque_error_pct": pct(drive_err, lock_rms_tq),
        "engine_torque_locked_rms_Nm": lock_rms_tq,
    }


#: ``characterise`` kinds that are oscillations faster than the 0.1 s segments
OSCILLATION_KINDS = ("clutch_order_ripple", "engine_order_ripple", "judder_band")


def oscillation_matters(sz: dict, candidates: list[dict]) -> list[str]:
    """Sentences for each strong oscillation among ``characterise``'s ``candidates`` whose
    torque amplitude is at least PRACTICAL_TORQUE_FRACTION of the RMS torque transmitted in
    its mode (the engine torque while locked, the clutch torque while slipping); empty: none
    matters."""
    why = []
    for c in candidates:
        if c["kind"] not in OSCILLATION_KINDS or not c.get("strong"):
            continue
        ev = c["evidence"]
        locked = ev.get("mode") == "locked"
        ref = sz["engine_torque_locked_rms_Nm" if locked else "clutch_torque_transmitted_rms_Nm"]
        amplitude = float(ev.get("torque_amplitude_Nm", 0.0))
        if ref > 0 and amplitude >= T.PRACTICAL_TORQUE_FRACTION * ref:
            why.append(f"{c['kind']} of {amplitude:.2f} N m amplitude = "
                       f"{100 * amplitude / ref:.1f} % of the {'engine' if locked else 'clutch'}"
                       f" torque transmitted ({ref:.0f} N m RMS) >= "
                       f"{100 * T.PRACTICAL_TORQUE_FRACTION:.0f} %")
    return why


def matters(sz: dict) -> tuple[bool, list[str]]:
    """Whether a residual of this physical size is worth acting on, and why (sentences)."""
    why = []
    for name, v in sz["channels"].items():
        if v["structure_sigma"] < T.PRACTICAL_STRUCTURE_SIGMA:
            continue
        if v["unit"] == "mm":
            # a position error matters by the clutch torque it moves, judged as the torque
            # errors are
            if v.get("torque_equivalent_pct", 0.0) >= 100.0 * T.PRACTICAL_TORQUE_FRACTION:
                why.append(f"{name} structure {v['structure_sigma']:.2f} noise sigmas "
                           f"({v['structure']:.3g} mm, {v['torque_equivalent_Nm']:.2f} N m "
                           f"of clutch torque = {v['torque_equivalent_pct']:.1f} % of the "
                           f"transmitted) >= {T.PRACTICAL_STRUCTURE_SIGMA} sigma and "
                           f"{100 * T.PRACTICAL_TORQUE_FRACTION:.0f} %")
        elif v["structure"] >= T.PRACTICAL_SPEED_RAD_S:
            why.append(f"{name} structure {v['structure_sigma']:.2f} noise sigmas "
                       f"({v['structure']:.3g} {v['unit']}) >= "
                       f"{T.PRACTICAL_STRUCTURE_SIGMA} sigma and "
                       f"{T.PRACTICAL_SPEED_RAD_S} {v['unit']}")
    # a short event: the clutch speed off the model by the lock-up slip band over 0.1 s
    for name in T.PRACTICAL_LOCAL_CHANNELS:
        v = sz["channels"].get(name, {})
        if (v.get("peak", 0.0) >= T.PRACTICAL_LOCAL_SPEED_RAD_S
                and v.get("peak_sigma", 0.0) >= T.PRACTICAL_LOCAL_SIGMA):
            why.append(f"{name} departs by {v['peak']:.2f} {v['unit']} over 0.1 s "
                       f"({v['peak_sigma']:.1f} sigmas of a 0.1 s mean) in "
                       f"{v['peak_recording']} at {v['peak_time_s']:.2f} s >= "
                       f"{T.PRACTICAL_LOCAL_SPEED_RAD_S} {v['unit']} (the lock-up slip band) "
                       f"and {T.PRACTICAL_LOCAL_SIGMA} sigmas")
    # the drive-torque error is reported, not judged: behind the clutch the vehicle's inertia
    # multiplies the clutch-speed sensor's quantisation into several N m of apparent error
    for key, label in (("clutch_torque_error_pct", "implied clutch-torque error"),
                       ("clutch_torque_mean_error_pct", "mean implied clutch-torque error")):
        if sz[key] >= 100.0 * T.PRACTICAL_TORQUE_FRACTION:
            nm = sz[key.replace("_pct", "_Nm")]
            why.append(f"{label} {abs(nm):.2f} N m = {sz[key]:.1f} % of the transmitted "
                       f"torque >= {100 * T.PRACTICAL_TORQUE_FRACTION:.0f} %")
    return bool(why), why


def sentence(sz: dict) -> str:
    """One line stating the size of a residual in physical units."""
    parts = [f"{n} {v['structure_sigma']:.2f} sigma ({v['structure']:.3g} {v['unit']}"
             + (f", {v['torque_equivalent_Nm']:.2f} N m" if "torque_equivalent_Nm" in v else "")
             + (f"; at most {v['peak']:.2f} {v['unit']} over 0.1 s" if "peak" in v else "")
             + ")" for n, v in sz["channels"].items()]
    parts.append(f"implied clutch-torque error {sz['clutch_torque_error_Nm']:.2f} N m RMS "
                 f"({sz['clutch_torque_error_pct']:.1f} % of "
                 f"{sz['clutch_torque_transmitted_rms_Nm']:.0f} N m), mean "
                 f"{sz['clutch_torque_mean_error_Nm']:+.2f} N m")
    parts.append(f"drive-torque error while locked {sz['drive_torque_error_Nm']:.2f} N m RMS "
                 f"({sz['drive_torque_error_pct']:.1f} %)")
    return "; ".join(parts)
