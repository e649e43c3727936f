"""Output-error fitting of candidate modules and the statistics that accept or reject them.

* **Fit**: scipy ``least_squares`` (trust-region reflective, inside the physical bounds) on
  the windowed (multiple-shooting) standardised residuals of the training recordings, from
  each of the module's declared starting points.
* **Effective sample size**: residuals of a driveline are autocorrelated; each recording and
  channel contributes n (1 - rho) / (1 + rho) samples (AR(1) approximation) to the
  information criterion instead of its raw count (mismatch_tool.md §4 lesson 2).
* **Information criterion**: dBIC = n_eff ln(SSE_before / SSE_after) - k ln(n_eff).
* **Bootstrap**: recordings (events) are resampled with replacement and dBIC recomputed from
  per-recording sums; a module must pass in most resamples.
* **Held out**: the log-likelihood gain (on n_eff) on recordings the fit never saw.
* **Confidence intervals**: Gauss-Newton covariance from the Jacobian at the optimum, inflated
  by n / n_eff, 95 %.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.optimize
import scipy.stats

from . import thresholds as T
from .data import Prepared, effective_samples
from .library import Module, apply_modules


@dataclass
class Evaluation:
    """Per-recording residual sums of one model on a set of recordings."""

    sse: np.ndarray          # (R,) sum of squared standardised residuals
    n: np.ndarray            # (R,) samples used
    n_eff: np.ndarray        # (R,) effective samples
    window_sse: list         # per recording: (n_windows,) SSE per window
    residuals: list          # per recording: (n_channels, n) standardised residuals
    outputs: list            # per recording: replay outputs

    @property
    def total(self) -> float:
        return float(self.sse.sum())


def run_model(recs: list[Prepared], fitted, windowed: bool = True) -> tuple[list, list]:
    """Replay every recording with the (module, values) list; (outputs, residuals)."""
    outs, res = [], []
    for d in recs:
        pv, cv = apply_modules(d.pv, fitted, d.cv)
        out = d.run(pv, cv, windowed=windowed)
        outs.append(out)
        res.append(d.residuals(out, windowed=windowed))
    return outs, res


def evaluate(recs: list[Prepared], fitted, windowed: bool = True) -> Evaluation:
    outs, res = run_model(recs, fitted, windowed)
    sse, n, n_eff, wsse = [], [], [], []
    for d, r in zip(recs, res, strict=True):
        used = d.used()
        sse.append(float((r ** 2).sum()))
        n.append(int(used.sum()))
        n_eff.append(sum(effective_samples(r[i][used[i]]) for i in range(r.shape[0])))
        wsse.append(np.bincount(d.window_id, weights=(r ** 2).sum(axis=0),
                                minlength=int(d.window_id.max()) + 1))
    return Evaluation(np.array(sse), np.array(n), np.array(n_eff), wsse, res, outs)


def delta_bic(before_sse: float, after_sse: float, n_eff: float, k: int) -> float:
    """BIC gain on the effective sample size (positive: the larger model is better)."""
    if after_sse <= 0.0 or before_sse <= 0.0 or n_eff <= 1.0:
        return 0.0
    return float(n_eff * np.log(before_sse / after_sse) - k * np.log(n_eff))


# ---- parameter scaling ----------------------------------------------------------------
def _to_z(p, x):
    """Physical value -> optimiser variable in [1, 2] (so least_squares' relative finite
    difference steps are a fixed fraction of the range)."""
    if p.log:
        return 1.0 + (np.log(x) - np.log(p.lo)) / (np.log(p.hi) - np.log(p.lo))
    return 1.0 + (x - p.lo) / (p.hi - p.lo)


def _from_z(p, z):
    z = min(max(z, 1.0), 2.0)
    if p.log:
        return float(np.exp(np.log(p.lo) + (z - 1.0) * (np.log(p.hi) - np.log(p.lo))))
    return float(p.lo + (z - 1.0) * (p.hi - p.lo))


@dataclass
class FitResult:
    module: Module
    values: np.ndarray
    evaluation: Evaluation
    ci_low: np.ndarray
    ci_high: np.ndarray
    at_bound: list = field(default_factory=list)
    nfev: int = 0


def _residual_vector(recs, fitted) -> np.ndarray:
    _, res = run_model(recs, fitted)
    return np.concatenate([r[d.used()] for d, r in zip(recs, res, strict=True)])


def fit_module(recs: list[Prepared], module: Module, base: list) -> FitResult:
    """Fit ``module`` on top of the accepted ``base`` modules (whose values stay fixed)."""
    params = module.parameters

    def values_of(z):
        return np.array([_from_z(p, zi) for p, zi in zip(params, z, strict=True)])

    def fun(z):
        return _residual_vector(recs, base + [(module, values_of(z))])

    # starting points: the product of each parameter's starts, screened by one replay each
    grids = np.meshgrid(*[np.array([_to_z(p, x0) for x0 in p.starts]) for p in params],
                        indexing="ij")
    starts = np.stack([g.ravel() for g in grids], axis=1)
    costs = [float(np.dot(r, r)) for r in (fun(z0) for z0 in starts)]
    order = np.argsort(costs)[:2]
    best = None
    nfev = len(starts)
    for i in order:
        sol = scipy.optimize.least_squares(fun, starts[i], bounds=(1.0, 2.0), method="trf",
                                           diff_step=2e-3, x_scale=1.0, max_nfev=40 * len(params),
                                           xtol=1e-6, ftol=1e-6)
        nfev += sol.nfev
        if best is None or sol.cost < best.cost:
            best = sol
    values = values_of(best.x)
    evaluation = evaluate(recs, base + [(module, values)])
    # 95 % intervals from the Gauss-Newton covariance, inflated for autocorrelation
    n_used = float(evaluation.n.sum())
    n_eff = float(evaluation.n_eff.sum())
    dof = max(n_used - len(params), 1.0)
    sigma2 = 2.0 * best.cost / dof
    try:
        cov_z = np.linalg.pinv(best.jac.T @ best.jac) * sigma2 * (n_used / max(n_eff, 1.0))
        half_z = 1.96 * np.sqrt(np.maximum(np.diag(cov_z), 0.0))
    except np.linalg.LinAlgError:
        half_z = np.full(len(params), np.inf)
    lo = np.array([_from_z(p, z - h) for p, z, h in zip(params, best.x, half_z, strict=True)])
    hi = np.array([_from_z(p, z + h) for p, z, h in zip(params, best.x, half_z, strict=True)])
    # at a bound = the data want more than physics allows; a bound that is the neutral
    # value (no play, no dead time, no damping) is a legitimate answer
    at_bound = [p.name for p, z, v in zip(params, best.x, values, strict=True)
                if min(z - 1.0, 2.0 - z) < T.BOUND_MARGIN
                and not (np.isfinite(p.neutral) and abs(v - p.neutral)
                         <= T.BOUND_MARGIN * (p.hi - p.lo))]
    return FitResult(module, values, evaluation, lo, hi, at_bound, nfev)


# ---- acceptance tests ---------------------------------------------------------------
def bootstrap_fraction(before: Evaluation, after: Evaluation, k: int, seed: int = 0) -> float:
    """Fraction of event-level (recording) resamples in which the module still passes."""
    rng = np.random.default_rng(seed)
    r = before.sse.size
    idx = rng.integers(0, r, size=(T.BOOTSTRAP_RESAMPLES, r))
    b0 = before.sse[idx].sum(axis=1)
    b1 = after.sse[idx].sum(axis=1)
    ne = after.n_eff[idx].sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = ne * np.log(b0 / b1) - k * np.log(np.maximum(ne, 2.0))
        reduction = 1.0 - b1 / b0
    ok = (gain > T.MIN_DELTA_BIC) & (reduction > T.MIN_SSE_REDUCTION)
    return float(ok.mean())


def heldout_test(before: Evaluation, after: Evaluation) -> tuple[float, float]:
    """Predictive gain on held-out recordings, and the relative SSE change there.

    The gain is the log-likelihood ratio of the two models on data neither was fitted to,
    n_eff ln(SSE_before / SSE_after) with the effective sample size of the held-out
    residuals; no parameter penalty, since nothing was estimated on these recordings.
    """
    if before.total <= 0.0 or after.total <= 0.0:
        return 0.0, 0.0
    n_eff = float(after.n_eff.sum())
    return (float(n_eff * np.log(before.total / after.total)),
            float(after.total / before.total - 1.0))


def structure_test(recs: list[Prepared], evaluation: Evaluation) -> dict:
    """Is there structure left in the residuals beyond white noise?

    Within every window, each channel's used residuals are cut into segments of
    ``SEGMENT_SAMPLES``; for white noise of unit variance the segment means have variance
    1/S, so Q = S sum(m^2) is chi-square with one degree of freedom per segment less one
    per window (the window mean was removed). Returns per channel the p-value and the RMS
    of the structure (sqrt(mean(m^2) - 1/S), noise sigmas), and the overall decision.
    """
    s = T.SEGMENT_SAMPLES
    per_channel: dict[str, dict] = {}
    for name in sorted({ch.name for d in recs for ch in d.channels}, key=_channel_order):
        means, dof = [], 0
        for d, r in zip(recs, evaluation.residuals, strict=True):
            idx = [i for i, ch in enumerate(d.channels) if ch.name == name]
            if not idx:
                continue
            i = idx[0]
            used = d.channels[i].use
            for w in np.unique(d.window_id[used]):
                vals = r[i][(d.window_id == w) & used]
                m = vals.size // s
                if m < 1:
                    continue
                seg = vals[: m * s].reshape(m, s).mean(axis=1)
                means.append(seg)
                dof += m - 1 if m > 1 else 0
        if not means:
            continue
        m = np.concatenate(means)
        q = float(s * np.sum(m ** 2))
        dof = max(dof, 1)
        p = float(scipy.stats.chi2.sf(q, dof))
        rms = float(np.sqrt(max(np.mean(m ** 2) - 1.0 / s, 0.0)))
        per_channel[name] = {"p_value": p, "structure_sigma": rms, "segments": int(m.size),
                             "q_over_dof": q / dof}
    alpha = T.ALPHA / max(len(per_channel), 1)
    significant = [n for n, v in per_channel.items()
                   if v["p_value"] < alpha and v["structure_sigma"] >= T.MIN_STRUCTURE_SIGMA]
    return {"channels": per_channel, "significant": significant,
            "structure_sigma": max([v["structure_sigma"] for v in per_channel.values()],
                                   default=0.0)}


def _channel_order(name: str) -> int:
    order = ("omega_e_rad_s", "omega_c_rad_s", "x_to_mm")
    return order.index(name) if name in order else len(order)


def nrmse(recs: list[Prepared], evaluation: Evaluation) -> float:
    """Mean over channels of RMS(measured - model) / std(measured), windowed replay."""
    num: dict[str, float] = {}
    cnt: dict[str, int] = {}
    values: dict[str, list] = {}
    for d, r in zip(recs, evaluation.residuals, strict=True):
        for i, ch in enumerate(d.channels):
            used = ch.use
            num[ch.name] = num.get(ch.name, 0.0) + float(np.sum((r[i][used] * ch.sigma) ** 2))
            cnt[ch.name] = cnt.get(ch.name, 0) + int(used.sum())
            values.setdefault(ch.name, []).append(ch.measured[used])
    out = []
    for name in num:
        spread = float(np.std(np.concatenate(values[name])))
        if spread > 0 and cnt[name] > 0:
            out.append(np.sqrt(num[name] / cnt[name]) / spread)
    return float(np.mean(out)) if out else float("nan")
