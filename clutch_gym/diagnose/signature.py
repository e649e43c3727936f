"""Signature checks: does a module explain the residual where and how its physics acts?

Lowering the SSE is not enough. A module with one free gradient (mu changing with sliding
speed) can lower the speed residual of almost any mismatch a little; what a real slip-speed
dependence must also do is remove the clutch-torque error *binned by sliding speed*. So every
module declares a **domain** (the quantity its physics changes) and a **variable** (what that
change depends on), and is accepted only if it removes a significant part of the residual's
structure along that variable in that domain (mismatch note §5: localisation, then
hypothesis by signature).

=================  ==========================================================================
domain             per-sample quantity (from the residual r in rad/s or mm)
=================  ==========================================================================
engine_torque      J_e d r_e/dt: the torque error on the engine side (while slipping: the
                   clutch torque error; with the clutch open: the engine's own)
drive_torque       J_v d r_c/dt in gear: the torque error behind the clutch (J_v: every
                   inertia behind the clutch at the primary shaft)
position           r_x: the bearing-position residual
band               residual power of both speeds in 2-15 Hz while locked (a ringing mode):
                   the variable is ignored, the statistic is the band power's excess
nuisance_mean      the per-run nuisance estimates named by the variable (``mass_change``,
                   ``grade_rad``): a campaign-wide module whose quantity every recording
                   also carries as a per-run nuisance (vehicle mass, road grade) shows as a
                   common shift of those estimates, not in the residual, which the
                   nuisances absorb
=================  ==========================================================================

A domain no recording logs (``position`` without a bearing-position channel) is reported as
not applicable and neither passes nor fails; a module's other tests decide.

**Campaign shift** (``nuisance_mean``). The per-run estimates, in prior sigmas, of every
run, training and held-out (a held-out run's nuisance is fitted with the module's training
values fixed), are a sample of the campaign's runs: a one-sample t test (Student, R - 1
degrees of freedom, two-sided at :data:`thresholds.SIGNATURE_ALPHA`) on their mean, with
their own spread as the error, asks whether the stated value is wrong for the whole
campaign. The spread includes the true run-to-run variation, so no assumption about its size
is needed. Passed when the shift is significant, at least
:data:`thresholds.NUISANCE_SHIFT_MIN_SIGMA` prior sigmas (a common shift smaller than that
lies well inside what the sidecar's tolerance allows every run), the campaign has at least
:data:`thresholds.NUISANCE_SHIFT_MIN_RUNS` recordings, and the module removes at least
:data:`thresholds.SIGNATURE_MIN_REMOVED` of the shift.

Variables: ``slip_speed`` |w_e - w_c| and ``theta_cm`` facing temperature and ``x_to``
bearing position and ``clutch_torque`` |T_fc| (from the model before the module),
``abs_te`` |T_e| and ``te_rate`` dT_e/dt (logged torque), ``x_ref_rate`` dx_ref/dt,
``x_to_rate`` dx_to/dt (logged position),
``accel_c`` / ``accel_e`` measured accelerations, ``omega_c`` clutch speed.

**Statistic.** Samples in the module's modes are cut into :data:`BINS` bins of the
variable; each bin's mean and its standard error (on the effective sample size) give
chi2 = sum (mean / se)^2, before and after the module. The module must remove at least
:data:`thresholds.SIGNATURE_MIN_REMOVED` of the before-structure and the reduction must
exceed the chi-square(BINS) quantile. Two binnings are tried, each at half of
:data:`thresholds.SIGNATURE_ALPHA` (Bonferroni): quantile bins (the bulk of the operating
range) and equal-width bins over the variable's central 99 % (its extremes, where a fade or a
slip dependence is strongest and which a quantile bin dilutes with the bulk).
"""

from __future__ import annotations

import numpy as np
import scipy.signal
import scipy.stats

from clutch_gym.physics.driveline import clutch_side_inertia, engine_inertia, total_ratio

from . import data as D
from . import nuisance as NU
from . import replay as R
from . import thresholds as T
from .data import LOCKED, MODES, Prepared, effective_samples

BINS = 6
_SG = D.WINDOW_DERIVATIVE_SAMPLES
_SG_ORDER = D.WINDOW_DERIVATIVE_ORDER


def _deriv(d: Prepared, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dy/dt inside each replay window (``data.window_derivative``); (values, valid: filtered
    and at least two samples from the window's ends)."""
    out, filtered = D.window_derivative(d, y)
    inside = np.zeros(y.size, bool)
    inside[2:-2] = d.window_id[:-4] == d.window_id[4:]
    return out, filtered & inside


def _variable(d: Prepared, out: np.ndarray, name: str) -> np.ndarray:
    dt = float(np.median(np.diff(d.t)))
    if name == "slip_speed":
        return np.abs(out[:, R.O_WE] - out[:, R.O_WC])
    if name == "theta_cm":
        return out[:, R.O_THETA_CM]
    if name == "x_to":
        return out[:, R.O_X_USED]
    if name == "clutch_torque":
        return np.abs(out[:, R.O_TFC])
    if name == "abs_te":
        return np.abs(d.te)
    if name == "te_rate":
        return np.gradient(d.te, d.t)
    if name == "x_to_rate":
        return np.gradient(d.x_meas, d.t) if not np.isnan(d.x_meas[0]) else np.zeros(d.n)
    if name == "x_ref_rate":
        return np.gradient(d.x_ref, d.t) if not np.isnan(d.x_ref[0]) else np.zeros(d.n)
    if name == "accel_c":
        return scipy.signal.savgol_filter(d.channels[1].measured, _SG, _SG_ORDER, deriv=1, delta=dt)
    if name == "accel_e":
        return scipy.signal.savgol_filter(d.channels[0].measured, _SG, _SG_ORDER, deriv=1, delta=dt)
    if name == "omega_c":
        return out[:, R.O_WC]
    raise ValueError(f"unknown signature variable {name!r}")


def _domain(d: Prepared, res: np.ndarray, domain: str, modes: np.ndarray):
    """(per-sample quantity, mask) of a recording's residual in a domain."""
    names = [ch.name for ch in d.channels]
    if domain == "engine_torque":
        i = names.index("omega_e_rad_s")
        q, valid = _deriv(d, res[i] * d.channels[i].sigma)
        return engine_inertia(d.pv) * q, valid & modes & d.channels[i].use
    if domain == "drive_torque":
        i = names.index("omega_c_rad_s")
        q, valid = _deriv(d, res[i] * d.channels[i].sigma)
        j = np.array([engine_inertia(d.pv) * (m == LOCKED)
                      + clutch_side_inertia(total_ratio(max(int(g), 1), d.pv), d.pv)
                      for g, m in zip(d.gear, d.mode, strict=True)])
        return j * q, valid & modes & (d.gear > 0) & d.channels[i].use
    if domain == "position":
        if "x_to_mm" not in names:
            return np.zeros(d.n), np.zeros(d.n, bool)
        i = names.index("x_to_mm")
        return res[i] * d.channels[i].sigma, modes & d.channels[i].use
    raise ValueError(f"unknown signature domain {domain!r}")


def _binned_chi2(q: np.ndarray, v: np.ndarray, edges: np.ndarray, sel_rec) -> float:
    chi2 = 0.0
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        m = (v >= a) & ((v < b) | (b == edges[-1]))
        x = q[m]
        if x.size < 10:
            continue
        # the standard error on the effective sample size of the bin's samples in time order
        n_eff = max(sum(effective_samples(q[m & s]) for s in sel_rec if (m & s).sum() > 2), 2.0)
        sd = float(x.std(ddof=1))
        if sd > 0:
            chi2 += (float(x.mean()) / (sd / np.sqrt(n_eff))) ** 2
    return chi2


def _band_power(recs, residuals) -> float:
    total = 0.0
    for d, res in zip(recs, residuals, strict=True):
        fs = 1.0 / float(np.median(np.diff(d.t)))
        locked = d.mode == LOCKED
        idx = np.flatnonzero(np.diff(np.r_[0, locked.astype(int), 0]))
        for a, b in zip(idx[::2], idx[1::2], strict=False):
            if b - a < 32:
                continue
            for i in range(min(2, res.shape[0])):
                f, p = scipy.signal.welch(res[i][a:b], fs=fs, nperseg=32)
                band = (f >= 2.0) & (f <= 15.0)
                # white unit-variance noise has a flat density 2/fs: count the excess only
                total += float(np.sum(np.maximum(p[band] - 2.0 / fs, 0.0))) * (b - a)
    return total


def check(module, recs: list[Prepared], before, after, held=None) -> dict:
    """The signature tests of ``module`` (``Module.signature_tests``, (domain, variable)
    pairs); it passes when any of them does (a nested module, e.g. gain, offset and delay,
    may show through either of its variables).

    ``held``: (recordings, before, after) of the held-out runs; the campaign-shift test reads
    their nuisance estimates too (every run of the campaign is a sample of its shift)."""
    tests = [_check_one(domain, variable, module, recs, before, after, held)
             for domain, variable in module.signature_tests if _logged(domain, recs)]
    tests += [{"domain": domain, "variable": variable, "applicable": False, "passed": False,
               "why": "no recording logs this domain's channel"}
              for domain, variable in module.signature_tests if not _logged(domain, recs)]
    where = mode_structure(module, recs, before, after)
    passed = any(t["passed"] for t in tests) or where["passed"]
    unresolved = not passed and _unresolved(tests, where)
    return {"tests": tests, "own_modes": where,
            "campaign_shift": any(t["passed"] for t in tests
                                  if t["domain"] == "nuisance_mean"),
            "unresolved": unresolved,
            "passed": passed or unresolved}


def _unresolved(tests: list[dict], where: dict) -> bool:
    """A small effect whose binned structure the noise hides: passed on its own modes.

    The binned test can only judge a module where the residual's structure along the
    variable is itself resolved (its chi2 above the critical value in some binning). An
    effect of a few noise sigmas that acts in a few per cent of the samples (a fade at the
    hottest facings, a kiss-point drift next to a campaign's ECU bias) leaves a binned chi2 of
    noise size, of which "removes 13 %" says nothing either way. Such a module is judged where
    the structure is resolved, inside its own modes: it passes when that structure is
    significant (z > SIGNATURE_MODE_Z), it removes at least SIGNATURE_MIN_REMOVED of it, and it
    creates no resolved structure along any of its variables (a chi2 after above the critical
    value and above the chi2 before). A stand-in for strong unmodelled physics
    meets a resolved binned structure and is judged by the binned test as before."""
    binned = [t for t in tests if "chi2_before" in t]
    if not binned or any(t.get("resolved") for t in binned):
        return False
    if any(t["domain"] in ("band", "nuisance_mean") for t in tests
           if t.get("applicable", True)):
        return False
    return bool(where["z_before"] > T.SIGNATURE_MODE_Z
                and where["removed_fraction"] >= T.SIGNATURE_MIN_REMOVED
                and not any(t.get("adds_structure") for t in binned))


def _logged(domain: str, recs) -> bool:
    """Does any recording carry the channel(s) a domain is computed from?"""
    if domain == "nuisance_mean":
        return True
    names = {ch.name for d in recs for ch in d.channels}
    return any(c in names for c in DOMAIN_CHANNELS[domain])


#: The channels in which each domain's physics shows
DOMAIN_CHANNELS = {"engine_torque": ("omega_e_rad_s", "omega_c_rad_s"),
                   "drive_torque": ("omega_e_rad_s", "omega_c_rad_s"),
                   "band": ("omega_e_rad_s", "omega_c_rad_s"),
                   "position": ("x_to_mm",),
                   "nuisance_mean": ()}

#: nuisance_mean variables: the per-run nuisance each one reads
NUISANCE_VARIABLES = {"mass_change": NU.NU_MASS, "grade_rad": NU.NU_GRADE}


def _segment_excess(recs, residuals, modes, channels) -> tuple[float, int]:
    """Excess power of the 0.1 s segment means beyond white noise (noise sigmas squared,
    summed over segments) of the given channels' residuals inside the given modes, and the
    number of segments."""
    s = T.SEGMENT_SAMPLES
    total, count = 0.0, 0
    for d, r in zip(recs, residuals, strict=True):
        inside = np.isin(d.mode, modes)
        for i, ch in enumerate(d.channels):
            if ch.name not in channels:
                continue
            ok = inside & ch.use
            for w in np.unique(d.window_id):
                sel = np.flatnonzero((d.window_id == w) & ok)
                m = sel.size // s
                if m < 1:
                    continue
                seg = r[i][sel[: m * s]].reshape(m, s).mean(axis=1)
                total += float(np.sum(seg ** 2 - 1.0 / s))
                count += m
    return total, count


def mode_structure(module, recs, before, after) -> dict:
    """Share of the residual structure inside the module's own modes that it removes.

    A module's physics acts in its modes (``Module.acts_in``); if it is the right physics, the
    structure there (excess power of the speed residuals' 0.1 s segment means over white noise)
    largely goes. A stand-in lowers the SSE by a small part of a structure it cannot
    represent, or removes structure outside its modes. Passed when the structure in the modes
    is significant (z of the excess > SIGNATURE_MODE_Z) and at least SIGNATURE_MODE_REMOVED of
    it is removed."""
    modes = [MODES.index(m) for m in module.acts_in]
    channels = {c for domain, _ in module.signature_tests for c in DOMAIN_CHANNELS[domain]}
    e0, n = _segment_excess(recs, before.residuals, modes, channels)
    e1, _ = _segment_excess(recs, after.residuals, modes, channels)
    s = T.SEGMENT_SAMPLES
    # white noise: each segment mean squared has mean 1/S and sd sqrt(2)/S
    z = e0 / (np.sqrt(2.0 * max(n, 1)) / s)
    removed = 1.0 - e1 / e0 if e0 > 0 else 0.0
    return {"excess_before": e0, "excess_after": e1, "segments": n, "z_before": float(z),
            "removed_fraction": float(removed),
            "passed": bool(z > T.SIGNATURE_MODE_Z and removed >= T.SIGNATURE_MODE_REMOVED)}


def nuisance_sigmas(variable: str, recs, evaluation) -> np.ndarray:
    """Each recording's estimate of the nuisance ``variable`` in its prior sigmas (the
    recordings whose sidecar gives it a prior; one without has it held at the stated value)."""
    idx = NUISANCE_VARIABLES[variable]
    sig = np.array([d.nu_sigma[idx] for d in recs])
    value = np.array([nu[idx] for nu in evaluation.nuisance])
    return value[sig > 0] / sig[sig > 0]


def shift_removed(mean_before: float, mean_after: float) -> float:
    """The share of a common shift (mean in prior sigmas) that a module takes."""
    return 1.0 - abs(mean_after) / abs(mean_before) if mean_before != 0 else 0.0


def campaign_shift(variable: str, recs, before, after, held=None) -> dict:
    """The ``nuisance_mean`` test (module docstring): is the mean of the per-run estimates of
    a nuisance shifted for the whole campaign, and does the module take the shift?

    ``held``: (recordings, before, after) of the held-out runs, pooled with the training
    runs: the module's parameters come from the training runs only, and each held-out run's
    nuisance is fitted with them fixed, so its estimate is an independent sample of the
    shift. With the 7 of 10 training runs alone the t test needed t > 5.96, and a
    campaign's 5 % unlogged payload was not significant."""
    parts = [(recs, before, after)] + ([held] if held is not None else [])
    z0 = np.concatenate([nuisance_sigmas(variable, rs, b) for rs, b, _ in parts])
    z1 = np.concatenate([nuisance_sigmas(variable, rs, a) for rs, _, a in parts])
    r = int(z0.size)
    out = {"domain": "nuisance_mean", "variable": variable, "runs": r}
    if r < T.NUISANCE_SHIFT_MIN_RUNS:
        return {**out, "passed": False,
                "why": f"{r} recordings with this nuisance < {T.NUISANCE_SHIFT_MIN_RUNS}"}
    mean0, mean1 = float(z0.mean()), float(z1.mean())
    sd = float(z0.std(ddof=1))
    t = mean0 / (sd / np.sqrt(r)) if sd > 0 else 0.0
    critical = float(scipy.stats.t.isf(T.SIGNATURE_ALPHA / 2.0, r - 1))
    removed = shift_removed(mean0, mean1)
    passed = (abs(t) > critical and abs(mean0) >= T.NUISANCE_SHIFT_MIN_SIGMA
              and removed >= T.SIGNATURE_MIN_REMOVED)
    return {**out, "mean_sigma_before": mean0, "mean_sigma_after": mean1, "t": float(t),
            "critical": critical, "removed_fraction": float(removed), "passed": bool(passed)}


def _check_one(domain, variable, module, recs, before, after, held=None) -> dict:
    if domain == "nuisance_mean":
        return campaign_shift(variable, recs, before, after, held)
    if domain == "band":
        p0 = _band_power(recs, before.residuals)
        p1 = _band_power(recs, after.residuals)
        removed = 1.0 - p1 / p0 if p0 > 0 else 0.0
        return {"domain": domain, "band_power_before": p0, "band_power_after": p1,
                "removed_fraction": removed, "passed": bool(removed >= T.SIGNATURE_MIN_REMOVED)}
    modes = [MODES.index(m) for m in module.acts_in]
    qb, qa, vv, recs_idx = [], [], [], []
    for d, ob, rb, ra in zip(recs, before.outputs, before.residuals, after.residuals,
                             strict=True):
        in_modes = np.isin(d.mode, modes)
        q0, m0 = _domain(d, rb, domain, in_modes)
        q1, _ = _domain(d, ra, domain, in_modes)
        v = _variable(d, ob, variable)
        m0 &= np.isfinite(v)
        qb.append(q0[m0])
        qa.append(q1[m0])
        vv.append(v[m0])
        recs_idx.append(int(m0.sum()))
    if sum(recs_idx) < 5 * BINS * 10:
        return {"domain": domain, "variable": variable, "samples": sum(recs_idx),
                "passed": False, "why": "too few samples in the module's modes"}
    qb, qa, vv = np.concatenate(qb), np.concatenate(qa), np.concatenate(vv)
    starts = np.r_[0, np.cumsum(recs_idx)]
    sel_rec = []
    for a, b in zip(starts[:-1], starts[1:], strict=True):
        s = np.zeros(qb.size, bool)
        s[a:b] = True
        sel_rec.append(s)
    results = []
    for binning, edges in _edges(vv).items():
        c0 = _binned_chi2(qb, vv, edges, sel_rec)
        c1 = _binned_chi2(qa, vv, edges, sel_rec)
        removed = 1.0 - c1 / c0 if c0 > 0 else 0.0
        # two binnings, each at half the level (Bonferroni): the pair keeps SIGNATURE_ALPHA
        critical = float(scipy.stats.chi2.isf(T.SIGNATURE_ALPHA / 2.0, max(edges.size - 1, 1)))
        passed = removed >= T.SIGNATURE_MIN_REMOVED and (c0 - c1) > critical
        results.append({"domain": domain, "variable": variable, "binning": binning,
                        "bins": int(edges.size - 1), "chi2_before": c0, "chi2_after": c1,
                        "critical": critical, "removed_fraction": removed,
                        "passed": bool(passed)})
    # the passing one, else the one that removed the larger share (what a reason quotes);
    # whether any binning resolves the structure at all, and whether the module adds
    # structure in any (``_unresolved``)
    best = max(results, key=lambda r: (r["passed"], r["removed_fraction"]))
    return {**best, "resolved": any(r["chi2_before"] > r["critical"] for r in results),
            # creates a resolved structure along its variable that was not there
            "adds_structure": any(r["chi2_after"] > max(r["chi2_before"], r["critical"])
                                  for r in results)}


def _edges(v: np.ndarray) -> dict:
    """Bin edges of a signature variable: quantile bins (equal samples: the bulk of the
    operating range) and equal-width bins over its central 99 % (the extremes: physics that
    grows towards one end of its variable, a fade at the hottest facings, a slip dependence at
    the fastest sliding, acts in a few per cent of the samples, which a quantile bin would
    dilute with the bulk's)."""
    lo, hi = np.quantile(v, [0.005, 0.995])
    width = np.linspace(lo, hi, BINS + 1)
    width[0], width[-1] = min(lo, float(v.min())), max(hi, float(v.max()))
    return {"quantile": np.unique(np.quantile(v, np.linspace(0.0, 1.0, BINS + 1))),
            "equal_width": np.unique(width)}
