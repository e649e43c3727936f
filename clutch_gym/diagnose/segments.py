"""Excitation, short recordings, and long recordings cut to their excited segments.

**Excitation.** Each recording is cut into the replay's windows (``data.WINDOW_S``); a window
is *excited* when the measured signals show the driveline doing something the physics
modules act on: a gear change, clutch slip with the clutch closed past the kiss point, a
speed moving by more than :data:`SPAN_SIGMAS` noise sigmas (and :data:`MIN_SPEED_SPAN_RAD_S`),
the bearing moving (:data:`MIN_POSITION_SPAN_MM`) or the engine torque changing
(:data:`MIN_TORQUE_SPAN_NM`). Measured signals only: no replay is needed. A campaign with no
excited window at all (constant speeds, no slip) cannot tell any module from the nominal
model; the diagnosis says so (verdict ``insufficient_excitation``) instead of fitting noise
floors of quantised constants.

**Short recordings.** A recording with fewer samples than one window (and than
:data:`MIN_SAMPLES`) has no window to restart and no noise floor to measure; it is skipped
with a message naming it.

**Long recordings.** A test-day log (10^6 rows, ~3 h at 100 Hz) is mostly idling and steady
driving, whose windows carry nothing the candidate modules change. A recording with more
than :data:`LONG_RECORDING_SAMPLES` samples is cut into *events*: runs of excited windows,
padded by :data:`PAD_WINDOWS` calm windows each side, merged across gaps of up to
:data:`MERGE_GAP_WINDOWS`, split at time gaps (logger pauses) and at
:data:`MAX_EVENT_SAMPLES`. Each event becomes a recording of its own (``NAME#007``), starting
from the log's temperatures there (or, without a temperature log, from the nominal replay's
facing temperature at that instant). When the events of all long recordings hold more than
:data:`LONG_SAMPLE_BUDGET` samples, a subset is kept, spread evenly over each kind of event
(launch, shift, drive) in order of facing temperature, so it spans the campaign's conditions;
``diagnosis.json`` lists what was used. Replay, fit and memory then scale with the budget, not
with the file. Recordings up to the threshold are diagnosed whole, exactly as before.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from clutch_gym.physics.cushion import clamp_force
from clutch_gym.physics.thermal import cushion_steady_state_C
from clutch_gym.recordings import Recording

from .data import MIN_SENSOR_SPEED_RAD_S, noise_floor

#: fewest samples a recording needs (the noise floor's second differences, the 9-sample
#: position filter and two structure-test segments)
MIN_SAMPLES = 20
#: speed span within a window that counts as motion, in noise sigmas (the span of 50 white
#: samples is ~4.5 sigma; 8 is beyond chance) and at least this many rad/s
SPAN_SIGMAS = 8.0
MIN_SPEED_SPAN_RAD_S = 1.0
#: bearing travel within a window that counts as actuation, mm (sensor noise ~0.01 mm)
MIN_POSITION_SPAN_MM = 0.1
#: engine-torque change within a window that counts as a torque input, N m (ECU steps 0.5-1)
MIN_TORQUE_SPAN_NM = 5.0
#: slip that counts (with the clutch closed past the kiss point): at least this, rad/s, and
#: 4 sigma of the slip noise, for at least SLIP_SAMPLES samples of the window
MIN_SLIP_RAD_S = 1.0
SLIP_SAMPLES = 3
#: recordings longer than this (samples) are cut to their excited events (1 min at 100 Hz;
#: a manoeuvre recording is 5-30 s)
LONG_RECORDING_SAMPLES = 6000
#: calm windows kept before and after an event (the restart's context), and the calm gap
#: across which two events are one
PAD_WINDOWS = 1
MERGE_GAP_WINDOWS = 2
#: longest event, samples (30 s at 100 Hz; continuous driving is cut into such pieces)
MAX_EVENT_SAMPLES = 3000
#: a time step this many times the median is a logger pause: events do not span it
GAP_FACTOR = 10.0
#: samples of long recordings' events the diagnosis keeps (twice a normal 10-recording
#: campaign: the statistics' n_eff grows, the runtime stays in minutes)
LONG_SAMPLE_BUDGET = 16_000


def window_slots(t: np.ndarray, window_s: float, gear: np.ndarray | None = None) -> np.ndarray:
    """Window index of every sample: a new window every ``window_s`` and at each gear change
    (the replay's windows, ``data.prepare``)."""
    slot = np.floor((t - t[0]) / window_s).astype(np.int64)
    start = np.zeros(t.size, bool)
    start[0] = True
    start[1:] = slot[1:] != slot[:-1]
    if gear is not None:
        start[1:] |= gear[1:] != gear[:-1]
    return np.cumsum(start) - 1


def _span(y: np.ndarray, wid: np.ndarray, n_w: int) -> np.ndarray:
    hi = np.full(n_w, -np.inf)
    lo = np.full(n_w, np.inf)
    np.maximum.at(hi, wid, y)
    np.minimum.at(lo, wid, y)
    return hi - lo


def _cushion_temperature(rec: Recording, theta_a: float, pv: np.ndarray) -> np.ndarray | float:
    """The cushion temperature for the kiss point: its log, else the initial value, else the
    steady state of the initial facing temperature (a detector needs no better)."""
    if rec.theta_cs_C is not None:
        return np.asarray(rec.theta_cs_C, float)
    cs0 = rec.initial("theta_cs_C")
    if cs0 is not None:
        return cs0
    cm = (float(rec.theta_cm_C[0]) if rec.theta_cm_C is not None
          else rec.initial("theta_cm_C", theta_a))
    return float(cushion_steady_state_C(cm, theta_a, pv))


def excited_windows(rec: Recording, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(window index per sample, excited flag per window) from the measured signals."""
    from clutch_gym.params import pack

    t = np.asarray(rec.t_s, float)
    gear = np.asarray(rec.gear, np.int64)
    wid = window_slots(t, window_s, gear)
    n_w = int(wid[-1]) + 1
    excited = np.zeros(n_w, bool)
    excited[wid[1:][gear[1:] != gear[:-1]]] = True
    we = np.asarray(rec.omega_e_rad_s, float)
    wc = np.asarray(rec.omega_c_rad_s, float)
    sig = {}
    for name, y in (("e", we), ("c", wc)):
        s = noise_floor(y)
        sig[name] = s if np.isfinite(s) else 0.0
        excited |= _span(y, wid, n_w) > max(SPAN_SIGMAS * sig[name], MIN_SPEED_SPAN_RAD_S)
    x = rec.x_to_mm if rec.x_to_mm is not None else rec.x_to_ref_mm
    x = np.asarray(x, float)
    excited |= _span(x, wid, n_w) > MIN_POSITION_SPAN_MM
    excited |= _span(np.asarray(rec.T_e_Nm, float), wid, n_w) > MIN_TORQUE_SPAN_NM
    pv = pack(rec.params())
    theta_a = rec.initial("theta_a_C")
    if theta_a is None:
        theta_a = (float(rec.theta_a_C[0]) if rec.theta_a_C is not None
                   else rec.params().thermal.ambient_C)
    closed = clamp_force(x, _cushion_temperature(rec, theta_a, pv), pv) > 0.0
    slipping = (closed & (gear > 0)
                & (np.abs(we - wc) > max(MIN_SLIP_RAD_S, 4.0 * math.hypot(sig["e"], sig["c"]))))
    excited |= np.bincount(wid, weights=slipping.astype(float), minlength=n_w) >= SLIP_SAMPLES
    return wid, excited


def too_short(rec: Recording, window_s: float) -> str:
    """Why ``rec`` is too short for the diagnosis ('' when it is not)."""
    dt = float(np.median(np.diff(rec.t_s)))
    need = max(MIN_SAMPLES, int(math.ceil(window_s / dt)) if dt > 0 else MIN_SAMPLES)
    if rec.n < need:
        return (f"{rec.name}: {rec.n} samples, fewer than the {need} one {window_s:g} s replay "
                f"window needs at its {dt:g} s sample step")
    return ""


@dataclasses.dataclass
class Event:
    rec: Recording
    start: int           # first sample (inclusive) in the long recording
    stop: int            # last sample + 1
    kind: str            # launch, shift, drive
    theta_cm: float      # facing temperature at the start (log or nominal replay), C, or NaN

    @property
    def n(self) -> int:
        return self.stop - self.start


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of every run of True."""
    d = np.diff(np.r_[0, flags.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def events(rec: Recording, window_s: float) -> list[Event]:
    """The excited events of a long recording (module docstring), in time order."""
    wid, excited = excited_windows(rec, window_s)
    n_w = excited.size
    keep = excited.copy()
    # close calm gaps of up to MERGE_GAP_WINDOWS between excited windows, then pad
    for a, b in _runs(~excited):
        if a > 0 and b < n_w and b - a <= MERGE_GAP_WINDOWS:
            keep[a:b] = True
    padded = keep.copy()
    for k in range(1, PAD_WINDOWS + 1):
        padded[k:] |= keep[:-k]
        padded[:-k] |= keep[k:]
    sample_keep = padded[wid]
    t = np.asarray(rec.t_s, float)
    dt = np.diff(t)
    pause = np.zeros(rec.n, bool)
    pause[1:] = dt > GAP_FACTOR * float(np.median(dt))
    out = []
    gear = np.asarray(rec.gear)
    wc = np.asarray(rec.omega_c_rad_s, float)
    for a, b in _runs(sample_keep):
        cuts = [a, *[int(i) for i in np.flatnonzero(pause[a + 1:b]) + a + 1], b]
        for s0, s1 in zip(cuts[:-1], cuts[1:], strict=True):
            # pieces of at most MAX_EVENT_SAMPLES, cut at window starts
            while s1 - s0 > 0:
                e = s1
                if s1 - s0 > MAX_EVENT_SAMPLES:
                    starts = np.flatnonzero(np.diff(wid[s0:s0 + MAX_EVENT_SAMPLES + 1])) + s0 + 1
                    e = int(starts[-1]) if starts.size else s0 + MAX_EVENT_SAMPLES
                if e - s0 >= MIN_SAMPLES:
                    g = gear[s0:e]
                    shifts = np.flatnonzero(np.diff(g) != 0)
                    if shifts.size and np.unique(g[g > 0]).size > 1:
                        kind = "shift"
                    elif wc[s0] < MIN_SENSOR_SPEED_RAD_S <= wc[s0:e].max():
                        kind = "launch"
                    else:
                        kind = "drive"
                    theta = (float(rec.theta_cm_C[s0]) if rec.theta_cm_C is not None
                             else float("nan"))
                    out.append(Event(rec, int(s0), int(e), kind, theta))
                s0 = e
    return out


def select(evts: list[Event], budget: int = LONG_SAMPLE_BUDGET) -> list[Event]:
    """At most ``budget`` samples of events, spread evenly over each kind in order of facing
    temperature (then time); all of them when they fit."""
    total = sum(e.n for e in evts)
    if total <= budget:
        return list(evts)
    frac = budget / total
    groups: dict[str, list[Event]] = {}
    for e in evts:
        groups.setdefault(e.kind, []).append(e)
    chosen: dict[str, list[Event]] = {}
    for kind, group in groups.items():
        order = sorted(group, key=lambda e: (np.nan_to_num(e.theta_cm, nan=0.0), e.start))
        m = max(1, int(len(order) * frac))
        idx = np.unique(np.round(np.linspace(0, len(order) - 1, m)).astype(int))
        chosen[kind] = [order[i] for i in idx]

    def size() -> int:
        return sum(e.n for g in chosen.values() for e in g)

    while size() > budget:
        # drop from the largest group, from its middle (its ends span the temperatures)
        kind = max(chosen, key=lambda k: sum(e.n for e in chosen[k]))
        if len(chosen[kind]) <= 1:
            break
        chosen[kind].pop(len(chosen[kind]) // 2)
    picked = [e for g in chosen.values() for e in g]
    return sorted(picked, key=lambda e: (e.rec.name, e.start))


def event_recording(ev: Event, index: int, theta_cm0: float | None) -> Recording:
    """The event as a recording of its own: the columns sliced (copied, so the long arrays
    can go), the sidecar's initial temperatures replaced by the event's own."""
    rec, a, b = ev.rec, ev.start, ev.stop
    cols = {c: (np.array(v[a:b]) if v is not None else None) for c, v in rec.columns().items()}
    side = {k: (dict(v) if isinstance(v, dict) else v) for k, v in rec.sidecar.items()}
    initial = side.get("initial", {})
    if a > 0:
        # the sidecar's temperatures hold at t_s[0] of the whole log only
        initial.pop("theta_cm_C", None)
        initial.pop("theta_cs_C", None)
        if theta_cm0 is not None and rec.theta_cm_C is None:
            initial["theta_cm_C"] = float(theta_cm0)
    if initial:
        side["initial"] = initial
    else:
        side.pop("initial", None)
    side["manoeuvre"] = f"{side.get('manoeuvre', 'drive')}:{ev.kind}"
    out = Recording(name=f"{rec.name}#{index:03d}", path=rec.path, sidecar=side,
                    params_path=rec.params_path, **{c: cols.get(c) for c in
                                                    ("t_s", "omega_e_rad_s", "omega_c_rad_s",
                                                     "T_e_Nm", "gear", "x_to_mm", "x_to_ref_mm",
                                                     "theta_cm_C", "theta_cs_C", "theta_a_C",
                                                     "T_fc_ref_Nm", "T_e_req_Nm")})
    out._params_cache = rec._params_cache
    return out


def nominal_facing_temperature(rec: Recording, at: list[int]) -> list[float]:
    """The nominal (windowed) replay's facing temperature at the samples ``at`` of a recording
    that logs none: the heat of every manoeuvre, the cooling in between."""
    from . import replay as R
    from .data import prepare

    d = prepare(rec, nuisance=False)
    out = d.run(d.pv, d.cv)
    return [float(out[i, R.O_THETA_CM]) for i in at]


def cut_long(recordings: list[Recording], window_s: float,
             budget: int = LONG_SAMPLE_BUDGET, progress: bool = False
             ) -> tuple[list[Recording], dict]:
    """Replace every long recording by its selected events (module docstring); returns the
    recordings to diagnose and what was done, per long recording."""
    from tqdm import tqdm

    long = [r for r in recordings if r.n > LONG_RECORDING_SAMPLES]
    if not long:
        return recordings, {}
    found = {}
    for r in tqdm(long, desc="diagnose: finding excited events", unit="recording",
                  disable=not progress, leave=False):
        found[r.name] = events(r, window_s)
    picked = select([e for r in long for e in found[r.name]], budget)
    info, made = {}, {}
    for r in long:
        mine = [e for e in picked if e.rec is r]
        index = {id(e): i for i, e in enumerate(found[r.name])}
        temps = [None] * len(mine)
        if r.theta_cm_C is None and any(e.start > 0 for e in mine):
            temps = nominal_facing_temperature(r, [e.start for e in mine])
        made[r.name] = [event_recording(e, index[id(e)], th)
                        for e, th in zip(mine, temps, strict=True)]
        info[r.name] = {
            "samples": r.n, "events": len(found[r.name]),
            "event_samples": int(sum(e.n for e in found[r.name])),
            "used": [{"name": m.name, "kind": e.kind, "rows": [e.start + 1, e.stop],
                      "t_s": [float(r.t_s[e.start]), float(r.t_s[e.stop - 1])]}
                     for m, e in zip(made[r.name], mine, strict=True)],
            "used_samples": int(sum(e.n for e in mine)),
            "rule": (f"longer than {LONG_RECORDING_SAMPLES} samples: cut to its excited events "
                     f"({window_s:g} s windows with a gear change, slip, motion, actuation or a "
                     f"torque change, +-{PAD_WINDOWS} window); at most {budget} samples of such "
                     "events over all long recordings, spread over each kind in order of "
                     "facing temperature"),
        }
    out = []
    for r in recordings:
        out.extend(made.get(r.name, [r]) if r.n > LONG_RECORDING_SAMPLES else [r])
    return out, info
