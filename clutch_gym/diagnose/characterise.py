"""What physics the accepted modules left out: residual structure named and tested.

:func:`characterise` takes the windowed, standardised residuals of a model (the nominal one, or
the nominal one with the accepted modules), looks for the signatures of physics that no library
module represents, and returns candidate explanations, strongest first, each with the numbers
behind it::

    [{"kind": "judder_band", "physics": "Self-excited judder at 9.0 Hz ...",
      "evidence": {"frequency_hz": 9.0, "amplitude_rad_s": 1.5, ...},
      "strength": 8.8, "strong": True}, ...]

Common ground
-------------
* **Residuals** are (measured - model) / sigma per speed channel, windowed (restarted from the
  measurements every 0.5 s, window mean removed). Under "the model is right" they are white
  noise of unit variance, which every null distribution below is built on; where a statistic
  could be fooled by structure that *is* in the library (a drift, a gain, a compliance), it is
  measured against neighbouring orders or frequencies, or against matched control windows.
* **Implied torque error.** A torque error dT on an inertia J makes the speed residual grow
  with slope dT / J inside a window (the window restarts from the measurement), i.e.
  ``dT = J sigma d(residual)/dt``. Rather than averaging a smoothed (Savitzky-Golay)
  derivative -- whose average over a run reads only the run's end samples -- the residual is
  regressed on the running integral of the regressors times ``1 / (J sigma)`` inside each
  contiguous run of selected samples of one window, with a free level per run (the least
  squares weighting of a slope; nothing crosses a restart). J: ``engine_inertia`` for the
  engine speed with the clutch open or slipping; ``clutch_side_inertia(total_ratio(gear))``
  for the clutch speed in gear (``primary_side_inertia`` in neutral); locked, both channels
  see J_e + the clutch side. Each regression carries the exact covariance for white
  unit-variance residuals, (Z'Z)^-1, and a cluster-robust (sandwich) one with the 0.5 s
  windows as clusters, which covers residual structure; the larger is used (then with a t
  distribution on clusters - 1 degrees of freedom).
* **Spectra** are tapered (Tukey) projections of each run onto exp(-i f phase), the phase
  being a shaft angle (order spectrum: the measured speed integrated; a non-uniform DFT in
  the angle, the same as resampling uniformly in angle without the interpolation's
  smoothing, and valid where one sample spans more angle than a resampling grid would) or
  2 pi t. Before it, each window's straight line is removed (a smooth model error makes a
  sawtooth with harmonics at multiples of 1 / 0.5 s) and the first :data:`RESTART_SKIP`
  samples of each window are left out (restart transients recur every 0.5 s). A peak is
  tested against the mean power of neighbouring bins: F test, with the background's degrees
  of freedom from the exact covariance of the correlated neighbouring bins (Satterthwaite);
  where the neighbours lie below the noise floor the floor is the background (chi-square).
* **Strength** of a kind is the one-sided normal z of its smallest p-value times the number
  of tests made inside the kind (Bonferroni over orders, angles, channels, frequencies), so
  strengths compare between kinds. A kind is returned when its strength exceeds
  :data:`Z_REPORT` (2) and called ``strong`` above :data:`Z_STRONG` (5): p = 2.9e-7 per
  kind, 2.6e-6 family-wise over the nine kinds -- a 5-sigma claim after the look-elsewhere
  correction inside and across kinds, so that white noise gives a strong candidate in well
  under 1 % of analyses.

Kinds
-----
=========================  ====================  ========================================  ========
kind                       physics               signature tested; statistic               tests m
=========================  ====================  ========================================  ========
clutch_order_ripple        facing runout, disc   speed residual (omega_e, omega_c) while   2 angles
                           wobble, pressure-     slipping, periodic in the clutch angle    x 4
                           plate non-flatness:   (integral of omega_c) or the slip angle   orders
                           T_fc modulated with   (integral of omega_e - omega_c); order    x 2
                           the disc angle        spectrum at k = 0.5, 1, 2, 3 against 14   channels
                                                 neighbours k (1 +- 0.12..0.36), pooled    = 16
                                                 over runs: F test (see Spectra)
engine_order_ripple        firing pulses (order  the same in the engine angle while        16
                           2 of a 4-cylinder),   slipping and in the shaft angle while
                           imbalance, crank /    locked
                           torsional dynamics
judder_band                self-excited judder:  a peak at a fixed frequency in 5-20 Hz    2 chan.
                           negative friction     while slipping: pooled spectrum at f0     x indep.
                           gradient              against an annulus 2/T + 0.5 .. + 3 Hz    freqs.
                           d mu / d v < 0        away, F test; dropped when the peak
                                                 moves with a speed between run halves
torque_reversal_lash       gearbox / driveline   energy and signed jump of the speed       2
                           backlash: a clunk at  residuals 0-0.3 s after the model's
                           drive-torque          transmitted torque (O_TFC, in gear, 3 N m
                           reversals             hysteresis) changes sign, against the 40
                                                 nearest-|dT/dt| control windows (same
                                                 mode, >= 0.5 s from any sign change),
                                                 local-linear in log |dT/dt|; Stouffer
                                                 sum with the shared-control covariance,
                                                 t on the controls' degrees of freedom
engine_speed_torque_       full-load torque      engine-torque error (locked, both         1
                           curve falling with    channels) against engine speed: slope at
                           speed (droop)         high load (the upper half of the engine
                                                 map, T_e >= 0.5 full load; the top
                                                 quartile of T_e where fewer than 20
                                                 samples get there) minus slope at low
                                                 load (below the median of T_e)
open_clutch_drag           drag of a disc not    clutch open, engine running: the engine   1
                           fully released /      loses torque in the direction of slip,
                           viscous drag          the turning clutch shaft gains it; drag
                                                 D > 0 fitted jointly with an engine-
                                                 torque offset common to open and locked
                                                 low-load running (an offset is no drag)
slip_speed_dependence      mu(v) not as          clutch-torque error while slipping:       1
                           modelled (in-library  dT = b0 + |T_fc| (b1 + b2 s~ + b3 th~),
                           like: a cross-check)  b2 per 100 rad/s; quintile bins
temperature_dependence     fade mu(theta) not    b3 of the same fit, per 100 K             1
                           as modelled
unclassified               what is left          0.1 s segment means per mode and          8
                                                 channel against white noise (chi-square),
                                                 with the frequency band; only when no
                                                 other kind is strong; strong also needs
                                                 the pipeline's MIN_STRUCTURE_SIGMA
=========================  ====================  ========================================  ========

Why these thresholds: the order and frequency tests compare a bin with its neighbours, so a
smooth (red) residual spectrum left by an in-library mismatch cannot make a peak; orders are
tested only where the order's frequency (and its neighbours') lies between :data:`F_MIN_HZ`
(below it the windowed residual is drift, not a ripple) and :data:`NYQUIST_FRACTION` of the
Nyquist frequency (above it the order aliases: at 100 Hz, order 1 is testable up to ~190 rad/s,
order 2 up to ~100 rad/s), over runs of at least :data:`MIN_CYCLES` cycles (so the order is
resolved from its nearest neighbours). Everything else is in units of the sensor noise,
estimated from each recording itself; no threshold depends on a particular data set.

Known confusions: a driveline compliance that is not yet modelled also rings at tip-in and
tip-out and can pass for lash on the nominal model's residuals (run characterise after the
drive-shaft module is accepted); an engine-order ripple at near-constant engine speed also
makes a fixed-frequency peak (the order test then scores higher).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal
import scipy.special
import scipy.stats

from clutch_gym import layout as L
from clutch_gym.physics.driveline import (
    clutch_side_inertia,
    engine_inertia,
    primary_side_inertia,
    total_ratio,
)

from . import replay as R
from . import thresholds as T
from .data import LOCKED, MODES, OPEN, SLIPPING, Prepared

#: Strength (z, after the within-kind Bonferroni correction) above which a kind is "strong"
Z_STRONG = 5.0
#: Strength above which a kind is returned at all
Z_REPORT = 2.0
#: Shortest run of samples (inside one window) entering a torque-error regression
MIN_SEGMENT = 5
#: Speed orders tested, per revolution of the shaft angle
ORDERS = (0.5, 1.0, 2.0, 3.0)
#: Neighbouring orders of the peak test's background: k (1 + ORDER_STEP m) for
#: NEIGHBOURS[0] <= |m| <= NEIGHBOURS[1], i.e. relative offsets 0.12-0.36 on each side
#: (leaving out those within 10 % of another tested order)
ORDER_STEP = 0.04
NEIGHBOURS = (3, 9)
#: Lowest frequency a tested order (and its neighbours) may have, Hz (below: window drift)
F_MIN_HZ = 3.0
#: Highest frequency of a tested order and neighbours, as a fraction of the Nyquist frequency
NYQUIST_FRACTION = 0.8
#: Cycles of a tested order a run must span (resolves the order from its +-12 % neighbours)
MIN_CYCLES = 8.0
#: Shortest run (samples) entering an order or frequency test
MIN_RUN = 24
#: Fraction of a run in the cosine edges of the spectral taper
TAPER_FRACTION = 0.25
#: Samples after every window start left out of the spectral tests: the restart
#: re-initialises the lock state and hidden states, and a mismatch there is a transient at
#: every start, a comb at multiples of 1 / WINDOW_S that would pass for a peak
RESTART_SKIP = 3
#: Judder band, Hz (take-up judder of dry clutches)
JUDDER_BAND_HZ = (5.0, 20.0)
#: Frequency grid of the judder test, Hz
GRID_HZ = 0.25
#: Width of each side of the judder test's background annulus, Hz
JUDDER_ANNULUS_HZ = 3.0
#: Window after a torque reversal in which a lash shows, s (traversing ~1 rad of play at the
#: primary shaft under a few tens of N m takes 0.1-0.2 s; the clunk follows)
LASH_WINDOW_S = (0.0, 0.3)
#: Window before a reversal the jump is measured against, s
LASH_PRE_S = 0.2
#: Control windows keep this far from any sign change of the model torque, s (the measured
#: reversal may come earlier or later than the model's, and the clunk rings)
LASH_CLEAR_S = 0.5
#: Hysteresis of a torque reversal: the torque must reach -h before and +h after, N m
#: (assumption: several 0.5 N m quantisation steps of a logged ECU torque)
REVERSAL_HYSTERESIS_NM = 3.0
#: ... within this time of the sign change, s
REVERSAL_SPAN_S = 0.3
#: Control windows per event (nearest |dT/dt|, same mode)
LASH_CONTROLS = 40
#: Engine speed below which the engine is not "running", rad/s
ENGINE_RUNNING_RAD_S = 30.0
#: Time after the clutch opened that is not used for the drag test, s (the driveline
#: unloads: shaft wind-up, lash)
OPEN_SETTLE_S = 0.2
#: Clutch-shaft speed above which it is "turning", rad/s
SHAFT_TURNING_RAD_S = 5.0
#: Slip speed below which slipping samples are not used for torque trends, rad/s (the lock-up
#: instant of model and measurement differ by a sample there)
MIN_SLIP_RAD_S = 5.0
#: Segment length of the unclassified structure test (0.1 s at 100 Hz)
SEGMENT = 10
#: Load (T_e over the full-load torque at the engine speed) from which locked running is the
#: droop test's "high load": the upper half of the engine map, where a full-load curve's error
#: lives. A launch and an upshift drive most locked samples at part load (the proving ground's
#: top quartile of T_e sat at a median 0.38 of full load), so the top quartile of T_e, the
#: class before, diluted a droop with part-load samples: its full-load droop cases pg46/47
#: scored 1.1 and 2.2 ("unclassified" instead), 10.2 and 11.9 with this class, the null cases
#: at most 2.0 (thresholds.py, twenty-second change)
DROOP_HIGH_LOAD_FRACTION = 0.5
#: Fewest high-load samples for that class; fewer (a campaign that never runs above half load):
#: the top quartile of T_e, the part-load speed dependence, is tested instead
DROOP_MIN_HIGH_LOAD_SAMPLES = 20

KINDS = ("clutch_order_ripple", "engine_order_ripple", "judder_band", "torque_reversal_lash",
         "engine_speed_torque_droop", "open_clutch_drag", "slip_speed_dependence",
         "temperature_dependence", "unclassified")

# ---- statistics helpers -----------------------------------------------------------------
def _z(logp: float) -> float:
    """One-sided normal z of a log p-value (exact far into the tail)."""
    if not np.isfinite(logp):
        return 0.0 if logp > 0 else 40.0
    logp = min(float(logp), 0.0)
    return float(-scipy.special.ndtri_exp(logp))


def _strength(logp: float, m: int) -> float:
    """z of the Bonferroni-adjusted p (p * m, at most 1)."""
    return _z(min(logp + np.log(max(m, 1)), 0.0))


def _logp_t(t: float, df: float, two_sided: bool) -> float:
    if df > 1e4:
        lp = scipy.stats.norm.logsf(abs(t) if two_sided else t)
    else:
        lp = scipy.stats.t.logsf(abs(t) if two_sided else t, df)
    return float(lp + (np.log(2.0) if two_sided else 0.0))


def _runs(mask: np.ndarray, min_len: int):
    idx = np.flatnonzero(np.diff(np.r_[0, mask.astype(np.int8), 0]))
    return [(a, b) for a, b in zip(idx[::2], idx[1::2], strict=False) if b - a >= min_len]


def _taper(n: int) -> np.ndarray:
    """Tukey taper (cosine edges over TAPER_FRACTION of the run): nearly the whole run's
    information for a sustained ripple, with a main lobe narrow enough for the neighbours."""
    return scipy.signal.windows.tukey(n + 2, TAPER_FRACTION)[1:-1]


def _projections(phases: list[np.ndarray], values: list[np.ndarray], grid: np.ndarray):
    """Tapered projections of each run onto exp(-i grid * phase).

    ``phases[s]`` is the run's angle (or 2 pi t), ``values[s]`` its residual, NaN at samples
    left out (the taper is over the whole run; a left-out sample has weight 0). Returns c
    (S, G) complex, the taper's sum and sum of squares per run (S,)."""
    lengths = np.array([v.size for v in values])
    starts = np.r_[0, np.cumsum(lengths)[:-1]]
    v = np.concatenate(values)
    w = np.concatenate([_taper(n) for n in lengths]) * np.isfinite(v)
    ph = np.concatenate([p - p[0] for p in phases])
    v = np.nan_to_num(v) * w
    m = np.exp(-1j * ph[:, None] * grid[None, :]) * v[:, None]
    c = np.add.reduceat(m, starts, axis=0)
    sw = np.add.reduceat(w, starts)
    sw2 = np.add.reduceat(w * w, starts)
    return c, sw, sw2


def _window_runs(mask: np.ndarray, wid: np.ndarray, min_len: int):
    """Runs of ``mask`` cut at window boundaries, at least ``min_len`` long."""
    edge = np.diff(np.r_[0, mask.astype(np.int8), 0]) != 0
    edge[1:-1] |= mask[1:] & mask[:-1] & (wid[1:] != wid[:-1])
    idx = np.flatnonzero(edge)
    out = []
    k = 0
    while k < idx.size - 1:
        a = idx[k]
        if not mask[a]:
            k += 1
            continue
        b = idx[k + 1]
        if b - a >= min_len:
            out.append((a, b))
        k += 1
    return out


def _lattice_gram(phases: list[np.ndarray], values: list[np.ndarray], step: float,
                  m_max: int) -> np.ndarray:
    """G(m) = sum over runs of |sum_i w_i^2 exp(-i m step phase_i)|^2, m = 0..m_max.

    Under white noise of unit variance the tapered projections at a lattice of frequencies
    (orders) ``f0 + m step`` have covariances ``sum_i w_i^2 exp(-i (m - m') step phase_i)``:
    G gives the exact variance of a sum of their powers, hence the Satterthwaite degrees of
    freedom of a background made of correlated neighbouring bins."""
    g = np.zeros(m_max + 1)
    m = np.arange(m_max + 1)
    for ph, v in zip(phases, values, strict=True):
        w2 = (_taper(v.size) * np.isfinite(v)) ** 2
        e = np.exp(-1j * np.outer(ph - ph[0], m * step)) * w2[:, None]
        g += np.abs(e.sum(axis=0)) ** 2
    return g


def _peak_f(c: np.ndarray, sw2: np.ndarray, gram: np.ndarray, bg_idx: np.ndarray,
            col0: int, bg_cols: np.ndarray):
    """Pooled peak-to-background ratio of tapered projections ``c`` (runs x grid) of
    standardised residuals at column ``col0`` against columns ``bg_cols`` (lattice indices
    ``bg_idx``), its degrees of freedom (d1 from the run weights, d2 Satterthwaite from the
    lattice Gram) and log p. The background is the neighbours' mean power, or the noise
    floor (1) where the neighbours are below it."""
    total = float(sw2.sum())
    num = float((np.abs(c[:, col0]) ** 2).sum()) / total
    j = bg_cols.size
    den = float((np.abs(c[:, bg_cols]) ** 2).sum()) / (j * total)
    diff = np.abs(bg_idx[:, None] - bg_idx[None, :])
    d1 = 2.0 * total ** 2 / float(gram[0])
    d2 = 2.0 * (j * total) ** 2 / float(gram[diff].sum())
    if den < 1.0:
        # quieter than the sensor noise: the noise floor (unit variance, known) is the
        # background, a chi-square test (more conservative than the F test it replaces)
        return num, d1, np.inf, float(scipy.stats.chi2.logsf(num * d1, d1))
    f_stat = num / den
    return f_stat, d1, d2, float(scipy.stats.f.logsf(f_stat, d1, d2))


class _Design:
    """Implied torque errors by regression in the residual domain (see the module docstring).

    A torque error ``X beta`` (N m) acting on a channel through the gain ``g = +-1 / (J sigma)``
    makes that channel's standardised residual grow as the running integral of ``g X beta``;
    inside each contiguous run of selected samples (cut at the windows) the residual is
    regressed on that integral with a free level per run. That is the average of the implied
    torque J sigma d(res)/dt weighted as least squares weights a slope (a smoothed derivative
    averaged over a run reads only the run's ends). Under white unit-variance residuals the
    covariance is exactly (Z'Z)^-1; the cluster-robust one uses the windows as clusters.
    """

    def __init__(self, k: int):
        self.k = k
        self.z: list[np.ndarray] = []
        self.y: list[np.ndarray] = []
        self.cl: list[np.ndarray] = []
        self.rows = 0

    def add(self, rec: _Rec, sel: np.ndarray, X: np.ndarray, terms) -> None:
        """``sel`` (n,) samples, ``X`` (n, k) regressors (rows outside ``sel`` unused),
        ``terms``: (gain (n,), channel) pairs, gain in 1 / (kg m^2 rad/s) (signed)."""
        dt = np.r_[np.diff(rec.t), 0.0]
        for gain, ch in terms:
            m = sel & rec.use[ch] & np.isfinite(gain)
            for a, b in _window_runs(m, rec.wid, MIN_SEGMENT):
                inc = X[a:b - 1] * (gain[a:b - 1] * dt[a:b - 1])[:, None]
                z = np.vstack([np.zeros((1, self.k)), np.cumsum(inc, axis=0)])
                r = rec.r[ch][a:b]
                self.z.append(z - z.mean(axis=0))
                self.y.append(r - r.mean())
                self.cl.append(np.full(b - a, rec.wid[a]))
                self.rows += b - a

    @property
    def n(self) -> int:
        return int(self.rows)

    def fit(self):
        """(beta, cov_white, cov_cluster, clusters) or None if under-determined."""
        if not self.z:
            return None
        Z = np.concatenate(self.z)
        y = np.concatenate(self.y)
        cl = np.concatenate(self.cl)
        if y.size < 3 * self.k:
            return None
        ztz = Z.T @ Z
        scale = np.sqrt(np.maximum(np.diag(ztz), 1e-300))
        ztz_s = ztz / np.outer(scale, scale)
        if np.linalg.cond(ztz_s) > 1e10:
            return None
        bread = np.linalg.inv(ztz_s) / np.outer(scale, scale)
        beta = bread @ (Z.T @ y)
        e = y - Z @ beta
        _, inv = np.unique(cl, return_inverse=True)
        g = int(inv.max()) + 1
        scores = np.stack([np.bincount(inv, weights=Z[:, j] * e, minlength=g)
                           for j in range(self.k)], axis=1)
        corr = g / max(g - 1, 1) * (y.size - 1) / max(y.size - self.k, 1)
        cov_cr = bread @ (scores.T @ scores) @ bread * corr
        return beta, bread, cov_cr, g


def _contrast(fit, c: np.ndarray, two_sided: bool = True, sign: float = 1.0):
    """Estimate, standard error and log p of sign * c'beta (one-sided: > 0)."""
    beta, cov_w, cov_cr, g = fit
    est = float(c @ beta)
    var_w = float(c @ cov_w @ c)
    var_cr = float(c @ cov_cr @ c)
    if var_cr > var_w:
        se, df = np.sqrt(var_cr), max(g - 1, 1)
    else:
        se, df = np.sqrt(max(var_w, 1e-300)), np.inf
    t = sign * est / se
    return est, float(se), _logp_t(t, df, two_sided), int(g)


# ---- per-recording quantities -----------------------------------------------------------
@dataclass
class _Rec:
    d: Prepared
    out: np.ndarray
    n: int
    t: np.ndarray
    dt: float
    r: tuple                 # (r_e, r_c) standardised residuals
    rd: tuple                # ... with a straight line removed per window (spectral tests)
    fresh: np.ndarray        # the first RESTART_SKIP samples of every window
    sigma: tuple             # (sigma_e, sigma_c), rad/s
    use: tuple               # (use_e, use_c)
    we: np.ndarray
    wc: np.ndarray
    th_e: np.ndarray
    th_c: np.ndarray
    mode: np.ndarray
    gear: np.ndarray
    wid: np.ndarray          # window id, unique over all recordings
    j_e: float
    j_cs: np.ndarray         # clutch-side inertia per sample (gear), kg m^2
    j_ch: tuple              # inertia seen by each channel per sample, kg m^2
    slip: np.ndarray         # model slip O_WE - O_WC, rad/s
    slip_meas: np.ndarray
    te: np.ndarray
    load: np.ndarray         # T_e / full-load torque at the measured engine speed
    tfc: np.ndarray
    theta: np.ndarray


def _full_load(omega_e: np.ndarray, pv: np.ndarray) -> np.ndarray:
    """:func:`clutch_gym.physics.engine.full_load_torque` on an array, in numpy (the same
    packed knot table, np.interp semantics; its compiled array signature would cost seconds of
    compilation per process)."""
    k = int(pv[L.ENGINE_FULL_LOAD_KNOTS])
    xs = pv[L.ENGINE_FULL_LOAD_SPEED_RAD_S:L.ENGINE_FULL_LOAD_SPEED_RAD_S + k]
    ys = pv[L.ENGINE_FULL_LOAD_TORQUE_NM:L.ENGINE_FULL_LOAD_TORQUE_NM + k]
    return np.interp(omega_e, xs, ys)


def _detrend(r: np.ndarray, t: np.ndarray, wid: np.ndarray, use: np.ndarray) -> np.ndarray:
    """``r`` less its least-squares straight line in each window (fitted on ``use``).

    A smooth model error makes the windowed residual a sawtooth (it grows inside a window and
    restarts), whose harmonics at multiples of 1 / WINDOW_S would pass for spectral peaks; the
    line takes the sawtooth out and leaves an oscillation of 5 Hz and up nearly whole."""
    w = use.astype(float)
    tc = t - t[0]
    s0 = np.bincount(wid, w)
    s1 = np.bincount(wid, w * tc)
    s2 = np.bincount(wid, w * tc * tc)
    sr = np.bincount(wid, w * r)
    st = np.bincount(wid, w * tc * r)
    det = s0 * s2 - s1 * s1
    ok = (s0 >= 3) & (det > 1e-12 * np.maximum(s0 * s2, 1e-300))
    slope = np.where(ok, (s0 * st - s1 * sr) / np.where(ok, det, 1.0), 0.0)
    icpt = np.where(s0 > 0, (sr - slope * s1) / np.maximum(s0, 1.0), 0.0)
    return r - icpt[wid] - slope[wid] * tc


def _channel_index(d: Prepared, name: str) -> int:
    for i, ch in enumerate(d.channels):
        if ch.name == name:
            return i
    raise ValueError(f"{d.name}: no {name} channel")


def _prepare(recs, outputs, residuals) -> list[_Rec]:
    out = []
    offset = 0
    for d, o, res in zip(recs, outputs, residuals, strict=True):
        ie = _channel_index(d, "omega_e_rad_s")
        ic = _channel_index(d, "omega_c_rad_s")
        n = d.n
        t = np.asarray(d.t, float)
        dt = float(np.median(np.diff(t)))
        we = np.asarray(d.channels[ie].measured, float)
        wc = np.asarray(d.channels[ic].measured, float)
        gear = np.asarray(d.gear, np.int64)
        mode = np.asarray(d.mode, np.int64)
        pv = d.pv
        j_e = float(engine_inertia(pv))
        j_gear = {g: float(clutch_side_inertia(total_ratio(int(g), pv), pv)) if g > 0
                  else float(primary_side_inertia(pv)) for g in np.unique(gear)}
        j_cs = np.vectorize(j_gear.get, otypes=[float])(gear)
        locked = mode == LOCKED
        j_ch = (np.where(locked, j_e + j_cs, j_e), np.where(locked, j_e + j_cs, j_cs))
        wid = np.asarray(d.window_id, np.int64)
        rs, use, sig = [], [], []
        for i in (ie, ic):
            u = d.channels[i].use if d.channels[i].use is not None else np.ones(n, bool)
            rs.append(np.where(u, np.asarray(res[i], float), 0.0))
            use.append(np.asarray(u, bool))
            sig.append(float(d.channels[i].sigma))
        starts = np.r_[True, wid[1:] != wid[:-1]]
        since = np.arange(n) - np.maximum.accumulate(np.where(starts, np.arange(n), 0))
        fresh = since < RESTART_SKIP
        rd = tuple(_detrend(r, t, wid, u & ~fresh) for r, u in zip(rs, use, strict=True))
        flt = _full_load(we, pv)
        te = np.asarray(d.te, float)
        load = np.where(flt > 1.0, te / np.maximum(flt, 1.0), 0.0)
        th_e = np.r_[0.0, np.cumsum(0.5 * (we[1:] + we[:-1]) * np.diff(t))]
        th_c = np.r_[0.0, np.cumsum(0.5 * (wc[1:] + wc[:-1]) * np.diff(t))]
        out.append(_Rec(d=d, out=o, n=n, t=t, dt=dt, r=tuple(rs), rd=rd, fresh=fresh,
                        sigma=tuple(sig),
                        use=tuple(use), we=we, wc=wc, th_e=th_e, th_c=th_c, mode=mode,
                        gear=gear, wid=wid + offset, j_e=j_e, j_cs=j_cs, j_ch=j_ch,
                        slip=o[:, R.O_WE] - o[:, R.O_WC],
                        slip_meas=np.asarray(d.slip, float) if d.slip.size == n else we - wc,
                        te=te, load=load, tfc=o[:, R.O_TFC], theta=o[:, R.O_THETA_CM]))
        offset += int(wid.max()) + 1 if n else 0
    return out


def _candidate(kind: str, physics: str, evidence: dict, strength: float) -> dict:
    strength = float(strength)
    return {"kind": kind, "physics": physics, "evidence": evidence, "strength": strength,
            "strong": bool(strength > Z_STRONG)}


# ---- 1. order ripple ---------------------------------------------------------------------
def _angle(rec: _Rec, name: str):
    if name == "clutch":
        return rec.th_c, rec.wc
    if name == "slip":
        return rec.th_e - rec.th_c, rec.we - rec.wc
    return rec.th_e, rec.we          # "engine", and "shaft" while locked


def _order_test(recs: list[_Rec], mode_id: int, angle: str, ch: int, k: float) -> dict | None:
    steps = np.arange(NEIGHBOURS[0], NEIGHBOURS[1] + 1)
    idx = np.r_[0, -steps, steps]
    grid = k * (1.0 + ORDER_STEP * idx)
    # neighbours near another tested order would hold that order's own peak
    clear = np.array([all(abs(o - q) >= 0.1 * q for q in ORDERS if q != k) for o in grid])
    clear[0] = True
    idx, grid = idx[clear], grid[clear]
    lo, hi = grid.min(), grid.max()
    phases, values, speeds, inert, sig = [], [], [], [], []
    for rec in recs:
        fmax = NYQUIST_FRACTION * 0.5 / rec.dt
        theta, omega = _angle(rec, angle)
        aw = np.abs(omega)
        valid = ((rec.mode == mode_id) & rec.use[ch] & (lo * aw >= 2 * np.pi * F_MIN_HZ)
                 & (hi * aw <= 2 * np.pi * fmax))
        for a, b in _runs(valid, MIN_RUN):
            span = float(np.sum(np.abs(np.diff(theta[a:b]))))
            if k * span < 2 * np.pi * MIN_CYCLES:
                continue
            r = np.where(rec.fresh[a:b], np.nan, rec.rd[ch][a:b])
            if not np.any(r[np.isfinite(r)] != 0):
                continue
            phases.append(theta[a:b])
            values.append(r)
            speeds.append(float(np.median(aw[a:b])))
            inert.append(float(np.median(rec.j_ch[ch][a:b])))
            sig.append(rec.sigma[ch])
    if not values:
        return None
    c, sw, sw2 = _projections(phases, values, grid)
    s = len(values)
    gram = _lattice_gram(phases, values, ORDER_STEP * k, int(idx.max() - idx.min()))
    f_stat, d1, d2, logp = _peak_f(c, sw2, gram, idx[1:], 0, np.arange(1, grid.size))
    # amplitude of the ripple (rad/s) per run: |c| = A sum(w) / 2 over the neighbours' level
    excess = np.abs(c[:, 0]) ** 2 - (np.abs(c[:, 1:]) ** 2).mean(axis=1)
    a2 = 4.0 * np.maximum(excess, 0.0) / sw ** 2 * np.asarray(sig) ** 2
    lengths = np.array([np.isfinite(v).sum() for v in values], float)
    amp = float(np.sqrt(np.sum(lengths * a2) / lengths.sum()))
    speeds = np.array(speeds)
    torque = np.sqrt(np.sum(lengths * a2 * (np.array(inert) * k * speeds) ** 2)
                     / lengths.sum())
    freq = k * speeds / (2 * np.pi)
    return {"order": float(k), "angle": angle, "channel": ("omega_e_rad_s", "omega_c_rad_s")[ch],
            "mode": MODES[mode_id], "F_ratio": float(f_stat), "dof": [d1, d2],
            "log_p": logp, "runs": int(s), "samples": int(lengths.sum()),
            "amplitude_rad_s": amp, "amplitude_sigma": amp / float(np.mean(sig)),
            "torque_amplitude_Nm": float(torque),
            "frequency_range_hz": [float(freq.min()), float(freq.max())]}


def _order_kinds(recs: list[_Rec]) -> list[dict]:
    clutch, engine = [], []
    for ch in (0, 1):
        for k in ORDERS:
            for angle in ("clutch", "slip"):
                clutch.append(_order_test(recs, SLIPPING, angle, ch, k))
            engine.append(_order_test(recs, SLIPPING, "engine", ch, k))
            engine.append(_order_test(recs, LOCKED, "shaft", ch, k))
    out = []
    m = 2 * len(ORDERS) * 2
    for kind, tests in (("clutch_order_ripple", clutch), ("engine_order_ripple", engine)):
        done = [x for x in tests if x is not None]
        if not done:
            continue
        best = min(done, key=lambda x: x["log_p"])
        strength = _strength(best["log_p"], m)
        ev = {k: v for k, v in best.items() if k != "log_p"}
        ev["p_value"] = float(np.exp(best["log_p"]))
        ev["n_tests"] = m
        # the same order in the other angles/channels, for comparison
        ev["F_ratio_by_test"] = {f"{x['mode']}/{x['angle']}/{x['channel']}/order {x['order']:g}":
                                 x["F_ratio"] for x in done
                                 if x["order"] == best["order"]}
        order = f"{best['order']:g}"
        if kind == "clutch_order_ripple":
            rel = ("the clutch disc's own angle" if best["angle"] == "clutch" else
                   "the disc's angle relative to the flywheel (slip angle)")
            physics = (f"Clutch torque modulated at order {order} of {rel} while slipping "
                       f"(facing runout, disc wobble or pressure-plate non-flatness, "
                       f"~{best['torque_amplitude_Nm']:.1f} N m): a module would multiply "
                       f"the clutch torque capacity by 1 + a cos({order} x that angle + phi).")
        else:
            where = ("the engine angle while slipping" if best["angle"] == "engine" else
                     "the shaft angle while locked")
            physics = (f"Speed ripple at order {order} of {where} "
                       f"(~{best['torque_amplitude_Nm']:.1f} N m; order 2 of a 4-cylinder = "
                       f"firing pulses the speed sensor should filter, order 0.5/1 = "
                       f"cylinder imbalance or shaft runout): missing crank/torsional "
                       f"dynamics, a module would add an engine-angle torque harmonic.")
        out.append(_candidate(kind, physics, ev, strength))
    return out


# ---- 2. judder ---------------------------------------------------------------------------
def _slip_runs(recs: list[_Rec], ch: int):
    """(phase 2 pi t, residual (sigma), residual (rad/s), duration, rec, a, b) per slipping
    run; NaN at the samples right after a window restart."""
    runs = []
    for rec in recs:
        for a, b in _runs((rec.mode == SLIPPING) & rec.use[ch], 2 * MIN_RUN):
            r = np.where(rec.fresh[a:b], np.nan, rec.rd[ch][a:b])
            if np.any(r[np.isfinite(r)] != 0):
                runs.append((2 * np.pi * rec.t[a:b], r, r * rec.sigma[ch],
                             float(rec.t[b - 1] - rec.t[a]), rec, a, b))
    return runs


def _pooled_spectrum(runs, grid):
    c, _, sw2 = _projections([x[0] for x in runs], [x[1] for x in runs], grid)
    pooled = (np.abs(c) ** 2).sum(axis=0) / sw2.sum()
    return pooled, sw2


def _band_excess(runs, ch: int, f0: float, annulus: np.ndarray, model: bool) -> float:
    """Mean power at f0 less the annulus' mean, (rad/s)^2 per run sample, of the measured
    speed (``model`` False) or the model's output over the slipping runs, each run less its
    quadratic trend (the launch's speed ramps)."""
    col = (R.O_WE, R.O_WC)[ch]
    phases, values = [], []
    for ph, _, _, _, rec, a, b in runs:
        y = rec.out[a:b, col] if model else (rec.we, rec.wc)[ch][a:b]
        tt = rec.t[a:b] - rec.t[a]
        if y.size < 4:
            continue
        y = y - np.polyval(np.polyfit(tt, y, 2), tt)
        phases.append(ph)
        values.append(np.where(rec.fresh[a:b], np.nan, y))
    if not values:
        return 0.0
    c, _, sw2 = _projections(phases, values, np.r_[f0, annulus])
    power = np.abs(c) ** 2
    return float(((power[:, 0] - power[:, 1:].mean(axis=1)) / sw2).mean())


def _judder(recs: list[_Rec]) -> dict | None:
    lo, hi = JUDDER_BAND_HZ
    results = []
    for ch in (0, 1):
        runs = _slip_runs(recs, ch)
        if not runs:
            continue
        dur = np.array([x[3] for x in runs])
        t_med = float(np.median(dur))
        # the annulus starts beyond the taper's main lobe (2 / T) of a typical run
        delta1 = 2.0 / max(t_med, 0.1) + 0.5
        fmax = min(min(NYQUIST_FRACTION * 0.5 / x[4].dt for x in runs),
                   hi + delta1 + JUDDER_ANNULUS_HZ)
        grid = np.arange(2.0, fmax + 1e-9, GRID_HZ)
        phases, values = [x[0] for x in runs], [x[1] for x in runs]
        c, _, sw2 = _projections(phases, values, grid)
        pooled = (np.abs(c) ** 2).sum(axis=0) / sw2.sum()
        gram = _lattice_gram(phases, values, GRID_HZ, grid.size)
        m_f = int((hi - lo) * t_med / 1.5) + 1
        logp, i, f_stat = 0.0, None, np.nan
        for j in np.flatnonzero((grid >= lo) & (grid <= hi)):
            dist = np.abs(grid - grid[j])
            ann = np.flatnonzero((dist >= delta1) & (dist <= delta1 + JUDDER_ANNULUS_HZ))
            if ann.size < 3:
                continue
            f_j, _, _, lp_j = _peak_f(c, sw2, gram, ann, j, ann)
            if lp_j < logp:
                logp, i, f_stat = lp_j, j, f_j
        if i is None:
            continue
        results.append((logp, ch, i, f_stat, grid, runs, delta1, t_med, m_f, pooled))
    if not results:
        return None
    m = 2 * max(r[8] for r in results)
    logp, ch, i, f_stat, grid, runs, delta1, t_med, _, pooled = min(results, key=lambda r: r[0])
    f0 = float(grid[i])
    # amplitude at f0 (rad/s) against the annulus
    dist = np.abs(grid - f0)
    ann = (dist >= delta1) & (dist <= delta1 + JUDDER_ANNULUS_HZ) & (grid >= 2.0)
    sub = np.r_[f0, grid[ann]]
    craw, swr, _ = _projections([x[0] for x in runs], [x[2] for x in runs], sub)
    excess = np.abs(craw[:, 0]) ** 2 - (np.abs(craw[:, 1:]) ** 2).mean(axis=1)
    lengths = np.array([np.isfinite(x[1]).sum() for x in runs], float)
    a2 = 4.0 * np.maximum(excess, 0.0) / swr ** 2
    amp = float(np.sqrt(np.sum(lengths * a2) / lengths.sum()))
    inert = np.array([np.median(x[4].j_ch[ch][x[5]:x[6]]) for x in runs])
    torque = float(np.sqrt(np.sum(lengths * a2 * (inert * 2 * np.pi * f0) ** 2)
                           / lengths.sum()))
    # does the peak stay put as the speeds change? first and second halves of long runs
    halves = {}
    long_runs = [x for x in runs if x[3] >= 0.8]
    follows = None
    if long_runs:
        for h, name in ((0, "first"), (1, "second")):
            parts = []
            for ph, rn, _, du, rec, a, b in long_runs:
                mid = (a + b) // 2
                s = slice(a, mid) if h == 0 else slice(mid, b)
                off = 0 if h == 0 else mid - a
                seg = rn[off:off + (s.stop - s.start)]
                parts.append((ph[off:off + seg.size],
                              seg / max(float(np.sqrt(np.nanmean(seg ** 2))), 1e-12),
                              None, du / 2, rec, s.start, s.stop))
            pooled_h, _ = _pooled_spectrum(parts, grid)
            near = np.abs(grid - f0) <= 3.0
            j = np.flatnonzero(near)[np.argmax(pooled_h[near])]
            bg = pooled_h[(np.abs(grid - f0) >= 4.0) & (np.abs(grid - f0) <= 8.0)
                          & (grid >= 2.0)]
            speeds = {nm: float(np.median(np.concatenate(
                [np.abs(v(p[4]))[p[5]:p[6]] for p in parts])))
                for nm, v in (("omega_e", lambda r: r.we), ("omega_c", lambda r: r.wc),
                              ("slip", lambda r: r.we - r.wc))}
            halves[name] = {"peak_hz": float(grid[j]),
                            "peak_over_background": float(pooled_h[j] / bg.mean())
                            if bg.size else float("nan"), **{f"{k}_rad_s": v
                                                            for k, v in speeds.items()}}
        f1, f2 = halves["first"]["peak_hz"], halves["second"]["peak_hz"]
        res_hz = 2.0 / (t_med / 2.0)
        follows = []
        for nm in ("omega_e", "omega_c", "slip"):
            s1, s2 = halves["first"][f"{nm}_rad_s"], halves["second"][f"{nm}_rad_s"]
            if s1 <= 0 or s2 <= 0:
                continue
            expected = f1 * s2 / s1
            # tracks that speed: the peak moved as the speed did, and a fixed peak would not
            if abs(expected - f1) > res_hz and abs(f2 - expected) < 0.5 * abs(expected - f1):
                follows.append(nm)
    we_med = float(np.median(np.concatenate([np.abs(x[4].we[x[5]:x[6]]) for x in runs])))
    ev = {"frequency_hz": f0, "channel": ("omega_e_rad_s", "omega_c_rad_s")[ch],
          "F_ratio": float(f_stat), "p_value": float(np.exp(logp)), "n_tests": int(m),
          "runs": len(runs), "median_run_s": t_med,
          "amplitude_rad_s": amp, "amplitude_sigma": amp / float(np.mean(
              [x[4].sigma[ch] for x in runs])), "torque_amplitude_Nm": torque,
          "engine_order_at_peak": f0 * 2 * np.pi / we_med if we_med > 0 else float("nan"),
          "halves": halves, "follows_speed": follows}
    if follows:
        return None       # a speed order, not a fixed frequency: the order tests' business
    # judder is an oscillation of the car: the measured speed must ring at f0 more than the
    # model's does. A residual peak the model's own output carries (a compliant driveline's
    # take-up mode the replay drives harder than the car does, e.g. with the position
    # sensor's noise as its input) is the opposite of missing judder (tried: the sim-to-real
    # car, with no judder at all, showed an 8 Hz "judder" of strength 27 this way)
    ring = {name: _band_excess(runs, ch, f0, grid[ann], model)
            for name, model in (("measured", False), ("model", True))}
    ev["band_excess_rad2_s2"] = ring
    if ring["measured"] <= ring["model"]:
        return None
    physics = (f"Self-excited judder at {f0:.1f} Hz while slipping (a fixed frequency that "
               f"does not follow the speeds, ~{torque:.1f} N m): a negative friction gradient "
               f"d mu / d v < 0 feeding the driveline's take-up mode; a module would add the "
               f"friction gradient and the torsional mode it excites.")
    return _candidate("judder_band", physics, ev, _strength(logp, m))


# ---- 3. torque reversal lash -------------------------------------------------------------
def _lash(recs: list[_Rec]) -> dict | None:
    events, controls = [], []
    for ri, rec in enumerate(recs):
        n = rec.n
        n_post = max(int(round((LASH_WINDOW_S[1] - LASH_WINDOW_S[0]) / rec.dt)), 3)
        n_skip = int(round(LASH_WINDOW_S[0] / rec.dt))
        n_pre = max(int(round(LASH_PRE_S / rec.dt)), 3)
        n_span = max(int(round(REVERSAL_SPAN_S / rec.dt)), 1)
        half = max(int(round(0.1 / rec.dt)), 1)
        eligible = (rec.gear > 0) & ((rec.mode == LOCKED) | (rec.mode == SLIPPING))
        gchg = np.r_[0, np.cumsum(np.diff(rec.gear) != 0)]
        ce = np.r_[0, np.cumsum(eligible)]
        # every candidate start j needs [j - n_pre, j + n_skip + n_post) eligible, one gear
        j = np.arange(n)
        a0, b0 = j - n_pre, j + n_skip + n_post
        inside = (a0 >= 0) & (b0 <= n)
        a0c, b0c = np.clip(a0, 0, n), np.clip(b0, 0, n)
        ok = inside & (ce[b0c] - ce[a0c] == b0c - a0c) & (gchg[np.clip(b0c - 1, 0, n - 1)]
                                                            == gchg[a0c])
        # window statistics by cumulative sums
        re, rc = rec.r
        ue, uc = rec.use[0].astype(float), rec.use[1].astype(float)
        cs = {k: np.r_[0.0, np.cumsum(v)] for k, v in
              (("e2", re ** 2 * ue), ("c2", rc ** 2 * uc), ("ue", ue), ("uc", uc),
               ("e", re * ue), ("c", rc * uc))}

        def wsum(key, a, b, cs=cs, n=n):
            return cs[key][np.clip(b, 0, n)] - cs[key][np.clip(a, 0, n)]

        pa, pb = j + n_skip, j + n_skip + n_post
        cnt = wsum("ue", pa, pb) + wsum("uc", pa, pb)
        energy = (wsum("e2", pa, pb) + wsum("c2", pa, pb)) / np.maximum(cnt, 1.0)
        jump = np.zeros(n)
        for key, ukey in (("e", "ue"), ("c", "uc")):
            post = wsum(key, pa, pb) / np.maximum(wsum(ukey, pa, pb), 1.0)
            pre = wsum(key, j - n_pre, j) / np.maximum(wsum(ukey, j - n_pre, j), 1.0)
            jump += 0.5 * (post - pre)
        tq = rec.tfc
        rate = np.abs(tq[np.clip(j + half, 0, n - 1)] - tq[np.clip(j - half, 0, n - 1)]) \
            / (2 * half * rec.dt)
        direction = np.sign(tq[np.clip(j + half, 0, n - 1)] - tq[np.clip(j - half, 0, n - 1)])
        direction[direction == 0] = 1.0
        # reversals of the model's transmitted torque, with hysteresis
        h = REVERSAL_HYSTERESIS_NM
        sign_change = np.flatnonzero((tq[1:] * tq[:-1] < 0) | ((tq[1:] == 0) & (tq[:-1] != 0)))
        ev_idx = []
        for i in sign_change:
            k = i + 1
            before = tq[max(i - n_span, 0):i + 1]
            after = tq[k:k + n_span]
            s_new = np.sign(tq[k]) if tq[k] != 0 else -np.sign(tq[i])
            if not (np.any(before * -s_new >= h) and np.any(after * s_new >= h)):
                continue
            if not ok[k] or (ev_idx and k - ev_idx[-1] < int(round(0.5 / rec.dt))):
                continue
            ev_idx.append(k)
            events.append({"rec": ri, "energy": energy[k], "jump": jump[k] * s_new,
                           "rate": rate[k], "mode": rec.mode[k], "t_s": float(rec.t[k])})
        # controls: windows that do not overlap each other nor come within LASH_CLEAR_S of
        # any sign change of the torque (the measured reversal need not be the model's),
        # chosen steepest torque change first (the matching needs fast ones)
        span = n_pre + n_skip + n_post
        n_clear = int(round(LASH_CLEAR_S / rec.dt))
        taken = np.zeros(n + span, bool)
        for k in sign_change:
            taken[max(k - n_clear - n_skip - n_post, 0):k + 1 + n_clear + n_pre] = True
        cand = np.flatnonzero(ok)
        for k in cand[np.argsort(-rate[cand], kind="stable")]:
            if taken[k - n_pre:k + n_skip + n_post].any():
                continue
            taken[k - n_pre:k + n_skip + n_post] = True
            controls.append((energy[k], jump[k] * direction[k], rate[k], rec.mode[k]))
    if not events or len(controls) < 10:
        return None
    ctrl = np.array(controls, float)
    n_c = ctrl.shape[0]
    x_all = np.log1p(ctrl[:, 2] / 10.0)
    ys = (np.log(np.maximum(ctrl[:, 0], 1e-6)), ctrl[:, 1])
    y_ev = (np.array([np.log(max(e["energy"], 1e-6)) for e in events]),
            np.array([e["jump"] for e in events]))
    n_ev = len(events)
    # per event: the local linear prediction from its nearest controls (same mode), as
    # weights a_i on all controls, and the local residual variance
    weights = np.zeros((2, n_ev, n_c))
    s2 = np.zeros((2, n_ev))
    rate_gap, k_min = [], n_c
    for i, ev in enumerate(events):
        pool = np.flatnonzero(ctrl[:, 3] == ev["mode"])
        if pool.size < LASH_CONTROLS // 2:
            pool = np.arange(n_c)
        x_ev = np.log1p(ev["rate"] / 10.0)
        near = pool[np.argsort(np.abs(x_all[pool] - x_ev))[:LASH_CONTROLS]]
        rate_gap.append(float(x_ev - np.max(x_all[near])))
        k_min = min(k_min, near.size)
        # local linear in log |dT/dt|: reversals sit at the steepest torque changes, and a
        # compliance's ringing grows with the rate; the trend of the nearest controls is
        # carried to the event's rate, with its prediction error
        design = np.stack([np.ones(near.size), x_all[near] - x_ev], 1)
        pinv = np.linalg.pinv(design)
        for q in range(2):
            coef = pinv @ ys[q][near]
            resid = ys[q][near] - design @ coef
            s2[q, i] = max(float(resid @ resid) / max(near.size - 2, 1), 1e-6)
            weights[q, i, near] = pinv[0]
    zs, ratios = [], []
    for q in range(2):
        pred = weights[q] @ ys[q]
        scale = np.sqrt(s2[q])
        tau = scale * np.sqrt(1.0 + np.sum(weights[q] ** 2, axis=1))
        z = (y_ev[q] - pred) / tau
        # events compared with shared controls are correlated through the shared
        # prediction error: the sum's variance counts it (controls do not overlap)
        cov = (weights[q] @ weights[q].T) * np.outer(scale, scale) / np.outer(tau, tau)
        np.fill_diagonal(cov, 1.0)
        zs.append((z, float(z.sum() / np.sqrt(cov.sum()))))
        if q == 0:
            ratios = np.exp(y_ev[0] - pred)
    z_e, ze = zs[0]
    z_j, zj = zs[1]
    # the controls' spread is estimated (shared by all events): t on the controls' dof
    df = max(k_min - 2, 1)
    lp_e, lp_j = float(scipy.stats.t.logsf(ze, df)), float(scipy.stats.t.logsf(zj, df))
    strength = _strength(min(lp_e, lp_j), 2)
    ev = {"events": n_ev, "controls": int(ctrl.shape[0]),
          "energy_z": ze, "jump_z": zj,
          "median_energy_ratio": float(np.median(ratios)),
          "median_event_rate_beyond_controls": float(np.median(rate_gap)),
          "fraction_events_energy_z_above_2": float(np.mean(z_e > 2.0)),
          "mean_jump_sigma": float(np.mean([e["jump"] for e in events])),
          "event_times_s": [round(e["t_s"], 3) for e in events][:20],
          "window_s": list(LASH_WINDOW_S), "n_tests": 2,
          "p_value": float(np.exp(min(lp_e, lp_j)))}
    physics = ("Excess residual (a speed jump and ringing) right after the drive torque "
               "changes sign at tip-in/tip-out: gearbox/driveline backlash (lash) that "
               "decouples the engine and clutch from the wheels until the play closes (a "
               "clunk); a module would put a dead zone in the drive-shaft torque.")
    return _candidate("torque_reversal_lash", physics, ev, strength)


# ---- torque-error regressions ------------------------------------------------------------
def _engine_terms(rec: _Rec, channels=(0, 1)):
    """How an engine-torque error (delivered - modelled, N m) moves the speed residuals:
    the engine alone with the clutch open or slipping, the whole driveline when locked."""
    locked = rec.mode == LOCKED
    terms = [(1.0 / (rec.j_ch[0] * rec.sigma[0]), 0)]
    if 1 in channels:
        terms.append((np.where(locked, 1.0 / (rec.j_ch[1] * rec.sigma[1]), np.nan), 1))
    return terms


def _clutch_terms(rec: _Rec, sgn: np.ndarray, clutch_side: np.ndarray | None = None):
    """How a torque passed from the engine to the clutch shaft in the direction of slip
    (N m) moves them: the engine loses it, the clutch side gains it (open or slipping)."""
    gain_c = sgn / (rec.j_ch[1] * rec.sigma[1])
    if clutch_side is not None:
        gain_c = np.where(clutch_side, gain_c, np.nan)
    return [(-sgn / (rec.j_ch[0] * rec.sigma[0]), 0), (gain_c, 1)]


def _high_load(mode, we, te, load, high_class: str, threshold: float) -> np.ndarray:
    """Locked running in the droop test's high-load class: ``"full_load"`` (``load`` >=
    ``threshold``) or ``"top_quartile"`` (``te`` >= ``threshold`` N m)."""
    base = (mode == LOCKED) & (we > ENGINE_RUNNING_RAD_S) & (te > 0)
    return base & ((load >= threshold) if high_class == "full_load" else (te >= threshold))


def droop_high_load(d: Prepared, evidence: dict) -> np.ndarray:
    """The samples of ``d`` in the high-load class of an ``engine_speed_torque_droop``
    candidate (its ``evidence``): where the droop it reports acts."""
    we = np.asarray(d.channels[_channel_index(d, "omega_e_rad_s")].measured, float)
    te = np.asarray(d.te, float)
    flt = _full_load(we, d.pv)
    load = np.where(flt > 1.0, te / np.maximum(flt, 1.0), 0.0)
    return _high_load(np.asarray(d.mode), we, te, load, evidence["high_load_class"],
                      evidence["high_load_threshold"])


def _droop(recs: list[_Rec]) -> dict | None:
    # locked only: with the clutch open a drag would pass for an engine error, and slipping
    # mixes in the clutch torque's error
    sels = [(rec.mode == LOCKED) & rec.use[0] & (rec.we > ENGINE_RUNNING_RAD_S) for rec in recs]
    te = np.concatenate([rec.te[s] for rec, s in zip(recs, sels, strict=True)])
    if te.size < 50:
        return None
    q75, q50 = np.quantile(te, 0.75), np.quantile(te, 0.5)
    loads = np.concatenate([rec.load[s] for rec, s in zip(recs, sels, strict=True)])
    if int(np.sum(loads >= DROOP_HIGH_LOAD_FRACTION)) >= DROOP_MIN_HIGH_LOAD_SAMPLES:
        high_class, threshold = "full_load", DROOP_HIGH_LOAD_FRACTION
    else:
        high_class, threshold = "top_quartile", float(q75)
    classes = []
    for rec, sel in zip(recs, sels, strict=True):
        hi = sel & _high_load(rec.mode, rec.we, rec.te, rec.load, high_class, threshold)
        classes.append((hi, sel & (rec.te <= q50) & ~hi))
    load_hi = np.concatenate([rec.load[h] for rec, (h, _) in zip(recs, classes, strict=True)])
    w_hi = np.concatenate([rec.we[h] for rec, (h, _) in zip(recs, classes, strict=True)])
    w_lo = np.concatenate([rec.we[lo] for rec, (_, lo) in zip(recs, classes, strict=True)])
    if w_hi.size < 20 or w_lo.size < 20 or np.ptp(w_hi) < 20.0:
        return None
    mh, ml = float(w_hi.mean()), float(w_lo.mean())
    des = _Design(4)
    for rec, (hi, lo) in zip(recs, classes, strict=True):
        h, l_ = hi.astype(float), lo.astype(float)
        X = np.stack([h, l_, h * (rec.we - mh) / 100.0, l_ * (rec.we - ml) / 100.0], 1)
        des.add(rec, hi | lo, X, _engine_terms(rec))
    fit = des.fit()
    if fit is None:
        return None
    est, se, logp, g = _contrast(fit, np.array([0.0, 0.0, 1.0, -1.0]))
    hi_slope, hi_se, _, _ = _contrast(fit, np.array([0.0, 0.0, 1.0, 0.0]))
    lo_slope, lo_se, _, _ = _contrast(fit, np.array([0.0, 0.0, 0.0, 1.0]))
    hi_mean, hi_mean_se, _, _ = _contrast(fit, np.array([1.0, 0.0, 0.0, 0.0]))
    sign = "falls" if est < 0 else "rises"
    ev = {"slope_difference_Nm_per_100_rad_s": est, "slope_difference_se_Nm_per_100_rad_s": se,
          "z": est / se, "high_load_slope_Nm_per_100_rad_s": hi_slope,
          "high_load_slope_se_Nm_per_100_rad_s": hi_se,
          "low_load_slope_Nm_per_100_rad_s": lo_slope,
          "low_load_slope_se_Nm_per_100_rad_s": lo_se,
          "high_load_mean_error_Nm": hi_mean, "high_load_mean_error_se_Nm": hi_mean_se,
          # the high-load class: T_e >= threshold x full load ("full_load"), or T_e >=
          # threshold N m ("top_quartile")
          "high_load_class": high_class, "high_load_threshold": threshold,
          "low_load_below_Nm": float(q50),
          "high_load_median_fraction_of_full_load": float(np.median(load_hi))
          if load_hi.size else float("nan"),
          "high_load_speed_range_rad_s": [float(w_hi.min()), float(w_hi.max())],
          "low_load_speed_range_rad_s": [float(w_lo.min()), float(w_lo.max())],
          "samples": des.n, "windows": g, "p_value": float(np.exp(logp)), "n_tests": 1}
    physics = (f"At high load the engine's delivered torque {sign} with engine speed against "
               f"the logged torque ({est:+.1f} N m per 100 rad/s more than at low load): the "
               f"full-load torque curve / speed droop is missing; a module would cap or scale "
               f"the delivered torque by a speed-dependent full-load curve.")
    return _candidate("engine_speed_torque_droop", physics, ev, _strength(logp, 1))


def _open_drag(recs: list[_Rec]) -> dict | None:
    """Joint fit: drag D + D' (|slip| - median) across the open clutch, and an engine-torque
    offset T0 common to the open and the locked low-load samples (an offset is not a drag)."""
    lock_loads = np.concatenate([rec.load[(rec.mode == LOCKED) & rec.use[0]] for rec in recs])
    q50 = float(np.quantile(lock_loads, 0.5)) if lock_loads.size else -np.inf
    opens = []
    for rec in recs:
        sel = ((rec.mode == OPEN) & (rec.we > ENGINE_RUNNING_RAD_S)
               & (np.abs(rec.slip_meas) > MIN_SLIP_RAD_S))
        # not while the driveline unloads after the clutch opened (wind-up, lash)
        entered = np.flatnonzero((rec.mode[1:] == OPEN) & (rec.mode[:-1] != OPEN)) + 1
        for k in entered:
            sel[k:np.searchsorted(rec.t, rec.t[k] + OPEN_SETTLE_S)] = False
        opens.append(sel)
    s_all = np.concatenate([np.abs(rec.slip_meas[s]) for rec, s in zip(recs, opens, strict=True)])
    if s_all.size < 20:
        return None
    s_med = float(np.median(s_all))
    has_slope = np.ptp(s_all) > 20.0
    k = 3 if has_slope else 2
    des = _Design(k)
    n_clutch = 0
    for rec, sel in zip(recs, opens, strict=True):
        sgn = np.sign(rec.slip_meas)
        turning = np.abs(rec.wc) > SHAFT_TURNING_RAD_S
        x = (np.abs(rec.slip_meas) - s_med) / 100.0
        X = np.stack([np.ones(rec.n), np.zeros(rec.n)] + ([x] if has_slope else []), 1)
        # the engine's own offset acts on the engine side only, with the engine's sign
        X_open = X.copy()
        for gain, ch in _clutch_terms(rec, sgn, turning):
            Xc = X_open.copy()
            if ch == 0:
                Xc[:, 1] = -sgn          # T0 on the engine: gain -sgn/J * (-sgn) = +1/J
            des.add(rec, sel, Xc, [(gain, ch)])
        n_clutch += int((sel & turning & rec.use[1]).sum())
        sel_l = (rec.mode == LOCKED) & (rec.load <= q50) & (rec.we > ENGINE_RUNNING_RAD_S)
        X_l = np.zeros((rec.n, k))
        X_l[:, 1] = 1.0
        des.add(rec, sel_l, X_l, _engine_terms(rec))
    fit = des.fit()
    if fit is None:
        return None
    c = np.zeros(k)
    c[0] = 1.0
    drag, se_d, logp, g = _contrast(fit, c, two_sided=False)
    c = np.zeros(k)
    c[1] = 1.0
    offset, se_o, _, _ = _contrast(fit, c)
    slope, se_s = float("nan"), float("nan")
    if has_slope:
        # the slope on |slip| is evidence, not a test: its leverage sits in a few windows
        c = np.zeros(k)
        c[2] = 1.0
        slope, se_s, _, _ = _contrast(fit, c)
    m = 1
    ev = {"drag_Nm": drag, "drag_se_Nm": se_d, "z": drag / se_d,
          "drag_slope_Nm_per_100_rad_s": slope, "drag_slope_se_Nm_per_100_rad_s": se_s,
          "engine_torque_offset_Nm": offset, "engine_torque_offset_se_Nm": se_o,
          "slip_range_rad_s": [float(s_all.min()), float(s_all.max())],
          "open_samples": int(s_all.size), "clutch_side_samples": n_clutch,
          "windows": g, "p_value": float(np.exp(logp)), "n_tests": m}
    physics = (f"With the clutch open the engine loses ~{drag:.1f} N m in the direction of "
               f"slip to the clutch shaft (beyond an engine-torque offset common to open and "
               f"locked running): drag of a disc that is not fully released, or viscous drag "
               f"across the gap; a module would add T_drag = d0 + d1 |slip| across the open "
               f"clutch.")
    return _candidate("open_clutch_drag", physics, ev, _strength(logp, m))


def _clutch_torque_trends(recs: list[_Rec]) -> list[dict]:
    """Implied clutch-torque error while slipping against sliding speed and temperature:
    dT = b0 + |T_fc| (b1 + b2 (|slip| - med) / 100 rad/s + b3 (theta - med) / 100 K)."""
    sels = [(rec.mode == SLIPPING) & (np.abs(rec.slip) > MIN_SLIP_RAD_S) & (rec.gear > 0)
            for rec in recs]
    if sum(int(s.sum()) for s in sels) < 50:
        return []
    s_all = np.concatenate([np.abs(rec.slip[s]) for rec, s in zip(recs, sels, strict=True)])
    th_all = np.concatenate([rec.theta[s] for rec, s in zip(recs, sels, strict=True)])
    s_med, th_med = float(np.median(s_all)), float(np.median(th_all))
    des = _Design(4)
    for rec, sel in zip(recs, sels, strict=True):
        tfc = np.abs(rec.tfc)
        X = np.stack([np.ones(rec.n), tfc, tfc * (np.abs(rec.slip) - s_med) / 100.0,
                      tfc * (rec.theta - th_med) / 100.0], 1)
        des.add(rec, sel, X, _clutch_terms(rec, np.sign(rec.slip)))
    fit = des.fit()
    if fit is None:
        return []
    out = []
    for kind, col, var_all, unit, per in (
            ("slip_speed_dependence", 2, s_all, "rad_s", "per_100_rad_s"),
            ("temperature_dependence", 3, th_all, "C", "per_100_K")):
        if np.ptp(var_all) < 10.0:
            continue
        c = np.zeros(4)
        c[col] = 1.0
        est, se, logp, g = _contrast(fit, c)
        # relative clutch-torque error by quintile bins of the variable (evidence)
        edges = np.unique(np.quantile(var_all, np.linspace(0, 1, 6)))
        nb = edges.size - 1
        bins = []
        if nb >= 2:
            bdes = _Design(nb + 1)
            for rec, sel in zip(recs, sels, strict=True):
                v = np.abs(rec.slip) if unit == "rad_s" else rec.theta
                idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, nb - 1)
                X = np.zeros((rec.n, nb + 1))
                X[:, 0] = 1.0
                X[np.arange(rec.n), 1 + idx] = np.abs(rec.tfc)
                bdes.add(rec, sel, X, _clutch_terms(rec, np.sign(rec.slip)))
            bfit = bdes.fit()
            if bfit is not None:
                for j in range(nb):
                    cj = np.zeros(nb + 1)
                    cj[1 + j] = 1.0
                    e_j, s_j, _, _ = _contrast(bfit, cj)
                    bins.append({f"from_{unit}": float(edges[j]),
                                 f"to_{unit}": float(edges[j + 1]),
                                 "relative_error": e_j, "relative_error_se": s_j})
        rel = np.array([b_["relative_error"] for b_ in bins])
        mono = (float(scipy.stats.spearmanr(np.arange(rel.size), rel)[0])
                if rel.size >= 3 and np.ptp(rel) > 0 else float("nan"))
        ev = {f"relative_change_{per}": est, f"relative_change_se_{per}": se, "z": est / se,
              "bins": bins, "bin_trend_spearman": mono, "samples": des.n, "windows": g,
              "p_value": float(np.exp(logp)), "n_tests": 1}
        direction = "rises" if est > 0 else "falls"
        if kind == "slip_speed_dependence":
            physics = (f"While slipping the clutch torque {direction} with sliding speed "
                       f"beyond the model ({100 * est:+.1f} % of T_fc per 100 rad/s): a "
                       f"friction coefficient mu(v) not as modelled (Stribeck / slip "
                       f"gradient; the library's mu_slip modules model it).")
        else:
            physics = (f"While slipping the clutch torque {direction} with facing temperature "
                       f"beyond the model ({100 * est:+.1f} % of T_fc per 100 K): fade "
                       f"mu(theta) not as modelled (the library's fade modules model it).")
        out.append(_candidate(kind, physics, ev, _strength(logp, 1)))
    return out


# ---- fallback ----------------------------------------------------------------------------
_BANDS_HZ = ((0.0, 2.0), (2.0, 5.0), (5.0, 20.0), (20.0, 50.0))


def _unclassified(recs: list[_Rec]) -> dict | None:
    cells = []
    for mode_id in range(len(MODES)):
        for ch in (0, 1):
            seg_means, windows = [], 0
            for rec in recs:
                sel = (rec.mode == mode_id) & rec.use[ch]
                for a, b in _runs(sel, SEGMENT):
                    # cut at window boundaries
                    w = rec.wid[a:b]
                    cuts = np.r_[0, np.flatnonzero(np.diff(w)) + 1, b - a]
                    for c0, c1 in zip(cuts[:-1], cuts[1:], strict=False):
                        m = (c1 - c0) // SEGMENT
                        if m < 1:
                            continue
                        v = rec.r[ch][a + c0:a + c0 + m * SEGMENT].reshape(m, SEGMENT)
                        seg_means.append(v.mean(axis=1))
                        windows += 1
            if not seg_means:
                continue
            mm = np.concatenate(seg_means)
            dof = max(mm.size - windows // 2, 1)
            q = float(SEGMENT * np.sum(mm ** 2))
            logp = float(scipy.stats.chi2.logsf(q, dof))
            rms = float(np.sqrt(max(np.mean(mm ** 2) - 1.0 / SEGMENT, 0.0)))
            cells.append((logp, mode_id, ch, rms, q / dof, int(mm.size)))
    if not cells:
        return None
    logp, mode_id, ch, rms, ratio, nseg = min(cells)
    # power by frequency band of that cell, relative to white noise
    bands = {}
    runs = []
    for rec in recs:
        for a, b in _runs((rec.mode == mode_id) & rec.use[ch], 2 * MIN_RUN):
            runs.append((2 * np.pi * rec.t[a:b], rec.r[ch][a:b]))
    if runs:
        fmax = 0.5 / float(np.median([r.dt for r in recs]))
        grid = np.arange(0.25, fmax, 0.25)
        c, _, sw2 = _projections([x[0] for x in runs], [x[1] for x in runs], grid)
        pooled = (np.abs(c) ** 2).sum(axis=0) / sw2.sum()
        for lo, hi in _BANDS_HZ:
            s = (grid >= lo) & (grid < hi)
            if s.any():
                bands[f"{lo:g}-{hi:g}_hz"] = float(pooled[s].mean())
    dominant = max(bands, key=bands.get) if bands else "unknown"
    ev = {"mode": MODES[mode_id], "channel": ("omega_e_rad_s", "omega_c_rad_s")[ch],
          "structure_sigma": rms, "q_over_dof": ratio, "segments": nseg,
          "power_over_white_by_band": bands, "dominant_band": dominant,
          "p_value": float(np.exp(logp)), "n_tests": 2 * len(MODES)}
    physics = (f"Structure left in {ev['channel']} while {MODES[mode_id]} (mostly in "
               f"{dominant.replace('_hz', ' Hz')}) that none of the tested signatures explains: "
               f"physics outside this catalogue.")
    cand = _candidate("unclassified", physics, ev, _strength(logp, 2 * len(MODES)))
    # practical significance as the pipeline's structure test has it: below
    # MIN_STRUCTURE_SIGMA the structure is visible but too small to call physics missing
    cand["strong"] = cand["strong"] and rms >= T.MIN_STRUCTURE_SIGMA
    return cand


# ---- entry point -------------------------------------------------------------------------
def order_phases(recs: list[Prepared], outputs: list[np.ndarray], residuals: list[np.ndarray],
                 evidence: dict) -> list[float]:
    """Each recording's phase (rad) of the order ripple a ``clutch_order_ripple`` candidate
    (its ``evidence``: order, angle, channel) reports: the argument of the slipping residual's
    projection on exp(-i k angle), the angle integrated from the measured speeds from the
    recording's first sample (0 where it has no slipping samples). A disc's angle at the
    start differs run to run; a campaign's ripple is one amplitude at each run's phase."""
    rs = _prepare(recs, outputs, residuals)
    ch = 0 if evidence["channel"] == "omega_e_rad_s" else 1
    out = []
    for rec in rs:
        theta, _ = _angle(rec, evidence["angle"])
        sel = (rec.mode == SLIPPING) & rec.use[ch] & ~rec.fresh
        c = np.sum(rec.rd[ch][sel] * np.exp(-1j * evidence["order"] * theta[sel]))
        out.append(float(np.angle(c)) if sel.any() else 0.0)
    return out


def open_clutch_drag(recs: list[Prepared], outputs: list[np.ndarray],
                     residuals: list[np.ndarray]) -> dict | None:
    """The ``open_clutch_drag`` candidate alone (see :func:`characterise`), or None."""
    if not recs:
        return None
    return _open_drag(_prepare(recs, outputs, residuals))


def characterise(recs: list[Prepared], outputs: list[np.ndarray],
                 residuals: list[np.ndarray]) -> list[dict]:
    """Physical explanations for residual structure that the accepted modules left, with
    evidence.

    ``recs``: the prepared recordings; ``outputs``: each one's replay outputs (n, N_OUT) of
    the model whose residuals are judged; ``residuals``: its windowed standardised residuals
    (n_channels, n). Returns candidate dicts ``{"kind", "physics", "evidence", "strength",
    "strong"}``, strongest first, only kinds with strength > :data:`Z_REPORT`; see the module
    docstring for the kinds, their statistics and thresholds. ``unclassified`` appears only
    when no other kind is strong.
    """
    if not recs:
        return []
    rs = _prepare(recs, outputs, residuals)
    found: list[dict] = []
    found += _order_kinds(rs)
    for fn in (_judder, _lash, _droop, _open_drag):
        c = fn(rs)
        if c is not None:
            found.append(c)
    found += _clutch_torque_trends(rs)
    if not any(c["strong"] for c in found):
        c = _unclassified(rs)
        if c is not None:
            found.append(c)
    found = [c for c in found if c["strength"] > Z_REPORT]
    found.sort(key=lambda c: -c["strength"])
    return found
