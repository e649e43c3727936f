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

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.optimize
import scipy.sparse
import scipy.stats

from . import nuisance as NU
from . import replay as R
from . import thresholds as T
from .data import Prepared, effective_samples
from .library import Module, apply_modules


@dataclass
class Evaluation:
    """Per-recording residual sums of one model on a set of recordings.

    ``sse`` is the speeds' (and bearing position's) sum of squared standardised residuals;
    ``prior`` the per-run nuisance terms (their Gaussian priors and the logged temperature
    as a measurement, ``nuisance.py``); the fit minimises ``sse + prior``, ``total``.
    """

    sse: np.ndarray          # (R,) sum of squared standardised residuals
    n: np.ndarray            # (R,) samples used
    n_eff: np.ndarray        # (R,) effective samples
    window_sse: list         # per recording: (n_windows,) SSE per window
    residuals: list          # per recording: (n_channels, n) standardised residuals
    outputs: list            # per recording: replay outputs
    prior: np.ndarray = None          # (R,) nuisance prior + temperature-log terms
    nuisance: list = None             # per recording: (N_NU,) nuisance values
    nuisance_half: list = None        # per recording: (N_NU,) 95 % half-widths

    def __post_init__(self):
        r = self.sse.size
        if self.prior is None:
            self.prior = np.zeros(r)
        if self.nuisance is None:
            self.nuisance = [np.zeros(NU.N_NU) for _ in range(r)]
        if self.nuisance_half is None:
            self.nuisance_half = [np.zeros(NU.N_NU) for _ in range(r)]

    @property
    def cost(self) -> np.ndarray:
        """(R,) per-recording objective: data SSE plus nuisance terms."""
        return self.sse + self.prior

    @property
    def total(self) -> float:
        return float(self.cost.sum())


def _model_rows(d: Prepared, fitted, nu: np.ndarray | None):
    pv, cv = apply_modules(d.pv, fitted, d.cv)
    if nu is not None:
        NU.apply(pv, cv, nu)
    return pv, cv


def run_model(recs: list[Prepared], fitted, windowed: bool = True,
              nuisance: list | None = None) -> tuple[list, list]:
    """Replay every recording with the (module, values) list and per-run nuisance values
    (None: as stated); returns (outputs, residuals)."""
    outs, res = [], []
    for i, d in enumerate(recs):
        pv, cv = _model_rows(d, fitted, None if nuisance is None else nuisance[i])
        out = d.run(pv, cv, windowed=windowed)
        outs.append(out)
        res.append(d.residuals(out, windowed=windowed))
    return outs, res


def _prior_terms(d: Prepared, nu: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Residuals of a recording's nuisance priors and of its logged facing temperature."""
    if not d.nu_sigma.any():
        return np.zeros(0)
    terms = [nu / d.nu_sigma]
    if d.theta_log is not None:
        terms.append(d.theta_log.residuals(d.t, out[:, R.O_THETA_CM]))
    return np.concatenate(terms)


def _evaluation(recs, outs, res, nuisance=None, half=None) -> Evaluation:
    sse, n, n_eff, wsse, prior = [], [], [], [], []
    for i, (d, r) in enumerate(zip(recs, res, strict=True)):
        used = d.used()
        sse.append(float((r ** 2).sum()))
        n.append(int(used.sum()))
        n_eff.append(sum(effective_samples(r[c][used[c]]) for c in range(r.shape[0])))
        wsse.append(np.bincount(d.window_id, weights=(r ** 2).sum(axis=0),
                                minlength=int(d.window_id.max()) + 1))
        if nuisance is not None:
            p = _prior_terms(d, nuisance[i], outs[i])
            prior.append(float(p @ p))
    return Evaluation(np.array(sse), np.array(n), np.array(n_eff), wsse, res, outs,
                      np.array(prior) if nuisance is not None else None, nuisance, half)


def _has_nuisance(recs) -> bool:
    return any(d.nu_sigma.any() for d in recs)


def evaluate(recs: list[Prepared], fitted, windowed: bool = True,
             start: list | None = None) -> Evaluation:
    """The model ``fitted`` (campaign-wide modules, values fixed) on ``recs``, with each
    recording's nuisance parameters fitted (from ``start``, default as stated)."""
    if windowed and _has_nuisance(recs):
        return fit_joint(recs, None, fitted, start_nuisance=start).evaluation
    outs, res = run_model(recs, fitted, windowed)
    return _evaluation(recs, outs, res)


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
    #: the earlier modules refitted with this one (``fit_module(..., refit_base=True)``):
    #: one FitResult per base module, its values and intervals from the joint fit
    base: list = field(default_factory=list)


#: Finite-difference steps: module parameters in their [1, 2] scaling, nuisances in prior
#: sigmas
_Z_STEP = 2e-3
_U_STEP = 1e-2


class _Problem:
    """The joint least-squares problem of one module (k parameters, scaled to [1, 2]) and every
    recording's nuisance parameters (in prior sigmas): residuals per recording, and a Jacobian
    by finite differences that perturbs one nuisance slot of *all* recordings at once (a
    recording's residuals depend on its own nuisance only), so it costs k + N_NU replays."""

    def __init__(self, recs, module, base, fixed_nuisance=None):
        self.recs, self.module, self.base = recs, module, base
        self.k = module.k if module is not None else 0
        self.fixed = fixed_nuisance
        self.slots = [] if fixed_nuisance is not None else [
            s for s in range(NU.N_NU) if any(d.nu_sigma[s] > 0 for d in recs)]
        self.m = len(self.slots)
        self._cache = (None, None)

    def values_of(self, z):
        return np.array([_from_z(p, zi) for p, zi in
                         zip(self.module.parameters, z, strict=True)]) if self.k else None

    def nuisance_of(self, x) -> list:
        if self.fixed is not None:
            return self.fixed
        u = x[self.k:].reshape(len(self.recs), self.m)
        out = []
        for d, ui in zip(self.recs, u, strict=True):
            nu = np.zeros(NU.N_NU)
            nu[self.slots] = ui * d.nu_sigma[self.slots]
            out.append(nu)
        return out

    def fitted(self, x):
        return self.base + ([(self.module, self.values_of(x[:self.k]))] if self.k else [])

    def blocks(self, x) -> list:
        """Per recording: its residual vector (data, then nuisance terms)."""
        fitted = self.fitted(x)
        nus = self.nuisance_of(x)
        out = []
        for d, nu in zip(self.recs, nus, strict=True):
            pv, cv = _model_rows(d, fitted, nu)
            o = d.run(pv, cv)
            r = d.residuals(o)[d.used()]
            out.append(np.concatenate([r, _prior_terms(d, nu, o)]))
        return out

    def fun(self, x):
        key, cached = self._cache
        if key is not None and np.array_equal(key, x):
            return cached
        blocks = self.blocks(x)
        self.sizes = [b.size for b in blocks]
        f = np.concatenate(blocks)
        self._cache = (x.copy(), f)
        return f

    def jac(self, x, lb, ub):
        """Forward-difference Jacobian as a sparse matrix: module columns are dense, each
        nuisance column lives in its own recording's rows (so lsmr's products cost
        rows x (k + N_NU), not rows x (k + R N_NU))."""
        f0 = self.fun(x)
        starts = np.r_[0, np.cumsum(self.sizes)]
        rows, cols, vals = [], [], []
        all_rows = np.arange(f0.size)
        for j in range(self.k):
            h = _Z_STEP if x[j] + _Z_STEP <= ub[j] else -_Z_STEP
            x1 = x.copy()
            x1[j] += h
            rows.append(all_rows)
            cols.append(np.full(f0.size, j))
            vals.append((np.concatenate(self.blocks(x1)) - f0) / h)
        for s in range(self.m):
            x1 = x.copy()
            idx = self.k + np.arange(len(self.recs)) * self.m + s
            h = np.where(x[idx] + _U_STEP <= ub[idx], _U_STEP, -_U_STEP)
            x1[idx] += h
            f1 = np.concatenate(self.blocks(x1))
            for i in range(len(self.recs)):
                a, b = starts[i], starts[i + 1]
                rows.append(all_rows[a:b])
                cols.append(np.full(b - a, idx[i]))
                vals.append((f1[a:b] - f0[a:b]) / h[i])
        if not self.m:
            return np.stack(vals, axis=1) if vals else np.zeros((f0.size, x.size))
        return scipy.sparse.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(f0.size, x.size))


def fit_joint(recs: list[Prepared], module: Module | None, base: list,
              start_nuisance: list | None = None, max_nfev: int | None = None,
              refit_base: bool = False) -> FitResult:
    """Fit ``module`` (None: nothing campaign-wide) on top of the accepted ``base`` modules
    (values fixed, unless ``refit_base``) jointly with every recording's nuisance parameters.

    Module parameters start from each of the module's declared starting points (the product
    over parameters, screened by one replay each, the best two refined); nuisances start from
    ``start_nuisance`` (default: as stated). Trust-region reflective inside the physical
    bounds and +-BOUND_SIGMAS prior sigmas. ``refit_base``: after the module's fit on the
    fixed base, the base modules' parameters and the module's are refined together, a few
    iterations from there (``FitResult.base`` holds the base modules' new values).
    """
    refit = refit_base and bool(base) and module is not None
    if module is not None and _has_nuisance(recs):
        # stage 1: the module alone with the nuisances held (k columns: cheap), then the joint
        # refinement from there, a few iterations
        # from the stated values, not from a baseline's nuisances: those may have absorbed a
        # campaign-wide effect (all runs' masses pushed one way) that the module is to explain
        stated = [np.zeros(NU.N_NU) for _ in recs]
        first = fit_joint_fixed(recs, module, base, stated)
        if refit:
            return _refined_with_base(recs, module, base, stated, first)
        return _fit_joint(recs, module, base, stated, starts=[first], max_nfev=6)
    fr = _fit_joint(recs, module, base, start_nuisance, max_nfev=max_nfev)
    if refit:
        first = [_to_z(p, v) for p, v in zip(module.parameters, fr.values, strict=True)]
        return _refined_with_base(recs, module, base, start_nuisance, first)
    return fr


def _refined_with_base(recs, module, base, start_nuisance, first) -> FitResult:
    """``module`` and the ``base`` modules refined together (``with_base``) from the base's
    values and the module's scaled parameters ``first``: a few iterations (the base starts
    at its optimum)."""
    z_base = [_to_z(p, v) for m, vals in base
              for p, v in zip(m.parameters, np.asarray(vals, float), strict=True)]
    joint = _fit_joint(recs, with_base(base, module), [], start_nuisance,
                       starts=[np.r_[z_base, first]], max_nfev=6)
    return _split(joint, base, module)


def refit_together(recs: list[Prepared], taken: list,
                   start_nuisance: list | None = None) -> list[FitResult]:
    """The ``taken`` (module, values) list refined together, with every recording's
    nuisances, a few iterations from those values (``_refined_with_base``): one FitResult
    per module, in order, each holding the joint evaluation. For a model from which a module
    was removed after the others had been refitted with it."""
    if not taken:
        return []
    *base, (last, values) = taken
    first = [_to_z(p, v) for p, v in zip(last.parameters, np.asarray(values, float),
                                         strict=True)]
    joint = _refined_with_base(recs, last, base, start_nuisance, first)
    return list(joint.base) + [replace(joint, base=[])]


def fit_joint_fixed(recs, module, base, nuisance) -> np.ndarray:
    """Module parameters (scaled) fitted with every recording's nuisance held at ``nuisance``."""
    prob = _Problem(recs, module, base, fixed_nuisance=nuisance)
    lb, ub, u0 = _bounds(prob, None)
    # every screened start is refined: one replay at a start says little about the basin it
    # lies in (a fade of 20 %/100 K from 120 C is far worse than from 280 C, yet the minimum
    # may lie at 200 C); refining only the best-screened one left such fits in a local minimum
    best, _ = _solve(prob, lb, ub, _screened_starts(prob, u0), 25 * prob.k, 1e-6)
    return best.x


def _bounds(prob, start_nuisance):
    """Bounds and the scaled nuisance start of a problem."""
    k, m, recs = prob.k, prob.m, prob.recs
    u0 = np.zeros(len(recs) * m)
    if start_nuisance is not None and m:
        u0 = np.concatenate([np.asarray(nu)[prob.slots] / np.where(d.nu_sigma[prob.slots] > 0,
                                                                   d.nu_sigma[prob.slots], 1.0)
                             for d, nu in zip(recs, start_nuisance, strict=True)])
        u0 = np.clip(u0, -NU.BOUND_SIGMAS + 0.01, NU.BOUND_SIGMAS - 0.01)
    # recordings whose nuisance sigma is 0 in a slot keep it at 0 (bounds collapse)
    sig = np.concatenate([d.nu_sigma[prob.slots] for d in recs]) if m else np.zeros(0)
    u_lo = np.where(sig > 0, -NU.BOUND_SIGMAS, -1e-12)
    u_hi = np.where(sig > 0, NU.BOUND_SIGMAS, 1e-12)
    u0 = np.where(sig > 0, u0, 0.0)
    return np.r_[np.ones(k), u_lo], np.r_[2.0 * np.ones(k), u_hi], u0


def _screened_starts(prob, u0) -> list:
    """The product of each module parameter's starting points, the best two by one replay."""
    if not prob.k:
        return [u0]
    grids = np.meshgrid(*[np.array([_to_z(p, x0) for x0 in p.starts])
                          for p in prob.module.parameters], indexing="ij")
    starts = [np.r_[g, u0] for g in np.stack([g.ravel() for g in grids], axis=1)]
    if len(starts) == 1:
        return starts
    costs = [float(np.dot(f, f)) for f in (prob.fun(x0) for x0 in starts)]
    return [starts[i] for i in np.argsort(costs)[:2]]


def _solve(prob, lb, ub, starts, max_nfev, ftol):
    best, nfev = None, 0
    for x0 in starts:
        if x0.size == 0:
            break
        # a few columns: the exact (SVD) trust-region step; many nuisance columns: lsmr on
        # the sparse Jacobian
        sol = scipy.optimize.least_squares(prob.fun, x0, jac=lambda x: prob.jac(x, lb, ub),
                                           bounds=(lb, ub), method="trf", x_scale=1.0,
                                           tr_solver="lsmr" if prob.m else "exact",
                                           max_nfev=max_nfev, xtol=1e-6, ftol=ftol)
        nfev += sol.nfev
        if best is None or sol.cost < best.cost:
            best = sol
    return best, nfev


def _fit_joint(recs, module, base, start_nuisance, starts=None, max_nfev=None) -> FitResult:
    prob = _Problem(recs, module, base)
    k, m = prob.k, prob.m
    lb, ub, u0 = _bounds(prob, start_nuisance)
    if starts is not None:
        starts = [np.r_[np.clip(z, 1.0, 2.0), u0] for z in starts]
    else:
        starts = _screened_starts(prob, u0)
    if max_nfev is None:
        # nuisance alone: nearly linear and warm-started, a few iterations converge
        max_nfev = 40 * k + 10 if k else 6
    best, nfev = _solve(prob, lb, ub, starts, max_nfev, 1e-6 if k else 1e-5)
    params = module.parameters if k else ()
    x = best.x if best is not None else np.zeros(0)
    fitted = prob.fitted(x)
    nus = prob.nuisance_of(x) if m else [np.zeros(NU.N_NU) for _ in recs]
    outs, res = run_model(recs, fitted, nuisance=nus)
    # 95 % intervals from the Gauss-Newton covariance, inflated for autocorrelation
    half_x = np.full(x.size, np.inf)
    evaluation = _evaluation(recs, outs, res, nus)
    if best is not None:
        n_used = float(evaluation.n.sum())
        n_eff = float(evaluation.n_eff.sum())
        dof = max(n_used - x.size, 1.0)
        sigma2 = max(2.0 * best.cost / dof, 1.0)
        try:
            jac = best.jac.toarray() if scipy.sparse.issparse(best.jac) else best.jac
            cov = np.linalg.pinv(jac.T @ jac) * sigma2 * (n_used / max(n_eff, 1.0))
            half_x = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0))
        except np.linalg.LinAlgError:
            pass
    halves = []
    for i, d in enumerate(recs):
        h = np.zeros(NU.N_NU)
        if m:
            h[prob.slots] = half_x[k + i * m: k + (i + 1) * m] * d.nu_sigma[prob.slots]
        halves.append(h)
    evaluation.nuisance_half = halves
    if not k:
        return FitResult(None, np.zeros(0), evaluation, np.zeros(0), np.zeros(0), [], nfev)
    z = x[:k]
    half_z = half_x[:k]
    values = prob.values_of(z)
    lo = np.array([_from_z(p, zi - h) for p, zi, h in zip(params, z, half_z, strict=True)])
    hi = np.array([_from_z(p, zi + h) for p, zi, h in zip(params, z, half_z, strict=True)])
    return FitResult(module, values, evaluation, lo, hi, _at_bound(params, values), nfev)


def _at_bound(params, values) -> list[str]:
    """Names of the parameters at a bound: the data want more than physics allows; a bound
    that is the neutral value (no play, no dead time, no damping) is a legitimate answer."""
    return [p.name for p, v in zip(params, values, strict=True)
            if min(_to_z(p, v) - 1.0, 2.0 - _to_z(p, v)) < T.BOUND_MARGIN
            and not (np.isfinite(p.neutral) and abs(v - p.neutral)
                     <= T.BOUND_MARGIN * (p.hi - p.lo))]


def with_base(base: list, module: Module) -> Module:
    """One module whose parameters are the ``base`` modules' (each starting from its fitted
    value) followed by ``module``'s, applied in that order: a fit of it refits what was
    accepted before ``module`` together with it."""
    mods = [m for m, _ in base]
    params = tuple(replace(p, starts=(float(np.clip(v, p.lo, p.hi)),))
                   for m, vals in base for p, v in zip(m.parameters, np.asarray(vals, float),
                                                       strict=True)) + module.parameters

    def apply(pv, cv, v):
        i = 0
        for m in mods:
            m.apply(pv, cv, v[i:i + m.k])
            i += m.k
        module.apply(pv, cv, v[i:])

    return replace(module, parameters=params, apply=apply)


def _split(joint: FitResult, base: list, module: Module) -> FitResult:
    """The FitResult of ``module`` out of a fit of ``with_base(base, module)``."""
    pieces, i = [], 0
    for m, _ in base:
        v = joint.values[i:i + m.k]
        pieces.append(FitResult(m, v, joint.evaluation, joint.ci_low[i:i + m.k],
                                joint.ci_high[i:i + m.k], _at_bound(m.parameters, v)))
        i += m.k
    v = joint.values[i:]
    return FitResult(module, v, joint.evaluation, joint.ci_low[i:], joint.ci_high[i:],
                     _at_bound(module.parameters, v), joint.nfev, pieces)


def fit_module(recs: list[Prepared], module: Module, base: list,
               start_nuisance: list | None = None, refit_base: bool = False) -> FitResult:
    """Fit ``module`` on top of the accepted ``base`` modules, jointly with the per-run
    nuisance parameters where the recordings have them.

    ``refit_base``: the base modules' parameters are fitted again with ``module``'s (from
    their values; ``FitResult.base`` holds them), else they stay fixed. A module accepted
    first absorbs what it can of an effect found later (a campaign's ECU torque gain takes
    part of a fade at the hottest runs); held fixed, it leaves the later module only the
    rest to explain."""
    if _has_nuisance(recs):
        return fit_joint(recs, module, base, start_nuisance, refit_base=refit_base)
    return fit_joint(recs, module, base, refit_base=refit_base)


# ---- acceptance tests ---------------------------------------------------------------
def bootstrap_fraction(before: Evaluation, after: Evaluation, k: int, seed: int = 0,
                       reduction_before: np.ndarray | None = None,
                       reduction_after: np.ndarray | None = None,
                       min_reduction: float = T.MIN_SSE_REDUCTION) -> float:
    """Fraction of event-level (recording) resamples in which the module still passes: its
    BIC gain on the whole objective, and its SSE reduction on ``reduction_before`` /
    ``reduction_after`` ((R,) per-recording sums; default the whole objective) above
    ``min_reduction``."""
    rng = np.random.default_rng(seed)
    r = before.sse.size
    idx = rng.integers(0, r, size=(T.BOOTSTRAP_RESAMPLES, r))
    b0 = before.cost[idx].sum(axis=1)
    b1 = after.cost[idx].sum(axis=1)
    s0 = (before.cost if reduction_before is None else np.asarray(reduction_before))[idx]
    s1 = (after.cost if reduction_after is None else np.asarray(reduction_after))[idx]
    ne = after.n_eff[idx].sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = ne * np.log(b0 / b1) - k * np.log(np.maximum(ne, 2.0))
        reduction = 1.0 - s1.sum(axis=1) / s0.sum(axis=1)
    ok = (gain > T.MIN_DELTA_BIC) & (reduction > min_reduction)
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

    Beside the RMS, which a short event dilutes over the whole campaign, each channel states
    its largest segment mean (``peak``, in the channel's unit; ``peak_sigma``, in the noise
    sigmas of a segment mean, sigma / sqrt(S)) and where it lies (``peak_recording``,
    ``peak_time_s``: the segment's first sample).
    """
    s = T.SEGMENT_SAMPLES
    per_channel: dict[str, dict] = {}
    for name in sorted({ch.name for d in recs for ch in d.channels}, key=_channel_order):
        means, dof = [], 0
        peak = (0.0, 0.0, "", float("nan"))    # (|mean| in units, in sigmas, recording, t)
        for d, r in zip(recs, evaluation.residuals, strict=True):
            idx = [i for i, ch in enumerate(d.channels) if ch.name == name]
            if not idx:
                continue
            i = idx[0]
            used = d.channels[i].use
            for w in np.unique(d.window_id[used]):
                where = np.flatnonzero((d.window_id == w) & used)
                vals = r[i][where]
                m = vals.size // s
                if m < 1:
                    continue
                seg = vals[: m * s].reshape(m, s).mean(axis=1)
                means.append(seg)
                dof += m - 1 if m > 1 else 0
                k = int(np.argmax(np.abs(seg)))
                size = abs(float(seg[k])) * d.channels[i].sigma
                if size > peak[0]:
                    peak = (size, abs(float(seg[k])) * np.sqrt(s), d.name,
                            float(d.t[where[k * s]]))
        if not means:
            continue
        m = np.concatenate(means)
        q = float(s * np.sum(m ** 2))
        dof = max(dof, 1)
        p = float(scipy.stats.chi2.sf(q, dof))
        rms = float(np.sqrt(max(np.mean(m ** 2) - 1.0 / s, 0.0)))
        per_channel[name] = {"p_value": p, "structure_sigma": rms, "segments": int(m.size),
                             "q_over_dof": q / dof, "peak": peak[0], "peak_sigma": peak[1],
                             "peak_recording": peak[2], "peak_time_s": peak[3]}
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
    return nrmse_of(recs, evaluation.residuals)


def nrmse_of(recs: list[Prepared], residuals: list) -> float:
    """:func:`nrmse` of standardised residuals (per recording (n_channels, n), any replay)."""
    num: dict[str, float] = {}
    cnt: dict[str, int] = {}
    values: dict[str, list] = {}
    for d, r in zip(recs, residuals, strict=True):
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
