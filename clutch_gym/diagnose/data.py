"""Recordings prepared for replay: inputs, noise floors, windows, mode labels, residuals.

Everything the statistics need is computed once per recording here, so the fitting loop only
runs the compiled replay and a few vector operations.

**Noise floor.** Each channel's sensor noise sigma is estimated from the recording itself, as
the robust (MAD) spread of its second differences divided by sqrt(6): white noise of sigma
gives second differences of variance 6 sigma^2, while 100 Hz driveline dynamics contribute
little at that lag. Residuals are expressed in units of this sigma.

**Windows.** The windowed replay restarts every ``window_s`` from the measured speeds,
averaged over +-2 samples. What remains of the restart noise is a constant per window (the
speeds are integrators), so each channel's residual has its per-window mean removed: the
residual then is white noise of variance (1 - 1/W) when the model is right, and any structure
inside a window is mismatch.

**Slow channels.** Temperatures logged as sample-and-hold values are interpolated between
their update instants (:func:`reconstruct_slow_channel`).

**Modes.** Every sample is labelled ``open`` (clutch below the kiss point), ``slipping``,
``locked`` (measured slip within the noise) or ``shifting`` (neutral, and 0.3 s after a gear
change).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from clutch_gym.params import pack
from clutch_gym.physics.cushion import clamp_force
from clutch_gym.physics.thermal import cushion_steady_state_C
from clutch_gym.recordings import Recording

from . import nuisance as NU
from . import replay as R
from .robust import second_difference_sigma

MODES = ("open", "slipping", "locked", "shifting")
OPEN, SLIPPING, LOCKED, SHIFTING = range(4)

#: Window length of the multiple-shooting replay, s (assumption: long enough that a 20 %
#: torque or mass error builds several noise sigmas, short enough that a shifted lock-up
#: instant does not dominate; shuffle at 2-10 Hz fits 1-5 periods)
WINDOW_S = 0.5
#: Replay integration substeps per sample (100 Hz -> 2.5 ms, the plant's own step)
SUBSTEPS = 4
#: Time after a gear change still counted as shifting, s (assumption: the dog engages and
#: the gear signal is sampled; two periods at 100 Hz)
SHIFT_MARGIN_S = 0.05
#: Clutch-shaft speeds below this are not judged, rad/s: a tooth-wheel speed sensor reads a
#: speed only once a tooth passes per sample (a 30-tooth wheel logged at 100 Hz: 21 rad/s);
#: below, its reading is a held or averaged period, not the speed (assumption from the
#: sensor chain; the launches' first tenths of a second)
MIN_SENSOR_SPEED_RAD_S = 25.0


def noise_floor(y: np.ndarray) -> float:
    """Robust white-noise sigma of a sampled signal from its second differences."""
    sigma = second_difference_sigma(y)
    if np.isnan(sigma):
        return sigma
    if sigma <= 0.0:
        # quantised, nearly constant signal: one quantisation step / sqrt(12) floor
        steps = np.diff(np.unique(np.round(y, 9)))
        q = steps.min() if steps.size else 1e-6
        sigma = q / np.sqrt(12.0)
    return float(sigma)


def reconstruct_slow_channel(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A sample-and-hold channel (a TCU temperature estimate updated every 0.5-2.6 s)
    resampled by linear interpolation between its update instants.

    Held values lag the quantity by up to one update period; at 270-300 C the facing's
    fade is steep enough (0.45 %/K) that a 10 K lag is a visible torque error. A channel
    whose value changes at most samples is already fast and is returned unchanged.
    """
    y = np.asarray(y, float)
    changes = np.flatnonzero(np.diff(y) != 0.0) + 1
    if changes.size > 0.2 * y.size:
        return y
    knots = np.r_[0, changes]
    return np.interp(t, t[knots], y[knots])


def _smooth(y: np.ndarray, half: int = 2) -> np.ndarray:
    k = np.ones(2 * half + 1) / (2 * half + 1)
    padded = np.pad(y, half, mode="edge")
    return np.convolve(padded, k, mode="valid")


def _denoised_position(x: np.ndarray) -> np.ndarray:
    """The measured bearing position as the clutch's input, its sensor noise filtered.

    Near full clamp the clamp load rises ~80 % per mm of bearing travel, so 0.01 mm of
    position noise is ~1 N m of torque noise, which the replay integrates into a random walk
    of several speed-noise sigmas per window (errors in variables). A centred quadratic
    Savitzky-Golay filter over 9 samples halves the noise and keeps ramps and the actuator's
    curvature; the residual of the position channel itself is still taken against the raw
    measurement.
    """
    import scipy.signal

    x = np.asarray(x, float)
    if x.size < 9:
        return x
    return scipy.signal.savgol_filter(x, 9, 2, mode="interp")


def _initial_values(t: np.ndarray, y: np.ndarray, gear: np.ndarray) -> np.ndarray:
    """Restart values for the windows: the centred 5-sample mean, except right after a gear
    change, where that mean would straddle the synchroniser's kink: there a straight line
    through the next 9 samples of the new gear, read at its first sample."""
    out = _smooth(np.asarray(y, float))
    for k in np.flatnonzero(np.diff(gear) != 0) + 1:
        end = k + 1
        while end < min(k + 9, y.size) and gear[end] == gear[k]:
            end += 1
        if end - k >= 3:
            slope, intercept = np.polyfit(t[k:end] - t[k], y[k:end], 1)
            out[k] = intercept
        else:
            out[k] = y[k]
    return out


@dataclass
class Channel:
    name: str          # recording column
    out_col: int       # replay output column
    measured: np.ndarray
    sigma: float
    use: np.ndarray | None = None   # samples that enter the statistics (set by the labelling)
    #: per-sample factor >= 1 on sigma for what an uncertain input adds (None: 1 everywhere;
    #: :func:`input_uncertainty`)
    scale: np.ndarray | None = None


@dataclass
class Prepared:
    """One recording ready for replay."""

    rec: Recording
    pv: np.ndarray                     # packed parameters with the sidecar's known values
    t: np.ndarray
    te: np.ndarray
    x_meas: np.ndarray                 # NaN-filled if not recorded
    x_ref: np.ndarray
    gear: np.ndarray
    next_gear: np.ndarray
    neutral_elapsed: np.ndarray
    theta_cm_in: np.ndarray
    theta_cs_in: np.ndarray
    theta_a: float
    theta_cm0: float
    theta_cs0: float
    we_init: np.ndarray
    wc_init: np.ndarray
    x_init: np.ndarray
    window_start: np.ndarray
    free_start: np.ndarray
    window_id: np.ndarray
    channels: list[Channel]
    mode: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    #: base corrections: the input alignment (engine-torque and command delays, s)
    cv: np.ndarray = field(default_factory=lambda: R.NEUTRAL.copy())
    slip: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: per-run nuisance: prior sigma of each (``nuisance.NAMES``, physical units), and the
    #: logged facing temperature as a measurement (None when not logged)
    nu_sigma: np.ndarray = field(default_factory=lambda: np.zeros(NU.N_NU))
    theta_log: NU.TemperatureLog | None = None
    #: the campaign's share of stale command reads (:func:`stale_read_rate`; 0: none) and
    #: this recording's flagged stale reads
    stale_rate: float = 0.0
    stale_commands: int = 0

    @property
    def name(self) -> str:
        return self.rec.name

    @property
    def n(self) -> int:
        return self.t.shape[0]

    @property
    def manoeuvre(self) -> str:
        return str(self.rec.sidecar.get("manoeuvre", "recording"))

    def run(self, pv: np.ndarray, cv: np.ndarray, windowed: bool = True) -> np.ndarray:
        """Replay with parameters ``pv`` and corrections ``cv``; returns (n, N_OUT)."""
        out = np.empty((self.n, R.N_OUT))
        R.replay(pv, cv, self.t, self.te, self.x_meas, self.x_ref, self.gear, self.next_gear,
                 self.neutral_elapsed, self.theta_cm_in, self.theta_cs_in, self.theta_a,
                 self.theta_cm0, self.theta_cs0, self.we_init, self.wc_init, self.x_init,
                 self.window_start if windowed else self.free_start, SUBSTEPS, out)
        return out

    def residuals(self, out: np.ndarray, windowed: bool = True) -> np.ndarray:
        """Standardised residuals (measured - model) / sigma, shape (n_channels, n).

        Windowed residuals have their per-window mean removed (see the module docstring).
        Samples a channel does not use (``Channel.use``) are 0.
        """
        res = np.zeros((len(self.channels), self.n))
        for i, ch in enumerate(self.channels):
            use = ch.use if ch.use is not None else np.ones(self.n, bool)
            r = (ch.measured - out[:, ch.out_col]) / ch.sigma
            if windowed:
                r = r - _window_means(r, self.window_id, use)
            if ch.scale is not None:
                r = r / ch.scale
            res[i] = np.where(use, r, 0.0)
        return res

    def used(self) -> np.ndarray:
        """(n_channels, n) mask of the samples each channel contributes."""
        return np.array([ch.use if ch.use is not None else np.ones(self.n, bool)
                         for ch in self.channels])


#: Savitzky-Golay derivative of a residual inside each replay window: samples (0.1 s at
#: 100 Hz) and polynomial order
WINDOW_DERIVATIVE_SAMPLES = 11
WINDOW_DERIVATIVE_ORDER = 2


def _savgol_operators() -> tuple[np.ndarray, np.ndarray]:
    """The linear maps of ``savgol_filter(y, WINDOW_DERIVATIVE_SAMPLES, ORDER, deriv=1)``: the
    interior's correlation kernel, and the (n x n) map of a signal's first/last n samples onto
    the output there (mode "interp": a polynomial fitted to the ends)."""
    import scipy.signal

    n, order = WINDOW_DERIVATIVE_SAMPLES, WINDOW_DERIVATIVE_ORDER
    kernel = scipy.signal.savgol_coeffs(n, order, deriv=1, delta=1.0, use="dot")
    ends = scipy.signal.savgol_filter(np.eye(n), n, order, deriv=1, delta=1.0, axis=0)
    return kernel, ends


_SG_KERNEL, _SG_ENDS = _savgol_operators()


def window_derivative(d, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dy/dt by a Savitzky-Golay filter run inside each replay window of ``d`` (its ``t`` and
    ``window_id``, windows contiguous); (values, in a window long enough to filter). Values
    are 0 in shorter windows.

    The same numbers as ``savgol_filter`` run window by window (a test holds them equal),
    computed as one correlation over the whole recording with each window's ends replaced by
    their polynomial fit: the filter is linear, and run per window its edge fits cost more
    than the rest of a signature check."""
    n = WINDOW_DERIVATIVE_SAMPLES
    half = n // 2
    dt = float(np.median(np.diff(d.t)))
    out = np.zeros(y.size)
    if y.size >= n:
        out[half:-half] = np.correlate(y, _SG_KERNEL, mode="valid")
    starts = np.flatnonzero(np.r_[True, np.diff(d.window_id) != 0])
    ends = np.r_[starts[1:], y.size]
    filtered = np.zeros(y.size, bool)
    for a, b in zip(starts, ends, strict=True):
        if b - a >= n:
            out[a:a + half] = _SG_ENDS[:half] @ y[a:a + n]
            out[b - half:b] = _SG_ENDS[-half:] @ y[b - n:b]
            filtered[a:b] = True
    out[~filtered] = 0.0
    return out / dt, filtered


def _window_means(r: np.ndarray, window_id: np.ndarray, use: np.ndarray) -> np.ndarray:
    sums = np.bincount(window_id, weights=np.where(use, r, 0.0))
    counts = np.bincount(window_id, weights=use.astype(float))
    return (sums / np.maximum(counts, 1.0))[window_id]


def _base_pv(rec: Recording) -> np.ndarray:
    params = rec.params()
    changes = {}
    mass = rec.known("mass_kg")
    if mass is not None:
        changes.setdefault("vehicle", {})["mass_kg"] = float(mass)
    grade = rec.known("road_grade_rad")
    if grade is not None:
        changes.setdefault("vehicle", {})["road_grade_rad"] = float(grade)
    if changes:
        params = params.replace(**changes)
    return pack(params)


def prepare(rec: Recording, window_s: float = WINDOW_S, nuisance: bool = True) -> Prepared:
    """Build the replay inputs, windows, noise floors and mode labels of one recording.

    ``nuisance``: estimate the per-run nuisance parameters (``nuisance.py``); the facing
    temperature is then a state of the heat balance and its log a measurement. Without, the
    replay's facing temperature is pulled towards its log (``replay.TEMPERATURE_FUSION_S``).
    """
    rec.validate()
    n = rec.n
    n_gears = len(rec.params().driveline.gear_ratios)
    too_high = np.flatnonzero(np.asarray(rec.gear) > n_gears)
    if too_high.size:
        raise rec.error("gear", f"gear {int(rec.gear[too_high[0]])} but the vehicle's "
                        f"parameter file defines {n_gears} gears "
                        f"({too_high.size} such rows)", int(too_high[0]))
    t = np.ascontiguousarray(rec.t_s, float)
    nan = np.full(n, np.nan)
    gear = np.ascontiguousarray(rec.gear, np.int64)
    # the gear a neutral phase leads to (the synchroniser's target); last gear if none follows
    next_gear = gear.copy()
    upcoming = int(gear[-1]) if gear[-1] > 0 else 1
    for k in range(n - 1, -1, -1):
        if gear[k] > 0:
            upcoming = int(gear[k])
        next_gear[k] = upcoming
    neutral_elapsed = np.zeros(n)
    for k in range(1, n):
        neutral_elapsed[k] = neutral_elapsed[k - 1] + (t[k] - t[k - 1]) if gear[k] == 0 else 0.0

    params = rec.params()
    theta_a = rec.initial("theta_a_C")
    if theta_a is None:
        theta_a = float(rec.theta_a_C[0]) if rec.theta_a_C is not None else params.thermal.ambient_C
    theta_cm0 = rec.initial("theta_cm_C")
    if theta_cm0 is None:
        theta_cm0 = float(rec.theta_cm_C[0]) if rec.theta_cm_C is not None else None
    theta_cs0 = rec.initial("theta_cs_C")
    if theta_cs0 is None:
        theta_cs0 = float(rec.theta_cs_C[0]) if rec.theta_cs_C is not None else None
    if theta_cm0 is None:
        # nothing known: a clutch at rest sits at the steady state of eq. (1)-(3) with air
        theta_cm0 = float(theta_a)
    if theta_cs0 is None:
        # NaN: the replay starts the cushion at eq. (3)'s steady state for its (fitted)
        # initial facing temperature; with a 7 s time constant it has followed the facings
        # (ambient only when they are at ambient themselves)
        theta_cs0 = np.nan

    # windows every window_s, and a fresh one at every gear change: the instant of a gear
    # change is only known to a sample period, so its error must not run into the next gear
    slot = np.floor((t - t[0]) / window_s).astype(np.int64)
    window_start = np.zeros(n, np.bool_)
    window_start[0] = True
    window_start[1:] = (slot[1:] != slot[:-1]) | (gear[1:] != gear[:-1])
    window_id = np.cumsum(window_start) - 1
    free_start = np.zeros(n, np.bool_)
    free_start[0] = True

    channels = [
        Channel("omega_e_rad_s", R.O_WE, np.asarray(rec.omega_e_rad_s, float),
                noise_floor(rec.omega_e_rad_s)),
        Channel("omega_c_rad_s", R.O_WC, np.asarray(rec.omega_c_rad_s, float),
                noise_floor(rec.omega_c_rad_s)),
    ]
    if rec.x_to_mm is not None and rec.x_to_ref_mm is not None:
        channels.append(Channel("x_to_mm", R.O_X_MODEL, np.asarray(rec.x_to_mm, float),
                                noise_floor(rec.x_to_mm)))
    prepared = Prepared(
        rec=rec, pv=_base_pv(rec), t=t, te=np.ascontiguousarray(rec.T_e_Nm, float),
        x_meas=np.ascontiguousarray(_denoised_position(rec.x_to_mm) if rec.x_to_mm is not None
                                    else nan, float),
        x_ref=np.ascontiguousarray(rec.x_to_ref_mm if rec.x_to_ref_mm is not None else nan,
                                   float),
        gear=gear, next_gear=next_gear, neutral_elapsed=neutral_elapsed,
        theta_cm_in=np.ascontiguousarray(
            reconstruct_slow_channel(t, rec.theta_cm_C) if rec.theta_cm_C is not None else nan),
        theta_cs_in=np.ascontiguousarray(
            reconstruct_slow_channel(t, rec.theta_cs_C) if rec.theta_cs_C is not None else nan),
        theta_a=float(theta_a), theta_cm0=float(theta_cm0), theta_cs0=float(theta_cs0),
        we_init=_initial_values(t, rec.omega_e_rad_s, gear),
        wc_init=_initial_values(t, rec.omega_c_rad_s, gear),
        x_init=_smooth(np.asarray(rec.x_to_mm, float)) if rec.x_to_mm is not None else nan,
        window_start=window_start, free_start=free_start, window_id=window_id,
        channels=channels)
    logged = rec.theta_cm_C is not None
    if nuisance:
        prepared.nu_sigma = NU.prior_sigma(rec, params, logged)
        prepared.cv[R.CV_THETA_FUSION] = R.NO_FUSION
        if logged:
            prepared.theta_log = NU.TemperatureLog(t, rec.theta_cm_C)
    label_modes(prepared)
    return prepared


#: Stale command reads (:func:`stale_command_samples`): the neighbourhood (samples each
#: side) in which the command must change at (nearly) every sample, and that share
STALE_NEIGHBOURHOOD = 5
STALE_ACTIVE_SHARE = 0.9
#: ... and the most of a recording's changing samples that may be read as stale: a command
#: that holds every second sample (a controller slower than the logger) is not stale
STALE_MAX_SHARE = 0.35
#: A campaign's logger reads stale when its single repeats exceed the coincidences the
#: command's resolution gives by this many Poisson sigmas (:func:`stale_read_rate`)
STALE_MIN_Z = 5.0
#: Random-sign draws of the uncertain samples' errors whose replays give the input's variance
INPUT_UNCERTAINTY_DRAWS = 8


@dataclass
class CommandReads:
    """What a logged command's samples say about how it was read (:func:`stale_command_samples`)."""

    flagged: np.ndarray        # single repeats between two changes inside busy stretches
    size: np.ndarray           # each flagged sample's error size (mm)
    busy: np.ndarray           # samples where the command changes at (nearly) every sample
    coincidences: float        # expected repeats in the busy stretches from the resolution


def stale_command_samples(x: np.ndarray) -> CommandReads:
    """Samples of a logged command that repeat the previous sample between two changes,
    inside a stretch where the command otherwise changes at every sample (``busy``), and the
    size of each one's error (mm): the RMS of the nonzero sample-to-sample changes around it.

    A controller that updates its command every cycle, logged by a logger that samples
    asynchronously to it, is sometimes read just before the update: the sample holds the
    previous cycle's value and the next one jumps two cycles (CAN logging of a TCU signal;
    the logged instant is the logger's, not the controller's). The value it should have
    logged is lost; what the replay can know is how large the error is, which
    :func:`input_uncertainty` carries into the residuals' sigma. A repeat can also be a
    coincidence of the command's resolution (the smallest logged change): ``coincidences``
    is how many the busy stretches should have, from how often a change of one to three
    resolution steps occurs there (the density of changes near zero). A command that holds
    between steps, or a slower controller's staircase (more than STALE_MAX_SHARE of its
    changing samples would be flagged), has nothing flagged.
    """
    x = np.asarray(x, float)
    n = x.size
    none = CommandReads(np.zeros(n, bool), np.zeros(n), np.zeros(n, bool), 0.0)
    if n < 2 * STALE_NEIGHBOURHOOD + 3 or np.isnan(x).any():
        return none
    dx = np.diff(x)
    moved = dx != 0.0
    if not moved.any():
        return none
    cand = np.zeros(n, bool)
    cand[2:-1] = ~moved[1:-1] & moved[:-2] & moved[2:]
    # the command moves (or repeats once) at nearly every sample around it
    active_step = np.r_[False, moved] | cand
    w = 2 * STALE_NEIGHBOURHOOD + 1
    busy = np.convolve(active_step.astype(float), np.ones(w) / w, mode="same") \
        >= STALE_ACTIVE_SHARE
    flagged = cand & busy
    if not flagged.any() or flagged.sum() > STALE_MAX_SHARE * max(int(busy.sum()), 1):
        return CommandReads(np.zeros(n, bool), np.zeros(n), busy, 0.0)
    steps = np.r_[0.0, np.abs(dx)]
    resolution = float(steps[steps > 0.0].min())
    near_zero = int(((steps > 0.0) & (steps <= 3.0001 * resolution) & busy).sum())
    size = np.zeros(n)
    for k in np.flatnonzero(flagged):
        a, b = max(k - STALE_NEIGHBOURHOOD, 1), min(k + STALE_NEIGHBOURHOOD + 1, n)
        local = steps[a:b][steps[a:b] > 0.0]
        size[k] = float(np.sqrt(np.mean(local ** 2))) if local.size else 0.0
    # six lattice points (+-1..3 resolution steps) around the one a repeat falls on
    return CommandReads(flagged, size, busy, near_zero / 6.0)


def stale_read_rate(recs: list[Prepared]) -> dict | None:
    """The campaign's share of command reads that are a cycle stale (one logger), set as each
    recording's ``stale_rate``: the single repeats in the busy stretches beyond the
    coincidences the command's resolution gives, over the busy samples, when that excess is
    more than STALE_MIN_Z Poisson sigmas; else 0 and None (nothing to carry)."""
    reads = [stale_command_samples(d.x_ref) for d in recs]
    found = sum(int(r.flagged.sum()) for r in reads)
    expected = sum(r.coincidences for r in reads)
    busy = sum(int(r.busy.sum()) for r in reads)
    z = (found - expected) / np.sqrt(expected + 1.0)
    rate = (found - expected) / busy if busy and z > STALE_MIN_Z else 0.0
    for d, r in zip(recs, reads, strict=True):
        d.stale_rate = float(rate)
        d.stale_commands = int(r.flagged.sum()) if rate > 0.0 else 0
    if rate <= 0.0:
        return None
    return {"share": float(rate), "repeats": found, "coincidences_expected": float(expected),
            "busy_samples": busy, "z": float(z)}


def input_uncertainty(d: Prepared) -> None:
    """Each channel's per-sample sigma factor (``Channel.scale``) for a command logged by a
    logger that reads it stale (``d.stale_rate`` > 0, :func:`stale_read_rate`): where it
    changes at every sample, the repeats it logged (error: the command's own
    sample-to-sample change there); elsewhere each logged change may have happened a sample
    earlier, its read hidden by the hold before it (error: the change, with probability
    ``stale_rate``). The nominal replay is run with each such sample moved by its error in
    random directions (INPUT_UNCERTAINTY_DRAWS draws, a fixed seed), and the variance the
    moves give each channel, per-window means removed as in the residuals, is added to the
    sensor noise's. Errors in variables: where the replay's input is not known, a residual
    there is not evidence of a model error (a null campaign whose logger read 16 % of the
    commands a cycle stale left 1.2 noise sigmas of engine-speed structure while slipping
    without it; thresholds.py, twenty-fourth change)."""
    for ch in d.channels:
        ch.scale = None
    if d.stale_rate <= 0.0 or np.isnan(d.x_ref).any():
        return
    reads = stale_command_samples(d.x_ref)
    x_log = d.x_ref
    error = reads.size.copy()
    changes = np.flatnonzero(np.diff(x_log) != 0.0)
    hidden = changes[~reads.busy[changes + 1] & ~reads.flagged[changes]]
    error[hidden] = np.sqrt(d.stale_rate) * np.abs(x_log[hidden + 1] - x_log[hidden])
    moved_at = np.flatnonzero(error > 0.0)
    if not moved_at.size:
        return
    nominal = d.run(d.pv, d.cv, windowed=True)
    rng = np.random.default_rng(20261224)
    var = np.zeros((len(d.channels), d.n))
    try:
        for _ in range(INPUT_UNCERTAINTY_DRAWS):
            d.x_ref = x_log.copy()
            d.x_ref[moved_at] += error[moved_at] * rng.choice((-1.0, 1.0), moved_at.size)
            moved = d.run(d.pv, d.cv, windowed=True)
            for i, ch in enumerate(d.channels):
                use = ch.use if ch.use is not None else np.ones(d.n, bool)
                delta = (moved[:, ch.out_col] - nominal[:, ch.out_col]) / ch.sigma
                delta = delta - _window_means(delta, d.window_id, use)
                var[i] += delta ** 2 / INPUT_UNCERTAINTY_DRAWS
    finally:
        d.x_ref = x_log
    for i, ch in enumerate(d.channels):
        if var[i].max() > 0.0:
            ch.scale = np.sqrt(1.0 + var[i])


def label_modes(d: Prepared) -> None:
    """Label every sample open / slipping / locked / shifting (with the recording's current
    input alignment) and set which samples each channel contributes."""
    nominal = d.run(d.pv, d.cv, windowed=True)
    slip = _smooth(d.channels[0].measured - d.channels[1].measured, 2)
    sigma_slip = np.hypot(d.channels[0].sigma, d.channels[1].sigma)
    x_used = nominal[:, R.O_X_USED]
    if not np.isnan(d.theta_cs_in[0]):
        theta_cs = d.theta_cs_in
    elif not np.isnan(d.theta_cs0):
        theta_cs = np.full(d.n, d.theta_cs0)
    else:
        theta_cs = np.full(d.n, float(cushion_steady_state_C(d.theta_cm0, d.theta_a, d.pv)))
    force = clamp_force(x_used, theta_cs, d.pv)   # the physics functions take arrays too
    mode = np.full(d.n, SLIPPING, np.int64)
    mode[force <= 0.0] = OPEN
    mode[(np.abs(slip) < max(1.0, 4.0 * sigma_slip)) & (d.gear > 0) & (force > 0.0)] = LOCKED
    shifting = d.gear == 0
    changes = np.flatnonzero(np.diff(d.gear) != 0) + 1
    for k in changes:
        shifting |= (d.t >= d.t[k]) & (d.t < d.t[k] + SHIFT_MARGIN_S)
    mode[shifting] = SHIFTING
    d.mode = mode
    d.slip = slip
    # in neutral the primary shaft follows the synchroniser, whose timing the sampled gear
    # signal gives only to a period: omega_c is not judged while shifting; omega_e is (with
    # the clutch open it shows the engine alone) and so is the bearing position
    for ch in d.channels:
        ch.use = np.ones(d.n, bool)
        if ch.name == "omega_c_rad_s":
            ch.use = (mode != SHIFTING) & (np.abs(ch.measured) >= MIN_SENSOR_SPEED_RAD_S)
    input_uncertainty(d)


def effective_samples(r: np.ndarray) -> float:
    """n (1 - rho) / (1 + rho) of a residual series with lag-1 autocorrelation rho >= 0."""
    r = np.asarray(r, float)
    if r.size < 3:
        return float(r.size)
    r = r - r.mean()
    denom = float(np.dot(r, r))
    if denom <= 0.0:
        return float(r.size)
    rho = float(np.dot(r[1:], r[:-1]) / denom)
    rho = min(max(rho, 0.0), 0.99)
    return r.size * (1.0 - rho) / (1.0 + rho)


