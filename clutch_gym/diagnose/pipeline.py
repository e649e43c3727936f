"""The diagnosis end to end: read, replay, locate, name, fit and select, show.

``diagnose(recordings_dir, out_dir)`` writes

* ``diagnosis.json``: ``verdict``, ``located``, ``ranked``, ``accepted``, ``groups``,
  ``unexplained``, ``nrmse`` and the statistics behind them (``proposed``: generic corrections
  fitted for strong out-of-library candidates, ``library.PROPOSED``, reported only;
  ``engine_response``: the engine's delay and lags identified from a logged torque request,
  :mod:`clutch_gym.diagnose.engine_response`, not part of the verdict). Verdicts:

  ==========================  ==============================================================
  ``no_significant_mismatch``  the nominal simulator explains the recordings to the noise (or
                               what remains is below practical significance)
  ``explained``                accepted modules explain the mismatch
  ``unexplained``              structure remains that no module explains
  ``insufficient_excitation``  the recordings cannot tell: no window has a gear change, slip
                               with the clutch closed, motion, actuation or a torque change
                               (constant signals); nothing is fitted (``segments.py``)
  ==========================  ==============================================================

* ``report.md`` with its figures (residuals over time with the modes shaded, before/after,
  the mismatch map);
* ``fitted_params.toml``: the vehicle's parameter file with the accepted modules folded in,
  loadable by the environments (``gymnasium.make(..., params="fitted_params.toml")``).

Recordings are split by manoeuvre into training and held-out sets (of each kind, in order of
the hottest facing temperature, the middle one of every three is held out, so that the
held-out runs span the campaign's temperatures); modules are fitted on the training set
only. Recordings shorter than
one replay window are skipped (named in ``warnings``); recordings longer than
``segments.LONG_RECORDING_SAMPLES`` are cut to their excited events, within a sample budget
(``segments.py``; listed under ``recordings.long``).

The results go to a temporary folder beside ``out_dir`` that replaces it as a whole
(``output.py``): a kill leaves the previous complete set or the new one, never a mix; every
file names the run's ``run_id``. ``out_dir`` must be a new, empty or earlier diagnosis folder.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from clutch_gym.params import ParameterError
from clutch_gym.recordings import RecordingError, list_folder, read_recording

from . import engine_response as ER
from . import fit as F
from . import locate
from . import nuisance as NU
from . import practical as PR
from . import replay as R
from . import signature as SG
from . import thresholds as T
from .characterise import characterise
from .data import MODES, WINDOW_S, Prepared, label_modes, prepare, stale_read_rate
from .library import MODULES, Module, fitted_params
from .output import OutputFolder
from .segments import LONG_SAMPLE_BUDGET, cut_long, excited_windows, too_short

#: Experiments that separate families the data cannot tell apart (mismatch_tool.md §7)
SEPARATING_EXPERIMENTS = {
    frozenset({"friction_fade", "kiss_point_drift"}):
        "launch at one facing temperature with the cushion spring at different temperatures "
        "(e.g. right after a hot launch and after a cool-down), or sweep the clamp load at a "
        "fixed temperature: fade scales the torque, a kiss-point shift moves its onset",
    frozenset({"friction_fade", "cushion_stiffness"}):
        "hold the facing hot while the cushion spring is cold (short repeated slips) and the "
        "reverse (long cool-down): fade follows the facing, stiffness the cushion",
    frozenset({"kiss_point_drift", "cushion_stiffness"}):
        "slow bearing ramps through the kiss point at two cushion temperatures: an offset "
        "moves the torque onset, a stiffness change the slope above it",
    frozenset({"road_load_error"}):
        "coast-down and acceleration runs in both directions of the same road: grade changes "
        "sign with direction, mass does not",
    frozenset({"engine_torque_error", "friction_fade"}):
        "free-revving the engine with the clutch open: only an engine-torque error shows",
    frozenset({"engine_torque_error", "friction_level"}):
        "free-revving the engine with the clutch open: only an engine-torque error shows",
    frozenset({"friction_fade", "friction_level"}):
        "launches at clearly different facing temperatures: only fade depends on temperature",
    frozenset({"sensor_error", "road_load_error"}):
        "a reference speed (GPS or wheel speeds) beside the clutch-speed sensor",
}


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _read(recordings_dir, params_root, progress: bool):
    """The folder's recordings (a progress bar over files and, for long CSVs, rows)."""
    from tqdm import tqdm

    paths, others = list_folder(recordings_dir)
    recordings = []
    rows = tqdm(desc="diagnose: reading recordings", unit="rows", disable=not progress,
                leave=False)
    for p in tqdm(paths, desc="diagnose: recordings", unit="file", disable=not progress,
                  leave=False):
        recordings.append(read_recording(p, params_root, progress=rows.update))
    rows.close()
    return recordings, others


def _usable(recordings) -> tuple[list, list[str]]:
    """Recordings long enough for one replay window, and a message for each skipped one."""
    keep, skipped = [], []
    for r in recordings:
        why = too_short(r, WINDOW_S)
        (skipped if why else keep).append(why or r)
    if not keep:
        raise RecordingError("no recording is long enough to diagnose: " + "; ".join(skipped))
    return keep, skipped


def _hottest_facing_C(d: Prepared) -> float:
    """The highest facing temperature a recording logs (its stated start without a log)."""
    logged = d.theta_cm_in[np.isfinite(d.theta_cm_in)] if d.theta_cm_in.size else d.theta_cm_in
    return float(logged.max()) if logged.size else float(d.theta_cm0)


def split(recs: list[Prepared]) -> tuple[list[Prepared], list[Prepared], str]:
    """Training and held-out recordings: of each manoeuvre kind, in order of the hottest
    facing temperature each reaches, the middle one of every three is held out.

    Most of the clutch's physics depends on the facing temperature (fade, kiss point,
    cushion), so the held-out set must span the campaign's temperatures: a held-out set of
    only cold runs cannot confirm (or refute) a module that acts when hot, and one split by
    file name can be just that when runs are named in the order they were driven."""
    if len(recs) < 3:
        return recs, recs, "in-sample: fewer than 3 recordings, nothing could be held out"
    by_kind: dict[str, list[Prepared]] = {}
    for d in recs:
        by_kind.setdefault(d.manoeuvre, []).append(d)
    train, held = [], []
    for group in by_kind.values():
        ordered = sorted(group, key=lambda d: (_hottest_facing_C(d), d.name))
        for i, d in enumerate(ordered):
            (held if i % 3 == 1 and len(ordered) >= 3 else train).append(d)
    if not held:
        held = [train.pop()]
    return train, held, ("of each manoeuvre kind, in order of the hottest facing "
                         "temperature, the middle recording of every three")


#: Input re-alignments tried, in samples: CAN channels arrive with a sample or two of
#: relative delay (mismatch_tool.md §2: time stamps not aligned across channels)
ALIGNMENT_SAMPLES = (-2, -1, 0, 1, 2)


def _windows_without_slip(d: Prepared) -> np.ndarray:
    """Samples of windows that lie (>= 80 %) open, locked or shifting: there the clutch's
    friction physics, where most candidate effects live, cannot pull the alignment."""
    from .data import SLIPPING

    calm = d.mode != SLIPPING
    share = np.bincount(d.window_id, weights=calm.astype(float)) / np.bincount(d.window_id)
    return share[d.window_id] >= 0.8


def _align_one(recs: list[Prepared], slot: int, period: float, masks) -> int:
    """The whole-sample shift of one logged input (``slot``: the engine torque's or the
    command's delay) that gives the nominal replay the smallest first-difference SSE; set in
    every recording's ``cv`` and returned (> 0: the value logged that many samples later is
    used now, the log is late)."""
    command = slot == R.CV_ACT_DEAD_TIME
    tried = {}
    for shift in ALIGNMENT_SAMPLES if command else [k for k in ALIGNMENT_SAMPLES if k >= 0]:
        for d in recs:
            d.cv[slot] = -shift * period
        _, res = F.run_model(recs, [])
        # first differences of the residual: a timing error shows as spikes at every
        # torque or command change, while gain, offset and slow model errors are smooth
        # and nearly vanish, so they cannot pull the alignment
        if command:    # the actuator alone: its own channel, everywhere
            tried[shift] = sum(float((np.diff(r[2]) ** 2).sum()) for r in res
                               if r.shape[0] > 2)
        else:
            tried[shift] = sum(float((np.diff(r, axis=1)[:, m[1:] & m[:-1]] ** 2).sum())
                               for r, m in zip(res, masks, strict=True))
    best = min(tried, key=lambda k: (tried[k], abs(k)))
    for d in recs:
        d.cv[slot] = -best * period
    return best


def _alignment_entry(label: str, best: int, period: float) -> dict:
    return {"delay_s": float(-best * period), "samples": int(-best),
            "meaning": (f"{label} is used {abs(best)} sample(s) "
                        f"{'earlier' if best > 0 else 'later'} than logged (the log is "
                        f"{'late' if best > 0 else 'early'} against the speeds)")
            if best else "used as logged"}


def align_inputs(recs: list[Prepared]) -> dict:
    """Align the engine torque (and the bearing command) to the speeds by whole samples.

    A logged ECU torque or command is often a sample or two late against the speed sensors
    (a transport and logging delay, not physics). The whole-sample delay in
    ALIGNMENT_SAMPLES that gives the nominal model the smallest residual becomes each
    recording's base correction (``Prepared.cv``) and is reported; a delay beyond it is left
    for the engine_torque_error and actuator_dynamics modules to find. The torque is aligned
    on the windows without slip, the command on the bearing position. Whole samples only:
    a sub-sample alignment fitted on a model that may be wrong elsewhere soaks up that
    error (tried: a fade mismatch pulled it by half a sample).

    The speed sensors' reading (the value at the sample instant, or the mean over the period
    before it, as a tooth-timing sensor gives) is chosen together with the torque's delay:
    each reading with its own best torque alignment, the smaller SSE decides. Chosen first,
    with the torque as logged, a late torque log makes the model's speeds lead the readings,
    which the reading without its averaging lag partly hides: the instant reading won and
    the torque was then aligned a sample short (tried: proving-ground nulls whose log was two
    samples late, the 8-10 ms left over taken by an engine delay, a linkage lag or a dead
    time; thresholds.py, tenth change).

    The torque is only ever moved earlier (a log that arrives late): a crank torque that
    acts *after* the ECU's estimate of it is engine physics (manifold filling, combustion
    delay), which the engine_torque_error modules must find and name, not the alignment
    hide (tried: a 20 ms engine lag was aligned away as one sample, and the campaign said
    no_significant_mismatch). On both suites and their null batteries no campaign without
    an engine effect was ever aligned that way. A bearing that follows its command late is
    kept in the alignment and folded into the actuator's dead time
    (:func:`_command_delay_to_params`).
    """
    period = float(np.median(np.concatenate([np.diff(d.t) for d in recs])))
    masks = [_windows_without_slip(d) for d in recs]
    if sum(int(m.sum()) for m in masks) < 200:
        masks = [np.ones(d.n, bool) for d in recs]
    # the whole campaign shares one sensor chain and one logger
    sse, shifts = {}, {}
    for w in (0.0, 1.0):
        for d in recs:
            d.cv[R.CV_SPEED_AVERAGE] = w
        shifts[w] = _align_one(recs, R.CV_ENGINE_DELAY, period, masks)
        _, res = F.run_model(recs, [])
        sse[w] = sum(float((r ** 2).sum()) for r in res)
    best_w = min(sse, key=lambda w: (sse[w], w))
    for d in recs:
        d.cv[R.CV_SPEED_AVERAGE] = best_w
        d.cv[R.CV_ENGINE_DELAY] = -shifts[best_w] * period
    sensors = {
        "reading": "mean over the sample period" if best_w else "at the sample instant",
        "sse_instant": sse[0.0], "sse_period_mean": sse[1.0]}
    result = {"speed_sensors": sensors, "T_e_Nm": _alignment_entry("T_e_Nm", shifts[best_w],
                                                                    period)}
    if any(not np.isnan(d.x_ref[0]) and not np.isnan(d.x_meas[0]) for d in recs):
        shift = _align_one(recs, R.CV_ACT_DEAD_TIME, period, masks)
        result["x_to_ref_mm"] = _alignment_entry("x_to_ref_mm", shift, period)
    # the facing-temperature log's lag and noise (one TCU for the campaign), on the nominal
    # replay with the inputs aligned
    outs, _ = F.run_model(recs, [])
    logs = NU.calibrate_logs(recs, outs)
    if logs is not None:
        result["theta_cm_C"] = logs
    stale = stale_read_rate(recs)
    for d in recs:
        label_modes(d)
    if stale:
        result["x_to_ref_mm_stale"] = {
            **stale, "samples": {d.name: d.stale_commands for d in recs},
            "meaning": (f"{100 * stale['share']:.0f} % of the command reads are a cycle "
                        f"stale ({stale['repeats']} single repeats between two changes where "
                        f"it changes every cycle, {stale['coincidences_expected']:.0f} "
                        f"expected from its resolution): the logger reads it before the "
                        f"controller's update; the error of those reads and the timing of "
                        f"its other changes are carried into the residuals' sigma "
                        f"(data.input_uncertainty)")}
    return result


def _applicable(module: Module, recs: list[Prepared]) -> str:
    if module.needs == "x_to_ref" and not any(not np.isnan(d.x_ref[0]) for d in recs):
        return "needs the bearing command x_to_ref_mm, which no recording has"
    if module.needs == "x_to" and not any(not np.isnan(d.x_meas[0]) for d in recs):
        return "needs the logged bearing position x_to_mm, which no recording has"
    return ""


def _signature_match(module: Module, recs, before: F.Evaluation, after: F.Evaluation) -> float:
    """Share of the SSE reduction that falls in the modes the module declares."""
    inside = total = 0.0
    for d, r0, r1 in zip(recs, before.residuals, after.residuals, strict=True):
        gain = (r0 ** 2 - r1 ** 2).sum(axis=0)
        mask = np.isin(d.mode, [MODES.index(m) for m in module.acts_in])
        inside += float(gain[mask].sum())
        total += float(gain.sum())
    return inside / total if total > 0 else 0.0


def _own_mode_sse(module: Module, recs, evaluation: F.Evaluation) -> np.ndarray:
    """(R,) per recording: the SSE of the samples in the modes the module acts in (every
    mode: the whole objective, nuisance terms included)."""
    if len(module.acts_in) == len(MODES):
        return evaluation.cost.copy()
    modes = [MODES.index(m) for m in module.acts_in]
    return np.array([float((r ** 2).sum(axis=0)[np.isin(d.mode, modes)].sum())
                     for d, r in zip(recs, evaluation.residuals, strict=True)])


def _sse_by_mode(recs, before: F.Evaluation, after: F.Evaluation) -> dict:
    """SSE before/after per mode, over the windows that lie (>= 80 %) in one mode.

    Windows restart from the measurements, so a window's residual depends on that window
    only; mixed windows would carry one mode's correction into another's samples.
    """
    out = {}
    for d, r0, r1 in zip(recs, before.residuals, after.residuals, strict=True):
        e0 = (r0 ** 2).sum(axis=0)
        e1 = (r1 ** 2).sum(axis=0)
        for w in range(int(d.window_id.max()) + 1):
            sel = d.window_id == w
            counts = np.bincount(d.mode[sel], minlength=len(MODES))
            m = int(np.argmax(counts))
            if counts[m] < 0.8 * sel.sum():
                continue
            v = out.setdefault(MODES[m], {"before": 0.0, "after": 0.0, "n": 0})
            v["before"] += float(e0[sel].sum())
            v["after"] += float(e1[sel].sum())
            v["n"] += int(sel.sum()) * r0.shape[0]
    return out


def _worse_modes(module: Module, recs, before: F.Evaluation, after: F.Evaluation) -> list[str]:
    """Modes whose fit a module makes worse beyond chance.

    A physics module changes the modes it acts in and leaves the others alone, so one that
    buys its gain with a loss in a mode outside its signature is compensating for something
    else. A module acting in every mode (an engine-torque error, a sensor gain) must not
    make any mode worse: such an error shows everywhere alike (e.g. an open-clutch drag is
    not an engine-torque offset, because the offset would spoil slip and lock). Inside its
    own modes a module may trade (its form is only an approximation there).
    """
    checked = MODES if len(module.acts_in) == len(MODES) else [
        m for m in MODES if m not in module.acts_in]
    worse = []
    by_mode = _sse_by_mode(recs, before, after)
    # a loss that is a small part of what the module gains elsewhere is an approximate form,
    # not a gain bought with a loss (a first-order engine lag that fits the driving to 90 %
    # may leave the few open-clutch revs a little worse)
    gain = sum(v["before"] - v["after"] for v in by_mode.values())
    for name, v in by_mode.items():
        if name not in checked:
            continue
        rise = v["after"] - v["before"]
        if (rise > T.MODE_WORSENING_FRACTION * v["before"] and rise > 3.0 * np.sqrt(2.0 * v["n"])
                and rise > T.MODE_WORSENING_FRACTION * gain):
            worse.append(f"{name} (SSE +{100 * rise / max(v['before'], 1e-12):.0f} %)")
    return worse


#: Modes in which each named out-of-library kind of ``characterise`` acts
OUT_OF_LIBRARY_MODES = {
    "clutch_order_ripple": ("slipping",), "engine_order_ripple": ("slipping", "locked"),
    "judder_band": ("slipping",), "torque_reversal_lash": ("locked", "slipping"),
    "engine_speed_torque_droop": ("locked",), "open_clutch_drag": ("open",),
}


#: In-library modules whose physics an out-of-library kind extends: lash is a dead zone in the
#: drive-shaft torque, so a drive shaft that passed its own signature is that physics with an
#: approximate form (what remains at reversals is reported beside it), not a stand-in; a
#: ringing at a fixed frequency while slipping is the driveline's torsional mode, the drive
#: shaft's own physics, so its gain there is its signature (thresholds.py, twenty-ninth change)
OUT_OF_LIBRARY_RELATIVES = {"torque_reversal_lash": ("drive_shaft",),
                            "judder_band": ("drive_shaft",)}


def _final_model(recs, minor, accepted, e0_all):
    """The model the diagnosis ends with (minor findings and accepted modules) on every
    recording: (taken, accepted-only, evaluation, structure test, mismatch map, size)."""
    taken = [(a["fit"].module, a["fit"].values) for a in minor + accepted]
    final = [(a["fit"].module, a["fit"].values) for a in accepted]
    evaluation = F.evaluate(recs, taken, start=e0_all.nuisance)
    structure = F.structure_test(recs, evaluation)
    mmap = locate.mismatch_map(recs, evaluation.outputs, evaluation.residuals)
    return taken, final, evaluation, structure, mmap, PR.size(recs, evaluation, structure)


def _refit(recs, taken, *starts: F.Evaluation) -> F.Evaluation:
    """``taken`` on ``recs`` with the nuisances fitted from each start's; the lowest cost."""
    fits = [F.evaluate(recs, taken, start=e.nuisance) for e in starts]
    return min(fits, key=_cost)


def _cost(e: F.Evaluation) -> float:
    """The fit's objective: data SSE plus the nuisance terms where there are nuisances."""
    return e.total if e.prior is not None else float(e.sse.sum())


def _command_delay_to_params(params, notes: list, alignment: dict, accepted: list):
    """Fold a late response of the bearing to its logged command into the actuator's dead
    time.

    The input alignment (:func:`align_inputs`) takes whole samples of delay between the
    logged bearing command and the logged position out before any module is fitted. A
    command logged *late* against the position is a logging artefact; a position that
    follows the logged command *late* is a delay the TCU's commands meet on their way to the
    clamp (bus transport, actuator dead time), which a controller designed on the simulator
    must see: it goes into ``actuator.dead_time_s`` (used at fidelity='vehicle'), added to
    the dead time an accepted actuator module found on top of the alignment.
    """
    delay = alignment.get("x_to_ref_mm", {}).get("delay_s", 0.0)
    if delay <= 0.0:
        return params, notes
    module = [a for a in accepted if "dead_time_s" in a["params"]
              and a["family"] == "actuator_dynamics"]
    found = module[0]["params"]["dead_time_s"]["value"] if module else 0.0
    total = float(delay + found)
    if module:
        module[0]["params"]["dead_time_s"]["relative_to_logged_s"] = total
    # the decision, in diagnosis.json's input_alignment (readers need not restate the rule)
    alignment["x_to_ref_mm"]["actuator_dead_time_s"] = total
    notes = notes + [f"actuator dead time {total * 1e3:.0f} ms in the file: the logged bearing "
                     f"position follows the logged command {delay * 1e3:.0f} ms late (input "
                     f"alignment)" + (f" plus {found * 1e3:.0f} ms the accepted "
                                      f"{module[0]['module']} found" if module else "")]
    return params.replace(actuator={"dead_time_s": total}), notes


def _band_share(a: dict, recs, candidate: dict) -> tuple[float, float]:
    """Share of module ``a``'s gain (the power its fit took out of the training residuals:
    the judder's channel, slipping runs, 0.5 Hz .. Nyquist) that lies within the judder's
    frequency +- JUDDER_STAND_IN_HALF_WIDTH_HZ, and the share an even spread would put there.
    (1, 0) when it cannot be measured: the mode-share rule alone then decides."""
    from .characterise import _runs

    before, after = a.get("before_eval"), a["fit"].evaluation
    channel = candidate["evidence"].get("channel")
    f0 = float(candidate["evidence"].get("frequency_hz", np.nan))
    if before is None or channel is None or not np.isfinite(f0):
        return 1.0, 0.0
    phases, runs0, runs1, nyquist = [], [], [], np.inf
    for d, r0, r1 in zip(recs, before.residuals, after.residuals, strict=True):
        names = [c.name for c in d.channels]
        if channel not in names:
            continue
        i = names.index(channel)
        for lo, hi in _runs(d.mode == MODES.index("slipping"), 16):
            phases.append(2.0 * np.pi * (d.t[lo:hi] - d.t[lo]))
            runs0.append(r0[i, lo:hi])
            runs1.append(r1[i, lo:hi])
        nyquist = min(nyquist, 0.5 / float(np.median(np.diff(d.t))))
    if not phases:
        return 1.0, 0.0
    grid = np.arange(0.5, nyquist, 0.25)
    share = _spectral_gain_share(phases, runs0, runs1, grid,
                                 np.abs(grid - f0) <= T.JUDDER_STAND_IN_HALF_WIDTH_HZ)
    return share, 2.0 * T.JUDDER_STAND_IN_HALF_WIDTH_HZ / (nyquist - 0.5)


def _spectral_gain_share(phases, runs0, runs1, grid, band) -> float:
    """Share of the positive power a fit took out of the runs (residuals ``runs0`` before,
    ``runs1`` after, projected on exp(-i grid phase)) that lies in the ``band`` of ``grid``:
    a frequency (phase 2 pi t) or an order (phase an angle)."""
    from .characterise import _projections

    gain = ((np.abs(_projections(phases, runs0, grid)[0]) ** 2).sum(axis=0)
            - (np.abs(_projections(phases, runs1, grid)[0]) ** 2).sum(axis=0))
    total = float(np.maximum(gain, 0.0).sum())
    return float(max(gain[band].sum(), 0.0) / total) if total > 0 else 0.0


def _order_share(a: dict, recs, candidate: dict) -> tuple[float, float]:
    """Share of module ``a``'s gain (the power its fit took out of the training residuals:
    the ripple's channel, the runs of its mode, in the order domain of its angle, from the
    order of 0.5 Hz to that of the Nyquist frequency at the runs' median speed) that lies
    within the ripple's order k x (1 +- ORDER_STAND_IN_HALF_WIDTH), and the share an even
    spread would put there. (1, 0) when it cannot be measured: the mode-share rule alone
    then decides."""
    from .characterise import ORDER_STEP, _runs

    ev = candidate["evidence"]
    before, after = a.get("before_eval"), a["fit"].evaluation
    channel, angle, mode = ev.get("channel"), ev.get("angle"), ev.get("mode")
    k = float(ev.get("order", np.nan))
    if before is None or channel is None or mode not in MODES or not np.isfinite(k) or k <= 0:
        return 1.0, 0.0
    phases, runs0, runs1, speeds, nyquist = [], [], [], [], np.inf
    for d, r0, r1 in zip(recs, before.residuals, after.residuals, strict=True):
        names = [c.name for c in d.channels]
        if channel not in names or not {"omega_e_rad_s", "omega_c_rad_s"} <= set(names):
            continue
        i = names.index(channel)
        we = np.asarray(d.channels[names.index("omega_e_rad_s")].measured, float)
        wc = np.asarray(d.channels[names.index("omega_c_rad_s")].measured, float)
        # the angles characterise's order tests use: the disc's, the slip's, the engine's
        speed = {"clutch": wc, "slip": we - wc}.get(angle, we)
        theta = np.r_[0.0, np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(d.t))]
        for lo, hi in _runs(d.mode == MODES.index(mode), 16):
            phases.append(theta[lo:hi] - theta[lo])
            runs0.append(r0[i, lo:hi])
            runs1.append(r1[i, lo:hi])
            speeds.append(float(np.median(np.abs(speed[lo:hi]))))
        nyquist = min(nyquist, 0.5 / float(np.median(np.diff(d.t))))
    w = float(np.median(speeds)) if speeds else 0.0
    if not phases or w <= 0.0:
        return 1.0, 0.0
    lo, hi = 2 * np.pi * 0.5 / w, 2 * np.pi * nyquist / w
    grid = np.arange(lo, hi, ORDER_STEP * k)
    share = _spectral_gain_share(phases, runs0, runs1, grid,
                                 np.abs(grid - k) <= T.ORDER_STAND_IN_HALF_WIDTH * k)
    return share, 2.0 * T.ORDER_STAND_IN_HALF_WIDTH * k / (hi - lo)


def _mode_gains(a: dict) -> tuple[dict, float]:
    """Module ``a``'s training gain per mode (SSE before minus after, ``_sse_by_mode``) and
    the sum of its positive gains."""
    gains = {m: v["before"] - v["after"] for m, v in a.get("sse_by_mode", {}).items()}
    return gains, sum(g for g in gains.values() if g > 0)


def _gain_share(a: dict, modes) -> float:
    """Share of module ``a``'s positive training gain that lies in ``modes`` (0 if none)."""
    gains, total = _mode_gains(a)
    return sum(max(gains.get(m, 0.0), 0.0) for m in modes) / total if total > 0 else 0.0


def _high_load_share(a: dict, recs, candidate: dict) -> float | None:
    """Share of module ``a``'s training gain (squared speed residuals before minus after, as
    ``_sse_by_mode`` sums them) that lies in the high-load locked running where a torque-curve
    droop acts (``characterise.droop_high_load``); None when it cannot be measured."""
    from .characterise import droop_high_load

    before, after = a.get("before_eval"), a["fit"].evaluation
    total = _mode_gains(a)[1]
    if before is None or recs is None or total <= 0:
        return None
    gain = 0.0
    for d, r0, r1 in zip(recs, before.residuals, after.residuals, strict=True):
        region = droop_high_load(d, candidate["evidence"])
        gain += float(((r0 ** 2).sum(axis=0) - (r1 ** 2).sum(axis=0))[region].sum())
    return max(gain, 0.0) / total


def _stand_ins(accepted: list[dict], candidates: list[dict], recs=None) -> list[dict]:
    """Accepted modules that stand in for strong out-of-library physics.

    When structure that no module explains is left and ``characterise`` names physics
    outside the library (a ripple, lash, judder, drag, a torque-curve droop), an accepted
    module whose training-SSE gain lies mostly (>= STAND_IN_SHARE) in the modes where that
    physics acts has fitted the neighbour of the missing effect, not its own physics: it is
    reported as a stand-in, not accepted (unless the missing physics extends the module's
    own, :data:`OUT_OF_LIBRARY_RELATIVES`)."""
    strong = [c for c in candidates if c.get("strong") and c["kind"] in OUT_OF_LIBRARY_MODES]
    out = []
    for a in accepted:
        for c in strong:
            if a["module"] in OUT_OF_LIBRARY_RELATIVES.get(c["kind"], ()):
                continue
            modes = OUT_OF_LIBRARY_MODES[c["kind"]]
            share = _gain_share(a, modes)
            if share >= T.STAND_IN_SHARE and c["kind"] == "judder_band" and recs is not None:
                # a ringing is stood in for only by a fit whose gain lies mostly at its
                # frequency, as any stand-in's lies mostly where the missing physics acts: a
                # torque correction also changes how the modelled driveline rings, which
                # puts a part of its gain there (thresholds.py, twenty-seventh change)
                band, even = _band_share(a, recs, c)
                if band < T.STAND_IN_SHARE:
                    a.setdefault("stand_in_checked", []).append(
                        f"not a stand-in for the judder_band at "
                        f"{c['evidence']['frequency_hz']:.1f} Hz: {100 * band:.1f} % of its "
                        f"gain while slipping lies within "
                        f"{T.JUDDER_STAND_IN_HALF_WIDTH_HZ:g} Hz of it (an even spread would "
                        f"put {100 * even:.1f} % there; a stand-in's lies mostly there, "
                        f">= {100 * T.STAND_IN_SHARE:.0f} %)")
                    continue
            if (share >= T.STAND_IN_SHARE and recs is not None
                    and c["kind"] in ("clutch_order_ripple", "engine_order_ripple")):
                # the same for a ripple in the order domain of its angle: a quasi-static
                # correction (a fade, a torque gain, a drive shaft's ringing after lock-up)
                # whose gain lies while slipping is not fitting a ripple at order k
                # (thresholds.py, twenty-eighth change)
                band, even = _order_share(a, recs, c)
                if band < T.STAND_IN_SHARE:
                    ev = c["evidence"]
                    a.setdefault("stand_in_checked", []).append(
                        f"not a stand-in for the {c['kind']} at order {ev['order']:g} of the "
                        f"{ev['angle']} angle: {100 * band:.1f} % of its gain while "
                        f"{ev['mode']} lies within +-{100 * T.ORDER_STAND_IN_HALF_WIDTH:.0f} % "
                        f"of that order (an even spread would put {100 * even:.1f} % there; a "
                        f"stand-in's lies mostly there, >= {100 * T.STAND_IN_SHARE:.0f} %)")
                    continue
            if (share >= T.STAND_IN_SHARE and c["kind"] == "engine_speed_torque_droop"
                    and recs is not None):
                # a droop acts at high load only, a small part of the locked running: a
                # torque-chain gain (the campaign's ECU bias) also lowers the locked residual
                # wherever the engine pulls
                high = _high_load_share(a, recs, c)
                if high is not None and high < T.STAND_IN_SHARE:
                    a.setdefault("stand_in_checked", []).append(
                        f"not a stand-in for the engine_speed_torque_droop: "
                        f"{100 * high:.0f} % of its gain lies in the high-load locked "
                        f"running where the droop acts ({100 * share:.0f} % while locked)")
                    continue
            if share >= T.STAND_IN_SHARE:
                a["stand_in"] = (f"{100 * share:.0f} % of its gain lies while "
                                 f"{' or '.join(modes)}, where the unexplained {c['kind']} "
                                 f"(strength {c['strength']:.1f}) acts")
                out.append(a)
                break
    return out


def _open_drag_stand_ins(accepted: list[dict], minor: list[dict], recs,
                         e0_all: F.Evaluation) -> list[dict]:
    """Accepted modules that stand in for an open-clutch drag, whatever the verdict.

    A module whose training gain lies mostly (>= STAND_IN_SHARE) while the clutch is open is
    a drag's stand-in when the final model without it leaves a strong ``open_clutch_drag``
    (``characterise``): it took the drag's residual, often below the practical floor, so the
    unexplained path, where the other kinds' stand-ins are found, is never reached (replica
    10's synth case 41: an engine delay with 98 % of its gain while open took a 2.9 N m drag;
    thresholds.py, twenty-third change)."""
    from .characterise import open_clutch_drag

    out = []
    for a in accepted:
        share = _gain_share(a, ("open",))
        if share < T.STAND_IN_SHARE:
            continue
        others = [(b["fit"].module, b["fit"].values) for b in minor + accepted if b is not a]
        without = F.evaluate(recs, others, start=e0_all.nuisance)
        drag = open_clutch_drag(recs, without.outputs, without.residuals)
        if drag is not None and drag["strong"]:
            a["stand_in"] = (f"{100 * share:.0f} % of its gain lies while open, where without "
                             f"it an open_clutch_drag of {drag['evidence']['drag_Nm']:.1f} N m "
                             f"(strength {drag['strength']:.1f}) acts")
            out.append(a)
    return out


def _proposed(candidates: list[dict], train, held, taken: list, e_train: F.Evaluation,
              e_held: F.Evaluation) -> list[dict]:
    """A generic correction (``library.PROPOSED``) for each strong out-of-library candidate
    that has one, fitted on the training recordings on top of the final model (``taken``),
    with its held-out gain and NRMSE (windowed and run free): what modelling the missing
    physics would win. Reported only: never accepted, never in ``fitted_params.toml``."""
    from .characterise import order_phases
    from .library import PROPOSED, proposed_ripple

    out = []
    for c in candidates:
        if not c.get("strong") or not train:
            continue
        module = PROPOSED.get(c["kind"])
        if c["kind"] == "clutch_order_ripple":
            module = proposed_ripple(c["evidence"]["order"], c["evidence"]["angle"])
            # each run's own phase, from the final model's residual (a per-run quantity, as
            # the nuisances are: set on the held-out runs from their own residual too)
            for recs, ev in ((train, e_train), (held, e_held)):
                for d, phase in zip(recs, order_phases(recs, ev.outputs, ev.residuals,
                                                       c["evidence"]), strict=True):
                    d.cv[R.CV_RIPPLE_PHASE] = phase
        if module is None:
            continue
        fr = F.fit_module(train, module, taken, start_nuisance=e_train.nuisance)
        row = {"kind": c["kind"], "module": module.name,
               "statement": module.statement(fr.values), "params": _params_dict(fr),
               "train_sse_reduction": (1.0 - fr.evaluation.total / e_train.total
                                       if e_train.total > 0 else 0.0),
               "note": "a generic correction for physics outside the named families: "
                       "reported, not accepted, not written to fitted_params.toml"}
        if held:
            after = F.evaluate(held, taken + [(module, fr.values)], start=e_held.nuisance)
            row["heldout_gain"] = F.heldout_test(e_held, after)[0]
            row["heldout_nrmse"] = {"before": F.nrmse(held, e_held),
                                    "after": F.nrmse(held, after)}
            row["heldout_free_nrmse"] = {
                "before": _free_nrmse(held, taken, e_held),
                "after": _free_nrmse(held, taken + [(module, fr.values)], after)}
        out.append(row)
    for d in train + held:   # the phases belong to the proposed ripple's fit only
        d.cv[R.CV_RIPPLE_PHASE] = 0.0
    return out


def _withhold(stand_ins: list[dict]) -> None:
    """Mark accepted modules found to be stand-ins as not accepted; the row says why."""
    for a in stand_ins:
        a["accepted"] = False
        a.setdefault("reasons", []).append(f"stand-in: {a['stand_in']}")


def _rejudged_on_top(withheld: list[dict], accepted: list[dict], minor: list[dict], train,
                     held, e0_train: F.Evaluation, e0_held: F.Evaluation,
                     cache: FitCache) -> list[dict]:
    """Accepted modules taken in a round after a module now withheld as a stand-in, that no
    longer pass every acceptance test fitted on the model without it (marked, with why).

    A later round's module was judged on top of the stand-in: what it explained there may be
    what the stand-in's fit left (the third-party c20: an engine delay took an open-clutch
    drag in round 1, a slip curve passed on top of it in round 2 and stayed accepted when the
    delay was withheld; thresholds.py, twenty-fifth change). Only for an open-clutch drag's
    stand-ins, which are withheld for a strong drag the model without them leaves: a stand-in
    of the unexplained path is judged on weaker evidence, and may be an effect's own family
    (synth case 46: an engine lag withheld beside an engine-torque delay; re-judged without
    it, its real drive shaft failed)."""
    first = min((a.get("round") or 1) for a in withheld)
    out = []
    for a in accepted:
        if (a.get("round") or 1) <= first:
            continue
        base = [b for b in minor + accepted if b is not a and b not in out]
        taken = [(b["fit"].module, b["fit"].values) for b in base]
        e_train = _refit(train, taken, e0_train)
        e_held = _refit(held, taken, e0_held)
        row = _candidate(train, held, a["fit"].module, base, e_train, e_held,
                         F.nrmse(held, e_held), later_round=True, cache=cache)
        if not row["passed"]:
            a["accepted"] = False
            names = ", ".join(w["module"] for w in withheld)
            a.setdefault("reasons", []).append(
                f"accepted on top of {names}, withheld as a stand-in; without it: "
                + "; ".join(row["reasons"] or ["it does not pass"]))
            out.append(a)
    return out


def _simpler_in_place(stand_ins: list[dict], rows: list[dict], candidates: list[dict],
                      recs) -> dict:
    """For each stand-in, the simpler nested variant of its group (a subset of its
    parameters, fitted in the same round on the same base) that passed every test and is no
    stand-in itself, keyed by the stand-in's id: it is accepted in the stand-in's place.

    The extra parameters are what stood in for the missing physics, not the ones the
    variants share. Withheld whole, an engine delay whose gain lay where an unexplained lash
    acts took the campaign's ECU bias out with it (synth replica 1, case 26: held-out
    free-run NRMSE 0.026 -> 0.036); there its gain-and-offset variant lay in the lash's
    modes too, so it stayed out as well (thresholds.py, twelfth change)."""
    out = {}
    for a in stand_ins:
        module = a["fit"].module
        if not module.group:
            continue
        names = {p.name for p in module.parameters}
        nested = [r for r in rows
                  if r.get("round") == a.get("round") and r.get("passed") and not r.get("minor")
                  and r is not a and r["fit"].module.group == module.group
                  and {p.name for p in r["fit"].module.parameters} < names]
        for r in sorted(nested, key=lambda r: -r["score"]):
            if not _stand_ins([r], candidates, recs):
                r["accepted"] = True
                r["in_place_of"] = (f"{a['module']}, a stand-in: the parameters it has beyond "
                                    f"this variant fitted the unexplained physics")
                out[id(a)] = r
                break
    return out


def _prediction_change(before: F.Evaluation, after: F.Evaluation) -> np.ndarray:
    return np.concatenate([(r0 - r1).ravel() for r0, r1 in zip(before.residuals,
                                                                after.residuals, strict=True)])


def _params_dict(fr: F.FitResult) -> dict:
    return {p.name: {"value": float(v), "ci95": [float(lo), float(hi)], "unit": p.unit,
                     "range": [p.lo, p.hi]}
            for p, v, lo, hi in zip(fr.module.parameters, fr.values, fr.ci_low, fr.ci_high,
                                    strict=True)}


class FitCache:
    """Fits of a module on top of fixed ones, kept for the diagnosis' run: the encompassing
    comparison fits each rival on top of the best module, which is what the next round fits
    again when the best is taken (same module, same base values, same nuisance start: the
    same, deterministic, least-squares problem)."""

    def __init__(self):
        self._fits: dict = {}

    def fit(self, recs, module: Module, base: list, start_nuisance,
            refit_base: bool = False) -> F.FitResult:
        key = (module.name, tuple((m.name, np.asarray(v, float).tobytes()) for m, v in base),
               id(recs), refit_base)
        hit = self._fits.get(key)
        if hit is not None and hit[0] is start_nuisance:
            return hit[1]
        fr = F.fit_module(recs, module, base, start_nuisance=start_nuisance,
                          refit_base=refit_base)
        self._fits[key] = (start_nuisance, fr)
        return fr


def _unphysical(recs, base, module, values) -> str:
    """Why the accepted modules (``base``: (module, values) pairs) with ``module`` at
    ``values`` do not make a physical parameter file ('' when they do): a module's range is
    set once for every vehicle, so its fit can leave the recordings' own file's physical
    domain (a gearbox drag below zero); such a fit is refused with the file's own message,
    never written or clipped."""
    taken = list(base) + [(module, values)]
    try:
        fitted_params(recs[0].rec.params(), taken)
    except ParameterError as exc:
        return f"not a physical parameter file: {exc}"
    return ""


#: The family whose gain every run's mass also absorbs while accelerating (the ECU's torque
#: estimate drives the car in gear: a 1 % higher torque reads as a 1 % lighter car)
TORQUE_GAIN_FAMILY = "engine_torque_error"


def _shift_taken_by_torque_gain(rows: list[dict], train, e_train, gains=None) -> None:
    """Fail a road-load module that passed on its campaign shift when a torque-chain module
    (``gains``: default the round's own rows of that family) takes at least half of that
    shift too.

    With the campaign's ECU torque bias not yet in the model, every run's mass estimate
    absorbs it (the two are collinear while accelerating), so a common shift of the masses is
    no evidence of a mass error unless it survives the torque gain. On the proving ground's
    null battery the masses' t (all 10 runs) reached 4.6-7.8 in the first round, the ECU gain
    not yet modelled (critical 4.78), and 1.6 at most once it was; a real payload's shift
    grows when the gain is modelled (a torque higher than logged makes the car read heavier
    still: replica 5's pg38, 2.3 -> 2.5 sigma). It cannot help where a kiss-point offset took
    the bias's slipping-phase signature first: the gain on top of it then fits ~1 and the
    masses keep the shift (that battery's null x18, t 4.6, refused by its dBIC of 7.6). So
    the selection also passes the gains fitted in earlier rounds on the same non-minor
    modules, before the minor finding took the bias's place."""
    if gains is None:
        gains = [r for r in rows if r["family"] == TORQUE_GAIN_FAMILY and "fit" in r]
    for row in rows:
        if not (row.get("passed") and row.get("signature", {}).get("campaign_shift")):
            continue
        shifts = [t["variable"] for t in row["signature"]["tests"]
                  if t.get("domain") == "nuisance_mean" and t.get("passed")]
        taken = [(variable, g["module"], SG.shift_removed(
                     SG.nuisance_sigmas(variable, train, e_train).mean(),
                     SG.nuisance_sigmas(variable, train, g["fit"].evaluation).mean()))
                 for variable in shifts for g in gains]
        by_gain = next(((v, m, x) for v, m, x in taken if x >= 0.5), None)
        if by_gain is not None:
            variable, module, share = by_gain
            row["passed"] = False
            row["reasons"].append(
                f"its campaign shift of {variable} is taken by {module} too "
                f"({100 * share:.0f} % of it): a torque-chain gain, which every run's mass "
                f"absorbs while accelerating, explains it as well")


def _later_round_candidates(candidates: list[Module], ranked: list[dict]) -> list[Module]:
    """The modules a round after the first refits, of ``candidates``, given the first round's
    rows (``ranked``).

    Only what the first round found some evidence for (dBIC > MIN_DELTA_BIC): a module that
    brought nothing on the nominal model is not what is left after the best one. A road-load
    module is always refitted: its first round judged a campaign shift of the per-run masses
    or grades with the campaign's torque bias not yet in the model, which every run's mass
    absorbs while accelerating, so a weak first round is no evidence against it (third-party
    c26 of replica 6, a speed-dependent rolling resistance: its grade scored 9.7 in the first
    round and was never refitted; on top of the ECU gain it scores 38.6 with a campaign shift
    of t 11.3; thresholds.py, thirty-second change)."""
    supported = {r["module"] for r in ranked if r.get("score", -np.inf) > T.MIN_DELTA_BIC}
    return [m for m in candidates if m.name in supported or _judged_on_shift(m)]


def _judged_on_shift(module: Module) -> bool:
    """Whether ``module`` is a campaign-wide quantity every recording also carries as a
    per-run nuisance (a road-load module), judged on the common shift of those estimates."""
    return any(domain == "nuisance_mean" for domain, _ in module.signature_tests)


def _candidate(train, held, module, accepted, e_train, e_held, nrmse_held,
               later_round: bool = False, cache: FitCache | None = None) -> dict:
    """Fit one module on top of the accepted ones (refitted with it, unless it is judged on
    its campaign shift) and run every acceptance test.

    A road-load module (a campaign shift of the per-run masses or grades) is fitted on the
    accepted values: refitted with it, the torque gain, which every run's mass absorbs while
    accelerating, trades against it on the training runs and the held-out runs pay (synth
    replica 6, case 33: a 0.4 % grade's held-out gain 14.1 -> 9.0; proving-ground replica 6,
    pg38: a payload's 7.3); how much of its shift a torque gain takes is judged apart
    (``_shift_taken_by_torque_gain``)."""
    campaign = _judged_on_shift(module)
    fr = (cache or FitCache()).fit(train, module, [(a["fit"].module, a["fit"].values)
                                                   for a in accepted], e_train.nuisance,
                                   refit_base=not campaign)
    # the accepted modules at the values fitted with this one (what it is tested with)
    base = _base_of(fr, accepted)
    after = fr.evaluation
    n_eff = float(after.n_eff.sum())
    dbic = F.delta_bic(e_train.total, after.total, n_eff, module.k)
    reduction = 1.0 - after.total / e_train.total if e_train.total > 0 else 0.0
    # measured where the module acts: an effect of the slipping phase cannot change the SSE
    # of the locked driving, which would otherwise dilute it (thresholds.py, third change)
    own_before, own_after = _own_mode_sse(module, train, e_train), _own_mode_sse(module, train,
                                                                                after)
    reduction_own = (1.0 - own_after.sum() / own_before.sum() if own_before.sum() > 0
                     else 0.0)
    # before_eval: the evaluation it was fitted on top of, against which the stand-in checks
    # locate its gain -- for every candidate, so that a nested variant taken in a stand-in's
    # place is measured too, not judged by its mode share alone
    row = {"family": module.family, "module": module.name, "score": dbic,
           "before_eval": e_train,
           "sse_reduction": reduction, "sse_reduction_own_modes": reduction_own,
           "n_eff": n_eff,
           "signature_match": _signature_match(module, train, e_train, after),
           "params": _params_dict(fr), "fit": fr, "reasons": []}
    h_after = None
    if held and campaign:
        # the held-out runs' nuisances are samples of a campaign shift too (signature.py)
        h_after = F.evaluate(held, base + [(module, fr.values)], start=e_held.nuisance)
    row["signature"] = SG.check(module, train, e_train, after,
                                held=(held, e_held, h_after) if h_after is not None else None)
    # a campaign-wide mass or grade error lives in the per-run nuisance estimates (their
    # common shift), not in the residual the nuisances absorb: the SSE test does not apply
    campaign_shift = row["signature"]["campaign_shift"]
    if dbic <= T.MIN_DELTA_BIC:
        row["reasons"].append(f"dBIC {dbic:.1f} <= {T.MIN_DELTA_BIC}")
    min_reduction = T.MIN_SSE_REDUCTION_LATER if later_round else T.MIN_SSE_REDUCTION
    if reduction_own <= min_reduction and not campaign_shift:
        row["reasons"].append(f"SSE reduction {100 * reduction_own:.1f} % <= "
                              f"{100 * min_reduction:.0f} % in the modes it acts in")
    worse = _worse_modes(module, train, e_train, after)
    if worse:
        row["reasons"].append("makes the fit worse while " + ", ".join(worse))
    row["sse_by_mode"] = _sse_by_mode(train, e_train, after)
    # a change too small to matter is not rejected: if it passes every test it is a real but
    # minor finding (listed under "minor", never written to the parameter file)
    row["minor"] = module.negligible(fr.values, [d.pv for d in train])
    if not row["signature"]["passed"]:
        best_test = max(row["signature"]["tests"], key=lambda t: t.get("removed_fraction", 0))
        row["reasons"].append(
            f"signature: removes {100 * best_test.get('removed_fraction', 0.0):.0f} % of the "
            f"structure in {best_test['domain']}"
            + (f" binned by {best_test['variable']}" if best_test.get("variable") else "")
            + f" (needs >= {100 * T.SIGNATURE_MIN_REMOVED:.0f} % and a significant drop): its "
              f"physics does not explain the residual where it acts")
    if fr.at_bound:
        row["reasons"].append(f"parameter(s) at their physical bound: {', '.join(fr.at_bound)}")
    unphysical = _unphysical(train, base, module, fr.values)
    if unphysical:
        row["reasons"].append(unphysical)
    if not row["reasons"]:
        row["bootstrap_fraction"] = F.bootstrap_fraction(
            e_train, after, module.k, reduction_before=own_before, reduction_after=own_after,
            min_reduction=0.0 if campaign_shift else T.MIN_SSE_REDUCTION)
        if row["bootstrap_fraction"] < T.MIN_BOOTSTRAP_FRACTION:
            row["reasons"].append(f"selected in {100 * row['bootstrap_fraction']:.0f} % of "
                                  f"event bootstrap resamples < "
                                  f"{100 * T.MIN_BOOTSTRAP_FRACTION:.0f} %")
        if h_after is None:
            h_after = F.evaluate(held, base + [(module, fr.values)], start=e_held.nuisance)
        gain, change = F.heldout_test(e_held, h_after)
        row["heldout_gain"] = gain
        row["heldout_nrmse"] = F.nrmse(held, h_after)
        row["heldout_eval"] = h_after
        row["reasons"] += _heldout_reasons(gain, row["heldout_nrmse"], nrmse_held,
                                           campaign_shift)
        if held and not row["reasons"]:
            # the held-out runs are also judged run free, start to end: a mass or grade acts
            # by integration, which the windowed replay restarts away (thresholds.py,
            # twenty-first change), and a module that only fits the windows (an actuator
            # play for a rate limit) may predict the whole drive worse (twenty-sixth change)
            before = _free_nrmse(held, [(a["fit"].module, a["fit"].values) for a in accepted],
                                 e_held)
            row["heldout_free_nrmse"] = _free_nrmse(held, base + [(module, fr.values)],
                                                    h_after)
            if row["heldout_free_nrmse"] > before * (1.0 + T.MAX_HELDOUT_FREE_DEGRADATION):
                row["reasons"].append(f"held-out NRMSE run free {row['heldout_free_nrmse']:.4g}"
                                      f" worse than {before:.4g}")
    row["passed"] = not row["reasons"]
    row["accepted"] = False         # set when the greedy selection takes it
    return row


def _practical_mismatch(structure: dict, sz: dict,
                        candidates: list[dict] | None = None) -> tuple[bool, list[str]]:
    """Whether a residual is a practical mismatch, and why: a significant structure
    (``F.structure_test``) of a size that ``PR.matters``, or, given characterise's
    ``candidates``, a strong oscillation that matters by its amplitude
    (``PR.oscillation_matters``). The sentences are PR.matters', then the oscillations'."""
    matters, why = PR.matters(sz)
    structural = bool(structure["significant"]) and matters
    oscillation = ([] if structural or candidates is None
                   else PR.oscillation_matters(sz, candidates))
    return structural or bool(oscillation), why + oscillation


def _takes_below_practical(train, held, e_train, e_held, row: dict) -> str | None:
    """Why ``row``'s finding is not minor although every parameter is negligible: on the
    training and held-out recordings together the residual it was fitted on is a practical
    mismatch (a significant structure that ``PR.matters``) and the residual it leaves is not.
    None: it changes nothing the verdict would."""
    recs = list(train) + list(held)

    def mismatch(ev_train, ev_held):
        ev = dataclasses.replace(ev_train, outputs=ev_train.outputs + ev_held.outputs,
                                 residuals=ev_train.residuals + ev_held.residuals)
        structure = F.structure_test(recs, ev)
        return _practical_mismatch(structure, PR.size(recs, ev, structure))

    before, why = mismatch(e_train, e_held)
    if not before or mismatch(row["fit"].evaluation, row["heldout_eval"])[0]:
        return None
    return ("parameters within their negligible distances, but the residual it was fitted on "
            "is a practical mismatch (" + "; ".join(why) + ") and the one it leaves is not")


def _base_of(fr: F.FitResult, accepted: list[dict]) -> list:
    """(module, values) of the accepted modules as ``fr`` was fitted with them: refitted
    (``fr.base``) or as accepted."""
    if fr.base:
        return [(b.module, b.values) for b in fr.base]
    return [(a["fit"].module, a["fit"].values) for a in accepted]


def _take_refitted_base(best: dict, accepted: list[dict]) -> None:
    """The accepted modules take the values ``best`` was fitted with (``FitResult.base``):
    the model goes on with the joint fit. Each keeps its own round's evaluation (what its
    tests and stand-in checks read); values, intervals and the reported params change."""
    for a, b in zip(accepted, best["fit"].base, strict=True):
        _take_values(a, b)


def _take_values(a: dict, fr: F.FitResult) -> None:
    """Module row ``a`` takes ``fr``'s values and intervals (a joint refit's); it keeps its
    own round's evaluation, and its reported params follow the values."""
    a["fit"] = dataclasses.replace(a["fit"], values=fr.values, ci_low=fr.ci_low,
                                   ci_high=fr.ci_high, at_bound=fr.at_bound)
    a["params"] = _params_dict(a["fit"])


def _in_order(taken: list[dict]) -> list[dict]:
    """Modules in the order they were taken (one a round; a simpler variant put in a
    stand-in's place keeps that round)."""
    return sorted(taken, key=lambda a: a.get("round") or 1)


def _judge_minor_on_values(taken: list[dict], pvs) -> None:
    """Judge again, on the values the model now holds, whether the findings that were minor
    when taken still are: a later module's joint refit (``_take_refitted_base``), or a refit
    without a withheld stand-in, moves them, and a finding whose parameters are no longer
    within their negligible distances is of practical size by the rule that made it minor
    (it passed every acceptance test in its round). Synth suite case 18: an ECU gain minor
    at < 1 % in round 1, refitted with a kiss drift to +1.28 % (the key's +1.38 %), was
    still listed as minor "every parameter within its negligible distance"."""
    for a in taken:
        if not a.get("minor_when_taken"):
            continue
        negligible = a["fit"].module.negligible(a["fit"].values, pvs)
        a["minor"] = bool(negligible)
        a["accepted"] = not negligible
        if negligible:
            a.pop("practical_size", None)
        else:
            a["practical_size"] = (
                "minor when taken; refitted with the modules taken with it ("
                + a["fit"].module.statement(a["fit"].values)
                + ") its parameters are no longer within their negligible distances")


def _refit_kept(kept: list[dict], train, e_train: F.Evaluation, e0_train: F.Evaluation,
                pvs) -> tuple[list[dict], list[dict]]:
    """The modules kept once stand-ins are withheld (minor and accepted, in the order taken)
    refitted together without them, from their values (the nuisances from the model's and
    from the no-module fit's, the lower cost kept), then minor judged again on those values:
    (minor, accepted). Each was last refitted with the stand-ins in the model, which its
    values may have been compensating (synth case 42: a kiss offset refitted beside a -12 %
    slip curve to -0.13 mm, then withheld as an open-clutch drag's stand-in; the model left
    doubled the training NRMSE)."""
    if kept:
        taken = [(a["fit"].module, a["fit"].values) for a in kept]
        fits = min((F.refit_together(train, taken, e.nuisance) for e in (e_train, e0_train)),
                   key=lambda fits: _cost(fits[-1].evaluation))
        for a, fr in zip(kept, fits, strict=True):
            _take_values(a, fr)
        _judge_minor_on_values(kept, pvs)
    return [a for a in kept if a["minor"]], [a for a in kept if not a["minor"]]


def _heldout_reasons(gain: float, nrmse_after: float, nrmse_before: float,
                     campaign_shift: bool) -> list[str]:
    """Why a candidate fails on the held-out recordings (empty: it passes): its likelihood
    gain there (nuisance priors included) and its held-out NRMSE against the one before.

    A module accepted on its campaign shift moves the held-out runs' nuisance estimates back
    towards their stated values, as on the training runs, so the residual there may rise by
    what the priors were paying for (the gain counts both), up to the issue's bound on a
    held-out degradation (thresholds.py, ninth change); any other module may not raise it.
    """
    reasons = []
    if gain < T.HELDOUT_MIN_GAIN:
        reasons.append(f"held-out log-likelihood gain {gain:.1f} < {T.HELDOUT_MIN_GAIN}")
    allowed = (T.MAX_HELDOUT_DEGRADATION_CAMPAIGN_SHIFT if campaign_shift
               else T.MAX_HELDOUT_DEGRADATION)
    if nrmse_after > nrmse_before * (1.0 + allowed):
        reasons.append(f"held-out NRMSE {nrmse_after:.4g} worse than {nrmse_before:.4g}")
    return reasons


def _near_tie(best: dict, r: dict, change_best: np.ndarray, e_train: F.Evaluation):
    """The correlation of ``r``'s prediction change with ``best``'s when the data can hardly
    tell them apart (another family, a score within GROUP_DELTA_BIC of the best's, changes
    correlated above GROUP_CORRELATION), else None: the test of the indistinguishable groups
    and of the encompassing step's rivals."""
    if r["family"] == best["family"] or r["score"] < (1 - T.GROUP_DELTA_BIC) * best["score"]:
        return None
    change = _prediction_change(e_train, r["fit"].evaluation)
    denom = np.linalg.norm(change_best) * np.linalg.norm(change)
    corr = float(np.dot(change_best, change) / denom) if denom > 0 else 0.0
    return corr if corr > T.GROUP_CORRELATION else None


#: Rivals of the best passing module an encompassing comparison is run against (two fits each)
ENCOMPASSING_RIVALS = 2
#: Families the encompassing step leaves to the greedy order. The ECU's torque estimate is the
#: input of every torque balance the replay makes, so any torque-scaling module absorbs an
#: error in it: that a friction or kiss-point module "explains all the ECU bias does" says
#: nothing of the physics, and the bias is in every campaign (the ECU's accuracy). Taken
#: first, the rivals are fitted on top of it in the next round (a 0.2 fade beside the
#: campaign's bias had lost the bias' place to a slip curve that absorbed it).
NOT_COMPARED_FAMILIES = frozenset({"engine_torque_error"})


def _rivals(best: dict, passing: list[dict], e_train: F.Evaluation) -> list[dict]:
    """Passing modules of other families that the data nearly cannot tell from ``best``:
    within GROUP_DELTA_BIC of its score, with prediction changes correlated above
    GROUP_CORRELATION (the test ``_groups`` reports indistinguishable modules by)."""
    change_best = _prediction_change(e_train, best["fit"].evaluation)
    out = [r for r in passing
           if r is not best and r["family"] not in NOT_COMPARED_FAMILIES and not r.get("minor")
           and _near_tie(best, r, change_best, e_train) is not None]
    return out[:ENCOMPASSING_RIVALS]


def _torque_gain_first(best: dict, passing: list[dict], e_train: F.Evaluation) -> dict:
    """The engine-torque module taken before a near-tied module of another family.

    Every campaign carries a bias of the ECU's torque estimate (its stated accuracy), and a
    torque-scaling module of any family (a kiss-point offset, a friction level) absorbs it
    while slipping, where the per-run masses take its share of the locked driving: the data
    can hardly tell the two apart (a score within GROUP_DELTA_BIC, prediction changes
    correlated above GROUP_CORRELATION, ``_near_tie``). Then the gain, a priori present, is
    taken first and the other module is fitted on top of it in the next round, with the
    gain refitted (``fit_module(..., refit_base=True)``): it is taken there if it explains
    what the gain leaves. A best module the gain does not nearly tie is taken as before."""
    if best["family"] == TORQUE_GAIN_FAMILY:
        return best
    gains = [r for r in passing if r["family"] == TORQUE_GAIN_FAMILY]
    if not gains:
        return best
    change_best = _prediction_change(e_train, best["fit"].evaluation)
    gain = gains[0]
    corr = _near_tie(best, gain, change_best, e_train)
    if corr is None:
        return best
    best["deferred"] = (f"{gain['module']} scores within {100 * T.GROUP_DELTA_BIC:.0f} % of it "
                        f"with a prediction change correlated {corr:.2f}: the campaign's ECU "
                        f"torque bias was taken first, this module was fitted on top of it")
    return gain


def _encompassing(best: dict, passing: list[dict], train, accepted: list[dict],
                  e_train: F.Evaluation,
                  cache: FitCache | None = None) -> tuple[dict, list[dict]]:
    """The module that encompasses its near-tied rivals (Mizon & Richard's encompassing
    principle for non-nested models).

    Three temperature-dependent torque errors (a fade, a kiss-point drift, a cushion
    softening) can fit the same recordings to within a few per cent of each other's dBIC; the
    best score among them is then a matter of form, not of physics. The right model explains
    what its rival found; the rival does not explain what the right one leaves. So each rival
    B is fitted on top of the best A and A on top of B: B is taken instead of A when A adds
    nothing beyond B (dBIC <= MIN_DELTA_BIC) while B still adds to A (dBIC > MIN_DELTA_BIC).
    Where both add, or neither, the data do not decide and A stays (the group is reported
    as indistinguishable, as before). Returns (the module taken, the comparisons).

    A best of :data:`NOT_COMPARED_FAMILIES`, or a minor one (of no practical size), is taken
    without comparison, and neither kind is a rival: the next round fits every rival on top
    of it, so the rivals compete there for a slot, not against it."""
    if best.get("minor") or best["family"] in NOT_COMPARED_FAMILIES:
        return best, []

    def on_top(upper: dict, lower: dict) -> float:
        # on top of lower's own fit: the accepted modules at the values fitted with it
        base = _base_of(lower["fit"], accepted)
        fr = (cache or FitCache()).fit(train, upper["fit"].module,
                                       base + [(lower["fit"].module, lower["fit"].values)],
                                       lower["fit"].evaluation.nuisance)
        return F.delta_bic(lower["fit"].evaluation.total, fr.evaluation.total,
                           float(fr.evaluation.n_eff.sum()), upper["fit"].module.k)

    comparisons, taken = [], best
    for rival in _rivals(best, passing, e_train):
        rival_on_best, best_on_rival = on_top(rival, best), on_top(best, rival)
        encompasses = best_on_rival <= T.MIN_DELTA_BIC < rival_on_best
        comparisons.append({"best": best["module"], "rival": rival["module"],
                            "rival_on_top_of_best_dbic": rival_on_best,
                            "best_on_top_of_rival_dbic": best_on_rival,
                            "rival_encompasses_best": bool(encompasses)})
        if encompasses and taken is best:
            taken = rival
    for c in comparisons:
        c["taken"] = taken["module"]
    return taken, comparisons


def _groups(ranked: list[dict], e_train: F.Evaluation) -> list[dict]:
    """Hypotheses of different families the data cannot tell apart, with an experiment."""
    viable = [r for r in ranked if r["score"] > T.MIN_DELTA_BIC
              and r.get("sse_reduction", 0.0) > T.MIN_SSE_REDUCTION]
    if len(viable) < 2:
        return []
    best = viable[0]
    change_best = _prediction_change(e_train, best["fit"].evaluation)
    members = [best]
    for r in viable[1:]:
        corr = _near_tie(best, r, change_best, e_train)
        if corr is not None:
            r["correlation_with_best"] = corr
            members.append(r)
    if len(members) < 2:
        return []
    families = {m["family"] for m in members}
    experiment = None
    for key, text in SEPARATING_EXPERIMENTS.items():
        if key <= families:
            experiment = text
            break
    if experiment is None:
        experiment = ("record manoeuvres that move the variables these modules depend on "
                      "independently (facing vs cushion temperature, clamp load, slip speed, "
                      "open-clutch engine revving)")
    return [{"modules": [m["module"] for m in members],
             "families": sorted(families),
             "score_range": [min(m["score"] for m in members), best["score"]],
             "experiment": experiment}]


def _public(row: dict) -> dict:
    keep = ("family", "module", "score", "sse_reduction", "sse_reduction_own_modes",
            "signature_match", "n_eff", "sse_by_mode",
            "bootstrap_fraction", "heldout_gain", "heldout_nrmse", "heldout_free_nrmse",
            "passed", "accepted",
            "reasons", "signature", "minor", "practical_size",
            "params", "correlation_with_best", "round", "encompassing", "in_place_of",
            "deferred")
    return {k: row[k] for k in keep if k in row}


def _nrmse_block(train, held, e0_train, e0_held, e1_train, e1_held, taken) -> dict:
    """NRMSE before/after on the training and held-out recordings (windowed replay, the
    fit's own objective), and on the held-out ones run **free**: the simulator driven from the
    first sample to the last by the logged inputs, as a user runs it against a recording
    (each run's nuisances as the windowed fit estimated them). A small mismatch of an
    integrating quantity (a torque error) is a few noise sigmas over one 0.5 s window but
    grows over a whole manoeuvre; the free NRMSE is what the simulator's user sees."""
    block = {"train_before": F.nrmse(train, e0_train), "train_after": F.nrmse(train, e1_train),
             "heldout_before": F.nrmse(held, e0_held), "heldout_after": F.nrmse(held, e1_held)}
    block["heldout_free_before"] = block["heldout_free_after"] = None
    if held:
        block["heldout_free_before"] = _free_nrmse(held, [], e0_held)
        block["heldout_free_after"] = _free_nrmse(held, taken, e1_held)
    return block


def _free_nrmse(recs, fitted, evaluation: F.Evaluation) -> float:
    """NRMSE of ``recs`` run free (first sample to last, no window restarts) with the
    modules ``fitted`` and each run's nuisances as ``evaluation`` estimated them."""
    _, res = F.run_model(recs, fitted, windowed=False, nuisance=evaluation.nuisance)
    return F.nrmse_of(recs, res)


def diagnose(recordings_dir, out_dir, progress: bool = True, plots: bool = True,
             params_root=None, long_budget: int = LONG_SAMPLE_BUDGET) -> dict:
    """Run the whole diagnosis on a folder of recordings; write and return the result.

    ``params_root``: a folder the sidecars' ``params`` may point into besides the recordings
    folder (``clutch_gym.recordings``). ``long_budget``: samples of long recordings' events
    kept (``segments.py``). Raises ``RecordingError`` for unusable recordings and
    ``output.OutputError`` for an unusable ``out_dir``, both before any work.

    BLAS runs on one thread while it works (restored after): the fits' products are of
    vectors and tall, thin matrices, which a second thread does not speed up, while on a busy
    machine (two cases diagnosed in parallel on two cores) OpenBLAS's threads wait on each
    other: a vector norm there took 1 ms instead of 32 us. One thread also makes the result
    the same whatever the machine's core count (a threaded reduction sums in another order).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _diagnose(recordings_dir, out_dir, progress, plots, params_root, long_budget)


def _diagnose(recordings_dir, out_dir, progress, plots, params_root, long_budget) -> dict:
    from tqdm import tqdm

    t_start = time.perf_counter()
    out = OutputFolder(out_dir)
    out.check()
    recordings, others = _read(recordings_dir, params_root, progress)
    warnings = []
    recordings, skipped = _usable(recordings)
    if skipped:
        warnings.append("skipped, too short: " + "; ".join(skipped))
    recordings, long_info = cut_long(recordings, WINDOW_S, long_budget, progress)
    if not any(excited_windows(r, WINDOW_S)[1].any() for r in recordings):
        return _insufficient_excitation(out, recordings, others, warnings, long_info,
                                        recordings_dir, t_start)
    recs = [prepare(r) for r in tqdm(recordings, desc="diagnose: preparing", unit="recording",
                                     disable=not progress, leave=False)]
    alignment = align_inputs(recs)
    engine_response = ER.identify(recordings, alignment, recordings[0].params())
    blind = [r.name for r in recordings
             if r.theta_cm_C is None and r.initial("theta_cm_C") is None]
    if blind:
        warnings.append(
            f"no facing temperature (neither a theta_cm_C column nor [initial] theta_cm_C in "
            f"the sidecar) for {', '.join(blind)}: assumed to start at ambient; "
            f"temperature-dependent effects cannot be told from friction or kiss-point "
            f"levels there")
    train, held, split_rule = split(recs)
    pvs = [d.pv for d in train]     # the base rows a file-relative negligible reads

    e0_train = F.evaluate(train, [])
    e0_held = F.evaluate(held, [])
    e0_all = F.evaluate(recs, [])
    structure0 = F.structure_test(recs, e0_all)
    mmap0 = locate.mismatch_map(recs, e0_all.outputs, e0_all.residuals)

    accepted: list[dict] = []   # modules taken, in order (the "minor" ones marked)
    ranked: list[dict] = []
    later: list[dict] = []      # candidates of rounds 2.. (on top of the accepted ones)
    e_train, e_held = e0_train, e0_held
    nrmse_held = F.nrmse(held, e0_held)
    groups: list[dict] = []
    encompassing: list[dict] = []   # near-tied rivals compared before a module is taken
    cache = FitCache()
    gain_rows: dict[tuple, list] = {}   # torque-gain candidates by the non-minor modules below
    round_no = 0
    # a minor finding (an ECU torque bias within the ECU's accuracy) is taken into the model
    # so that later rounds fit on top of it, but it neither uses up a module slot nor raises
    # the bar for the next module
    while sum(not a.get("minor") for a in accepted) < T.MAX_MODULES \
            and round_no < T.MAX_MODULES + 2:
        used_groups = {a["fit"].module.exclusive for a in accepted}
        candidates = [m for m in MODULES if m.exclusive not in used_groups]
        if round_no > 0:
            candidates = _later_round_candidates(candidates, ranked)
        if not candidates:
            break
        rows = []
        bar = tqdm(candidates, desc=f"diagnose: fitting modules (round {round_no + 1})",
                   unit="module", disable=not progress, leave=False)
        for module in bar:
            why_not = _applicable(module, train)
            if why_not:
                if round_no == 0:
                    ranked.append({"family": module.family, "module": module.name,
                                   "score": float("-inf"), "accepted": False,
                                   "reasons": [why_not], "round": 1})
                continue
            row = _candidate(train, held, module, [a for a in accepted],
                             e_train, e_held, nrmse_held,
                             later_round=any(not a.get("minor") for a in accepted),
                             cache=cache)
            row["round"] = round_no + 1
            rows.append(row)
        rows.sort(key=lambda r: -r["score"])
        # torque-gain fits on the same non-minor modules, this round's and earlier ones'
        # (a minor finding in between does not change what the gain may explain)
        base_key = tuple(a["module"] for a in accepted if not a.get("minor"))
        gain_rows.setdefault(base_key, []).extend(
            r for r in rows if r["family"] == TORQUE_GAIN_FAMILY and "fit" in r)
        _shift_taken_by_torque_gain(rows, train, e_train, gain_rows[base_key])
        if round_no == 0:
            ranked = rows + ranked
            groups = _groups(rows, e0_train)
        else:
            later.extend(rows)
        round_no += 1
        passing = [r for r in rows if r["passed"]]
        if not passing:
            break
        best = passing[0]
        if not any(a["family"] == TORQUE_GAIN_FAMILY for a in accepted):
            best = _torque_gain_first(best, passing, e_train)
        # parsimony: a nested, simpler variant that passed says the same when the extra
        # parameters are negligible
        best = next((r for r in passing if best["fit"].module.reduces_to(
            r["fit"].module, best["fit"].values)), best)
        best, compared = _encompassing(best, passing, train, accepted, e_train, cache)
        if compared:
            best["encompassing"] = compared
            encompassing.extend({**c, "round": round_no} for c in compared)
        if best["minor"] and not any(not a.get("minor") for a in accepted):
            # parameters inside their negligible distances, yet the residual it was fitted on
            # mattered and what it leaves does not: by the verdict's own measure the finding
            # is of practical size. Only before any module is taken: after one, a negligible
            # finding that tips the rest under the threshold finishes that module's work
            # (thresholds.py, thirty-first change)
            why = _takes_below_practical(train, held, e_train, e_held, best)
            if why:
                best["minor"] = False
                best["practical_size"] = why
        best["accepted"] = not best["minor"]
        best["minor_when_taken"] = best["minor"]
        if best["fit"].base:
            _take_refitted_base(best, accepted)
            _judge_minor_on_values(accepted, pvs)
        accepted.append(best)
        e_train = best["fit"].evaluation
        e_held = best["heldout_eval"]
        nrmse_held = best["heldout_nrmse"]

    minor = [a for a in accepted if a["minor"]]
    accepted = [a for a in accepted if not a["minor"]]
    taken, final, e1_all, structure1, mmap1, size1 = _final_model(recs, minor, accepted,
                                                                  e0_all)
    drag_stand_ins = _open_drag_stand_ins(accepted, minor, recs, e0_all)
    if drag_stand_ins:
        accepted = [a for a in accepted if a not in drag_stand_ins]
        _withhold(drag_stand_ins)
        on_top = _rejudged_on_top(drag_stand_ins, accepted, minor, train, held, e0_train,
                                  e0_held, cache)
        accepted = [a for a in accepted if a not in on_top]
        minor, accepted = _refit_kept(_in_order(minor + accepted), train, e_train, e0_train,
                                      pvs)
        taken, final, e1_all, structure1, mmap1, size1 = _final_model(recs, minor, accepted,
                                                                      e0_all)
        e_train = _refit(train, taken, e_train, e0_train)
        e_held = _refit(held, taken, e_held, e0_held)
    mismatch1, why1 = _practical_mismatch(structure1, size1)
    candidates = None      # characterise's, of the final model's residuals
    if not mismatch1:
        # the structure test and PR.size judge 0.1 s segment means, inside which an
        # oscillation faster than a segment (a judder, an order ripple) averages out:
        # characterise's spectral tests, significant on their own, see it, and a strong one
        # is judged by its torque amplitude (thresholds.py, thirtieth change)
        candidates = characterise(recs, e1_all.outputs, e1_all.residuals)
        mismatch1, why1 = _practical_mismatch(structure1, size1, candidates)
    size0 = PR.size(recs, e0_all, structure0)
    matters0, why0 = PR.matters(size0)

    practical_note = None
    if mismatch1:
        verdict = "unexplained"
    elif accepted:
        verdict = "explained"
    else:
        verdict = "no_significant_mismatch"
        if structure0["significant"] or minor:
            practical_note = (
                "what remains is below practical significance ("
                + PR.sentence(size1) + "); "
                + ("small findings are listed under 'minor'" if minor else
                   "no module was needed"))
    stand_ins: list[dict] = list(drag_stand_ins)
    if verdict == "unexplained":
        if candidates is None:
            candidates = characterise(recs, e1_all.outputs, e1_all.residuals)
        found = _stand_ins(accepted, candidates, train)
        stand_ins += found
        if found:
            simpler = _simpler_in_place(found, ranked + later, candidates, train)
            accepted = [simpler.get(id(a), a) for a in accepted
                        if a not in found or id(a) in simpler]
            _withhold(found)   # the ranked row says why it is out after all
            minor, accepted = _refit_kept(_in_order(minor + accepted), train, e_train,
                                          e0_train, pvs)
            taken, final, e1_all, structure1, mmap1, size1 = _final_model(recs, minor, accepted,
                                                                          e0_all)
            candidates = characterise(recs, e1_all.outputs, e1_all.residuals)
            why1 = _practical_mismatch(structure1, size1, candidates)[1]
            # the nuisances were last fitted with the stand-ins in the model: from there the
            # optimiser can stay in a basin they made (tried: a withheld fade shift left the
            # per-run temperatures where the shift had put them, held-out NRMSE 0.036 ->
            # 0.075); the better of that start and the no-module model's is kept
            e_train = _refit(train, taken, e_train, e0_train)
            e_held = _refit(held, taken, e_held, e0_held)

    located = {"summary": locate.describe(mmap0, structure0),
               "structure": structure0,
               "cells": locate.significant_cells(mmap0),
               "by_mode": mmap0["by_mode"],
               "frequency": mmap0["frequency"], "lag": mmap0["lag"],
               "torque_domain": mmap0["torque_domain"].get("all", {})}
    if practical_note:
        located["note"] = practical_note
    unexplained = []
    proposed = []
    if verdict == "unexplained":
        proposed = _proposed(candidates, train, held, taken, e_train, e_held)
        unexplained = [{"summary": locate.describe(mmap1, structure1),
                        "structure": structure1,
                        "size": size1,
                        "why": why1,
                        "cells": locate.significant_cells(mmap1),
                        "candidates": candidates}]

    base_params = recordings[0].params()
    params_out, notes = fitted_params(base_params, final)
    params_out, notes = _command_delay_to_params(params_out, notes, alignment, accepted)
    params_out, notes = ER.to_params(params_out, notes, engine_response)
    header = ["# clutch-gym parameter file written by `clutch-gym diagnose`",
              f"# run_id: {out.run_id}",
              f"# from {len(recordings)} recordings in {Path(recordings_dir).resolve()}",
              f"# verdict: {verdict}; accepted modules: "
              + (", ".join(a["module"] for a in accepted) or "none")]
    header += [f"# note: {n}" for n in notes]
    import tomli_w

    fitted_text = "\n".join(header) + "\n" + tomli_w.dumps(params_out.to_dict())

    for a in accepted:
        if a["module"] == "engine_torque_delay" and "T_e_Nm" in alignment:
            a["params"]["delay_s"]["relative_to_logged_s"] = (
                a["params"]["delay_s"]["value"] + alignment["T_e_Nm"]["delay_s"])
        for g in groups:
            if a["module"] in g["modules"]:
                a["indistinguishable_from"] = [m for m in g["modules"] if m != a["module"]]
                a["experiment"] = g["experiment"]
    result = {
        "run_id": out.run_id,
        "verdict": verdict,
        "located": located,
        "ranked": [_public(r) for r in ranked],
        "accepted": [{"family": a["family"], "module": a["module"],
                      "statement": a["fit"].module.statement(a["fit"].values),
                      "params": a["params"], "score": a["score"],
                      "bootstrap_fraction": a.get("bootstrap_fraction"),
                      "heldout_gain": a.get("heldout_gain"), "round": a["round"],
                      "indistinguishable_from": a.get("indistinguishable_from", []),
                      "experiment": a.get("experiment"),
                      **({"stand_in_checked": a["stand_in_checked"]}
                         if a.get("stand_in_checked") else {}),
                      **({"in_place_of": a["in_place_of"]} if a.get("in_place_of") else {}),
                      **({"practical_size": a["practical_size"]}
                         if a.get("practical_size") else {})}
                     for a in accepted],
        "groups": groups,
        "encompassing": encompassing,
        "later_rounds": [_public(r) for r in later],
        "unexplained": unexplained,
        "proposed": proposed,
        "stand_ins": [{"family": a["family"], "module": a["module"],
                       "statement": a["fit"].module.statement(a["fit"].values),
                       "why": a["stand_in"]} for a in stand_ins],
        "minor": [{"family": a["family"], "module": a["module"],
                   "statement": a["fit"].module.statement(a["fit"].values),
                   "params": a["params"], "score": a["score"],
                   "why_minor": "every parameter within its negligible distance of the "
                                "nominal value (Parameter.negligible)"} for a in minor],
        "practical": {"before": size0, "after": size1,
                      "before_sentence": PR.sentence(size0),
                      "after_sentence": PR.sentence(size1),
                      "matters_before": why0, "matters_after": why1,
                      "thresholds": {"structure_sigma": T.PRACTICAL_STRUCTURE_SIGMA,
                                     "torque_fraction": T.PRACTICAL_TORQUE_FRACTION}},
        "nuisance": {d.name: NU.describe(d, nu, half) for d, nu, half in
                     zip(recs, e1_all.nuisance, e1_all.nuisance_half, strict=True)
                     if d.nu_sigma.any()},
        "nrmse": _nrmse_block(train, held, e0_train, e0_held, e_train, e_held, taken),
        "input_alignment": alignment,
        "engine_response": engine_response,
        "recordings": {"train": [d.name for d in train], "heldout": [d.name for d in held],
                       "split": split_rule, "ignored_files": [str(p.name) for p in others],
                       "long": long_info,
                       "noise_sigma": {d.name: {ch.name: ch.sigma for ch in d.channels}
                                       for d in recs}},
        "structure_after": structure1,
        "fitted_params": "fitted_params.toml",
        "fitted_params_notes": notes,
        "thresholds": {k: getattr(T, k) for k in dir(T) if k.isupper()},
        "warnings": warnings,
        "runtime_s": time.perf_counter() - t_start,
    }
    result["runtime_s"] = time.perf_counter() - t_start

    def report(folder: Path) -> None:
        from .report import write_report

        write_report(folder, result, recs, e0_all, e1_all, mmap0, accepted, plots=plots)

    _write_outputs(out, result, fitted_text, report)
    return result


def _write_outputs(out: OutputFolder, result: dict, fitted_text: str, report) -> None:
    """Every result file into the staging folder, then the folder swapped in (output.py)."""
    folder = out.stage()
    try:
        _atomic_write_text(folder / "fitted_params.toml", fitted_text)
        report(folder)
        _atomic_write_text(folder / "diagnosis.json", json.dumps(_jsonable(result), indent=2))
        out.commit()
    except BaseException:
        out.abandon()
        raise


def _insufficient_excitation(out, recordings, others, warnings, long_info, recordings_dir,
                             t_start) -> dict:
    """The result when no recording excites the driveline: nothing is fitted (segments.py)."""
    import tomli_w

    why = ("no window of any recording shows a gear change, clutch slip with the clutch "
           "closed, speed motion, bearing travel or an engine-torque change: the recordings "
           "cannot tell any candidate physics from the nominal model (record launches, "
           "shifts or tip-ins)")
    n_windows = {r.name: int(excited_windows(r, WINDOW_S)[1].size) for r in recordings}
    result = {
        "run_id": out.run_id,
        "verdict": "insufficient_excitation",
        "why": why,
        "located": {"summary": [why]},
        "ranked": [], "accepted": [], "groups": [], "encompassing": [], "later_rounds": [],
        "unexplained": [],
        "stand_ins": [], "proposed": [], "minor": [], "nuisance": {},
        "nrmse": {"train_before": None, "train_after": None,
                  "heldout_before": None, "heldout_after": None},
        "recordings": {"train": [], "heldout": [], "split": "none: nothing to fit",
                       "ignored_files": [str(p.name) for p in others], "long": long_info,
                       "windows": n_windows, "excited_windows": {r: 0 for r in n_windows}},
        "fitted_params": "fitted_params.toml",
        "fitted_params_notes": [],
        "thresholds": {k: getattr(T, k) for k in dir(T) if k.isupper()},
        "warnings": warnings,
        "runtime_s": time.perf_counter() - t_start,
    }
    header = ["# clutch-gym parameter file written by `clutch-gym diagnose`",
              f"# run_id: {out.run_id}",
              f"# from {len(recordings)} recordings in {Path(recordings_dir).resolve()}",
              "# verdict: insufficient_excitation; the vehicle's own parameters, unchanged"]
    fitted_text = ("\n".join(header) + "\n"
                   + tomli_w.dumps(recordings[0].params().to_dict()))

    def report(folder: Path) -> None:
        lines = ["# Diagnosis report", "", f"Run id: {out.run_id}", "",
                 "**Verdict: insufficient excitation**", "", why, ""]
        lines += [f"> Warning: {w}" for w in warnings]
        lines += ["", f"{len(recordings)} recordings, {sum(n_windows.values())} windows of "
                      f"{WINDOW_S:g} s, none excited. `fitted_params.toml` is the vehicle's "
                      "own parameter file.", ""]
        _atomic_write_text(folder / "report.md", "\n".join(lines))

    _write_outputs(out, result, fitted_text, report)
    return result


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else (None if np.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x
