"""The mismatch map: where the nominal simulator's residuals sit (diagnosis step 2).

Residuals (windowed replay, in noise sigmas) are cut by

* **mode** (open / slipping / locked / shifting),
* **operating region**: quantile bins of bearing position, slip speed, facing temperature,
  cumulative slip energy, and gear,
* **time within the event**: since the recording started and since lock-up,
* **frequency**: the residual spectrum while locked (a peak after lock-up points to
  driveline compliance) and while slipping (judder),
* **lag** against the inputs: cross-correlation with the engine-torque and bearing-command
  increments (a positive-lag peak means a delay or unmodelled dynamics),

and a **torque-domain residual**: while slipping, the clutch torque implied by the measured
engine dynamics, T_e - b_e w_e - J_e dw_e/dt (derivative by a Savitzky-Golay filter), minus
the model's clutch torque.

Every cell carries its mean, the number of effective samples behind it and a z score
(mean * sqrt(n_eff) / sd) and, since windowed residuals have their window means removed, the
z of its excess power over white noise ((mean(r^2) - 1) sqrt(n / 2)); cells are called out at
|z| > Z_CELL, a Bonferroni-like bound for the few hundred cells of a map. Spectral peaks are
named only from 3 Hz up (two Welch bins): below that the residual is a drift, not a mode.
"""

from __future__ import annotations

import numpy as np
import scipy.signal

from clutch_gym import layout as L
from clutch_gym.physics.driveline import engine_inertia

from . import replay as R
from .data import LOCKED, MODES, SLIPPING, Prepared, effective_samples

#: |z| of a map cell called significant (two-sided 1e-4 over ~300 cells ~ Bonferroni 0.03)
Z_CELL = 4.5
#: RMS (noise sigmas) a cell needs besides its power z to be called out
RMS_CELL = 1.5
#: Quantile bins per operating-region variable
BINS = 5


def _cell(values: np.ndarray) -> dict:
    n = values.size
    if n < 5:
        return {"n": int(n), "n_eff": float(n), "mean": float("nan"), "rms": float("nan"),
                "z": 0.0, "rms_z": 0.0}
    n_eff = effective_samples(values)
    sd = float(values.std(ddof=1))
    mean = float(values.mean())
    z = mean * np.sqrt(n_eff) / sd if sd > 0 else 0.0
    # windowed residuals have their window means removed, so a mismatch shows in a cell as
    # excess power more than as a mean: mean(r^2) against 1 (white noise of unit variance)
    power = float(np.mean(values ** 2))
    return {"n": int(n), "n_eff": float(n_eff), "mean": mean, "rms": float(np.sqrt(power)),
            "z": float(z), "rms_z": float((power - 1.0) * np.sqrt(n / 2.0))}


def _region_variables(d: Prepared, out: np.ndarray) -> dict[str, np.ndarray]:
    slip_power = np.abs(out[:, R.O_TFC] * (out[:, R.O_WE] - out[:, R.O_WC]))
    energy = np.concatenate([[0.0], np.cumsum(0.5 * (slip_power[1:] + slip_power[:-1])
                                              * np.diff(d.t))]) / 1e3
    locked = np.flatnonzero(d.mode == LOCKED)
    since_lock = np.full(d.n, np.nan)
    if locked.size:
        since_lock[locked[0]:] = d.t[locked[0]:] - d.t[locked[0]]
    # region variables come from the model, not the measurement: binning a residual by a
    # noisy measured variable it shares noise with would bias every bin's mean
    has_ref = not np.isnan(d.x_ref[0])
    return {
        "x_to_mm": out[:, R.O_X_MODEL] if has_ref else out[:, R.O_X_USED],
        "slip_rad_s": np.abs(out[:, R.O_WE] - out[:, R.O_WC]),
        "theta_cm_C": out[:, R.O_THETA_CM],
        "slip_energy_kJ": energy,
        "gear": d.gear.astype(float),
        "time_s": d.t - d.t[0],
        "time_since_lockup_s": since_lock,
    }


def mismatch_map(recs: list[Prepared], outs: list[np.ndarray], residuals: list) -> dict:
    """The map of the residuals of one model over all recordings (see the module doc)."""
    names = []
    for d in recs:
        for ch in d.channels:
            if ch.name not in names:
                names.append(ch.name)
    result: dict = {"by_mode": {}, "by_region": {}, "by_recording": {}, "frequency": {},
                    "lag": {}, "torque_domain": {}}
    # pooled arrays per channel
    pooled: dict[str, dict[str, list]] = {n: {"r": [], "mode": [], "rec": []} for n in names}
    regions: dict[str, dict[str, list]] = {n: {} for n in names}
    for j, (d, out, res) in enumerate(zip(recs, outs, residuals, strict=True)):
        variables = _region_variables(d, out)
        for i, ch in enumerate(d.channels):
            use = ch.use
            pooled[ch.name]["r"].append(res[i][use])
            pooled[ch.name]["mode"].append(d.mode[use])
            pooled[ch.name]["rec"].append(np.full(int(use.sum()), j))
            for var, values in variables.items():
                regions[ch.name].setdefault(var, []).append(values[use])
    for name in names:
        r = np.concatenate(pooled[name]["r"])
        mode = np.concatenate(pooled[name]["mode"])
        rec = np.concatenate(pooled[name]["rec"])
        result["by_mode"][name] = {MODES[m]: _cell(r[mode == m]) for m in range(len(MODES))
                                   if np.any(mode == m)}
        result["by_recording"][name] = {recs[j].name: _cell(r[rec == j])
                                        for j in range(len(recs)) if np.any(rec == j)}
        result["by_region"][name] = {}
        for var, chunks in regions[name].items():
            v = np.concatenate(chunks)
            ok = np.isfinite(v)
            if ok.sum() < 20:
                continue
            if var == "gear":
                edges = np.unique(v[ok])
                cells = {f"{int(g)}": _cell(r[ok & (v == g)]) for g in edges}
            else:
                edges = np.unique(np.quantile(v[ok], np.linspace(0, 1, BINS + 1)))
                cells = {}
                for a, b in zip(edges[:-1], edges[1:], strict=False):
                    sel = ok & (v >= a) & ((v < b) | (b == edges[-1]))
                    cells[f"{a:.3g}-{b:.3g}"] = _cell(r[sel])
            result["by_region"][name][var] = cells
    result["frequency"] = _spectra(recs, residuals)
    result["lag"] = _lags(recs, residuals)
    result["torque_domain"] = _torque_domain(recs, outs)
    return result


def _runs(mask: np.ndarray, min_len: int):
    idx = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    for a, b in zip(idx[::2], idx[1::2], strict=False):
        if b - a >= min_len:
            yield a, b


def _spectra(recs: list[Prepared], residuals: list) -> dict:
    """Residual power spectrum per channel in locked and slipping runs (Welch, >= 0.64 s)."""
    out: dict = {}
    for mode_id in (LOCKED, SLIPPING):
        mode = MODES[mode_id]
        for ci, name in enumerate(("omega_e_rad_s", "omega_c_rad_s")):
            spectra = []
            fs_all = []
            for d, res in zip(recs, residuals, strict=True):
                fs = 1.0 / np.median(np.diff(d.t))
                for a, b in _runs(d.mode == mode_id, 64):
                    f, pxx = scipy.signal.welch(res[ci][a:b], fs=fs, nperseg=64)
                    spectra.append(pxx)
                    fs_all.append(f)
            if not spectra:
                continue
            f = fs_all[0]
            pxx = np.mean(spectra, axis=0)
            band = (f >= 1.0) & (f <= 20.0)
            if not band.any():
                continue
            k = np.argmax(np.where(band, pxx, -np.inf))
            floor = float(np.median(pxx[f > 1.0]))
            out.setdefault(name, {})[mode] = {
                "peak_hz": float(f[k]), "peak_over_median": float(pxx[k] / floor) if floor > 0
                else float("inf"), "segments": len(spectra)}
    return out


def _lags(recs: list[Prepared], residuals: list, max_lag: int = 15) -> dict:
    """Cross-correlation of the omega_e residual with input increments, lags in samples."""
    out: dict = {}
    inputs = {"T_e_Nm": lambda d: d.te, "x_to_ref_mm": lambda d: d.x_ref}
    for inp, get in inputs.items():
        acc = np.zeros(2 * max_lag + 1)
        count = 0
        for d, res in zip(recs, residuals, strict=True):
            u = get(d)
            if np.isnan(u[0]):
                continue
            du = np.diff(u, prepend=u[0])
            if du.std() == 0:
                continue
            du = (du - du.mean()) / du.std()
            r = res[0]
            for j, lag in enumerate(range(-max_lag, max_lag + 1)):
                if lag >= 0:
                    acc[j] += float(np.dot(r[lag:], du[:d.n - lag]))
                else:
                    acc[j] += float(np.dot(r[:lag], du[-lag:]))
            count += d.n
        if count == 0:
            continue
        xc = acc / count
        k = int(np.argmax(np.abs(xc)))
        out[inp] = {"peak_lag_samples": k - max_lag, "peak_correlation": float(xc[k]),
                    "band_99": float(2.58 / np.sqrt(count))}
    return out


def _torque_domain(recs: list[Prepared], outs: list[np.ndarray]) -> dict:
    """Implied minus modelled clutch torque while slipping, by facing temperature and x_to."""
    implied, model, theta, x = [], [], [], []
    for d, out in zip(recs, outs, strict=True):
        if d.n < 11:
            continue
        dt = float(np.median(np.diff(d.t)))
        we = d.channels[0].measured
        dwe = scipy.signal.savgol_filter(we, 11, 2, deriv=1, delta=dt)
        t_clutch = (d.te - d.pv[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * we
                    - engine_inertia(d.pv) * dwe)
        sel = (d.mode == SLIPPING) & (np.abs(d.slip) > 5.0)
        implied.append(t_clutch[sel])
        model.append(np.abs(out[sel, R.O_TFC]) * np.sign(d.slip[sel]))
        theta.append(out[sel, R.O_THETA_CM])
        x.append(out[sel, R.O_X_USED])
    if not implied or sum(a.size for a in implied) < 20:
        return {}
    diff = np.concatenate(implied) - np.concatenate(model)
    theta = np.concatenate(theta)
    x = np.concatenate(x)
    result = {"all": _cell(diff), "by_theta_cm_C": {}, "by_x_to_mm": {}}
    for var, v in (("by_theta_cm_C", theta), ("by_x_to_mm", x)):
        edges = np.unique(np.quantile(v, np.linspace(0, 1, BINS + 1)))
        for a, b in zip(edges[:-1], edges[1:], strict=False):
            sel = (v >= a) & ((v < b) | (b == edges[-1]))
            result[var][f"{a:.3g}-{b:.3g}"] = _cell(diff[sel])
    return result


def _notable(c: dict) -> bool:
    return abs(c["z"]) > Z_CELL or (c["rms_z"] > Z_CELL and c["rms"] >= RMS_CELL)


def significant_cells(mmap: dict, limit: int = 8) -> list[dict]:
    """The map's significant cells, strongest first: channel, where, mean and RMS (sigma),
    z of the mean and of the excess power."""
    cells = []
    for name, variables in mmap["by_region"].items():
        for var, bins in variables.items():
            for label, c in bins.items():
                if _notable(c):
                    cells.append({"channel": name, "where": f"{var} {label}", **c})
    td = mmap.get("torque_domain", {})
    for var in ("by_theta_cm_C", "by_x_to_mm"):
        for label, c in td.get(var, {}).items():
            if abs(c["z"]) > Z_CELL:
                cells.append({"channel": "clutch torque (implied - model), N m",
                              "rms_z": 0.0,
                              "where": f"slipping, {var[3:]} {label}", **c})
    cells.sort(key=lambda c: -max(abs(c["z"]), c.get("rms_z", 0.0)))
    return cells[:limit]


def describe(mmap: dict, structure: dict) -> list[str]:
    """Plain sentences saying where the simulator is wrong."""
    lines = []
    for name, v in structure["channels"].items():
        if name in structure["significant"]:
            lines.append(f"{name}: structured residual {v['structure_sigma']:.2f} noise sigmas "
                         f"(p = {v['p_value']:.1e} over {v['segments']} segments)")
    for name, modes in mmap["by_mode"].items():
        worst = max(modes.items(), key=lambda kv: kv[1]["rms"] if np.isfinite(kv[1]["rms"])
                    else -1.0)
        if name in structure["significant"]:
            lines.append(f"{name} residual is largest while {worst[0]} (RMS "
                         f"{worst[1]['rms']:.2f} sigma, mean {worst[1]['mean']:+.2f} sigma, "
                         f"n_eff {worst[1]['n_eff']:.0f})")
    for c in significant_cells(mmap, limit=6):
        lines.append(f"{c['channel']} at {c['where']}: RMS {c['rms']:.2f}, mean "
                     f"{c['mean']:+.2f} (z of mean {c['z']:+.1f}, of excess power "
                     f"{c.get('rms_z', 0.0):.0f}; n {c['n']}, n_eff {c['n_eff']:.0f})")
    for name, modes in mmap.get("frequency", {}).items():
        for mode, v in modes.items():
            if (v["peak_over_median"] > 8.0 and v["peak_hz"] >= 3.0
                    and name in structure["significant"]):
                lines.append(f"{name} residual spectrum while {mode} peaks at "
                             f"{v['peak_hz']:.1f} Hz ({v['peak_over_median']:.0f}x the median)")
    for inp, v in mmap.get("lag", {}).items():
        if abs(v["peak_correlation"]) > v["band_99"] and v["peak_lag_samples"] > 0 \
                and structure["significant"]:
            lines.append(f"omega_e residual follows {inp} increments by "
                         f"{v['peak_lag_samples']} samples (r = {v['peak_correlation']:+.3f}, "
                         f"99 % band {v['band_99']:.3f})")
    return lines
