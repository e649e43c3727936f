"""The proving ground's driver, engine ECU and TCU (all at the 10 ms task rate, reading only
measured signals).

============  ==============================================================================
part          behaviour
============  ==============================================================================
driver        pedal schedule of 3-4 segments per manoeuvre (steps and ramps; tip-in,
              tip-out, some kick-downs to 75-90 %), triggered at fixed times or a random
              delay after the TCU reports lock-up; lifts off progressively above 420 rad/s
ECU           torque request = pedal x full-load + (1 - pedal) x closed-throttle drag (the
              nominal ``physics.engine`` curves), capped by the TCU's torque intervention,
              floored by an idle governor (PI to 100 rad/s), then the nominal envelope
              and rate limit (``physics.engine.engine_torque``); that is the logged estimate
launch TCU    tracks an *engine-speed* target: the target rises from idle towards
              100 + g x pedal (thermal protection lowers it above 200 C of its own facing
              estimate); once the clutch is within 35 rad/s the target follows the clutch
              speed plus a slip reference falling quadratically to 0 over 0.35-0.6 s.
              Clutch torque = ECU torque - J_e d(target)/dt + PI on engine speed; the
              torque -> position map is the TCU's own, temperature-blind table of eq. (4) at
              80 C and 40 rad/s slip from the nominal physics functions; position rate limit
              60 mm/s. Lock-up: slip < 3 rad/s for 3 ticks, then the clutch closes at 30 mm/s
upshift TCU   torque handover (engine torque ramped to 0 in 0.15-0.3 s, clutch capacity
              following 1.5 x torque + 15 N m), clutch open to kiss - 1 mm, gear out,
              neutral (closed throttle), synchroniser, gear in, inertia phase: engine-speed
              target from its speed down to the clutch speed on a raised cosine over
              0.4-0.7 s with the engine torque restored over 0.35 s, lock-up as above
============  ==============================================================================
"""

from __future__ import annotations

import math

import numpy as np

from clutch_gym import layout as L
from clutch_gym.physics.clutch import clutch_torque
from clutch_gym.physics.cushion import kiss_point_mm
from clutch_gym.physics.driveline import engine_inertia
from clutch_gym.physics.engine import engine_torque, full_load_torque, motoring_torque

from .truth import njit

TICK_S = 0.01
KP = 1.2             # N m per rad/s of engine-speed error
KI = 2.4             # N m per (rad/s s)
X_RATE = 60.0        # mm/s, TCU command rate limit
CLOSE_RATE = 30.0    # mm/s, closing after lock-up
LOCK_SLIP = 3.0      # rad/s
REV_CAP = 470.0      # driver lifts off towards this engine speed

# ---- plan (one manoeuvre's set-up) ------------------------------------------------------
(P_KIND, P_DUR, P_T_GO, P_GAIN, P_T_SYNC, P_T_HO, P_W0, P_P0, P_KISS, P_XMAX) = range(10)
N_P = 10
LAUNCH, UPSHIFT = 0, 1

# ---- controller state ------------------------------------------------------------------
(T_PHASE, T_TP0, T_WT, T_I, T_XREF, T_TLIM, T_SLIP0, T_LOCKCNT, T_LOCK_T, T_GOV_I, T_PF,
 T_AC, T_WC1, T_WC2, T_WC3, T_WC4, T_TECU, T_TFCREF, T_TARGET, T_W0, T_SEG, T_SEG_T,
 T_SEG_P0, T_SEG_TGT, T_SEG_RAMP, T_PEDAL, T_DWT, T_PEDAL_EFF) = range(28)
N_T = 28

# pedal segment triggers
AT_TIME, AFTER_LOCK, AFTER_PREVIOUS = 0, 1, 2


def tcu_map(pv_nom: np.ndarray, n: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """The TCU's torque -> position table: eq. (4) from the nominal physics functions at the
    cold reference (80 C facing and cushion) and 40 rad/s slip; temperature-blind."""
    kiss = float(kiss_point_mm(80.0, pv_nom))
    x_max = pv_nom[L.ACTUATOR_STROKE_MAX_MM]
    x = np.linspace(kiss, x_max, n)
    t = np.asarray(clutch_torque(x, 80.0, 80.0, 40.0, pv_nom), dtype=float)
    t = np.maximum.accumulate(t)
    t = t + np.arange(n) * 1e-9  # strictly increasing for the inverse
    return np.ascontiguousarray(t), np.ascontiguousarray(x)


@njit
def _position_for(t_req, tab_t, tab_x):
    if t_req <= 0.0:
        return tab_x[0]
    return np.interp(t_req, tab_t, tab_x)


@njit
def _torque_for(x, tab_t, tab_x):
    if x <= tab_x[0]:
        return 0.0
    return np.interp(x, tab_x, tab_t)


@njit
def _pedal(ts, t, we_m, sched):
    """Advance the pedal schedule to time t; return the pedal the foot applies."""
    seg = int(ts[T_SEG])
    if seg < sched.shape[0]:
        kind = int(sched[seg, 0])
        if kind == AT_TIME:
            t_on = sched[seg, 1]
        elif kind == AFTER_LOCK:
            t_on = ts[T_LOCK_T] + sched[seg, 1]
        else:
            t_on = ts[T_SEG_T] + sched[seg, 1]
        if not np.isnan(t_on) and t >= t_on - 1e-9:
            ts[T_SEG_P0] = ts[T_PEDAL]
            ts[T_SEG_TGT] = sched[seg, 2]
            ts[T_SEG_RAMP] = sched[seg, 3]
            ts[T_SEG_T] = t
            ts[T_SEG] = seg + 1
    if ts[T_SEG] > 0:
        f = min((t - ts[T_SEG_T]) / max(ts[T_SEG_RAMP], 1e-6), 1.0)
        ts[T_PEDAL] = ts[T_SEG_P0] + (ts[T_SEG_TGT] - ts[T_SEG_P0]) * f
    cap = min(max((REV_CAP - we_m) / 50.0, 0.0), 1.0)
    ts[T_PEDAL_EFF] = ts[T_PEDAL] * cap
    return ts[T_PEDAL_EFF]


@njit
def _ecu(ts, pedal, we_m, limit, pv):
    """Engine ECU: pedal map, idle governor, TCU intervention, nominal envelope."""
    t_drv = pedal * full_load_torque(we_m, pv) + (1.0 - pedal) * motoring_torque(we_m, pv)
    err = pv[L.ENGINE_IDLE_SPEED_RAD_S] - we_m
    gi = min(max(ts[T_GOV_I] + 10.0 * err * TICK_S, 0.0), 45.0)
    ts[T_GOV_I] = gi
    cmd = max(min(t_drv, limit), gi + 2.0 * err)
    t = engine_torque(cmd, ts[T_TECU], we_m, TICK_S, pv)
    ts[T_TECU] = t
    return t


@njit
def _clutch_accel(ts, wc_m):
    """The TCU's clutch-speed derivative estimate (40 ms difference, 50 ms low-pass)."""
    raw = (wc_m - ts[T_WC4]) / (4.0 * TICK_S)
    ts[T_WC4] = ts[T_WC3]
    ts[T_WC3] = ts[T_WC2]
    ts[T_WC2] = ts[T_WC1]
    ts[T_WC1] = wc_m
    ts[T_AC] += (raw - ts[T_AC]) * (TICK_S / 0.05)
    return ts[T_AC]


@njit
def _speed_control(ts, we_m, wt, dwt, t_ecu_est, j_e):
    """Clutch torque that holds the engine on its speed target (feedforward + PI)."""
    e = we_m - wt
    t = t_ecu_est - j_e * dwt + KP * e + ts[T_I]
    if 0.0 < t < 320.0 or (t <= 0.0 and e > 0.0) or (t >= 320.0 and e < 0.0):
        ts[T_I] += KI * e * TICK_S
    return min(max(t, 0.0), 320.0)


@njit
def _move(ts, x_target, rate):
    x = ts[T_XREF]
    step = rate * TICK_S
    ts[T_XREF] = min(max(x_target, x - step), x + step)


@njit
def _lock_check(ts, we_m, wc_m):
    if abs(we_m - wc_m) < LOCK_SLIP:
        ts[T_LOCKCNT] += 1.0
    else:
        ts[T_LOCKCNT] = 0.0
    return ts[T_LOCKCNT] >= 3.0


@njit
def _enter(ts, phase, t):
    ts[T_PHASE] = phase
    ts[T_TP0] = t


@njit
def controller_init(ts, plan, t_ecu0):
    ts[:] = 0.0
    ts[T_LOCK_T] = np.nan
    ts[T_TECU] = t_ecu0
    ts[T_GOV_I] = t_ecu0 if plan[P_KIND] == LAUNCH else 0.0
    ts[T_WC1] = ts[T_WC2] = ts[T_WC3] = ts[T_WC4] = 0.0
    if plan[P_KIND] == LAUNCH:
        ts[T_XREF] = plan[P_KISS] - 0.3
        ts[T_TARGET] = 1.0
    else:
        ts[T_XREF] = plan[P_XMAX]
        ts[T_TARGET] = 1.0
        ts[T_PEDAL] = plan[P_P0]
        ts[T_WC1] = ts[T_WC2] = ts[T_WC3] = ts[T_WC4] = plan[P_W0]
    ts[T_TLIM] = 1e9


@njit
def controller_tick(ts, t, we_m, wc_m, theta_est, gear, plan, sched, tab_t, tab_x, pv):
    """One 10 ms task of driver, ECU and TCU; leaves the commands in ``ts`` (T_XREF,
    T_TECU, T_TARGET, T_PEDAL)."""
    j_e = engine_inertia(pv)
    pedal = _pedal(ts, t, we_m, sched)
    t_est = ts[T_TECU]            # the ECU torque the TCU got over CAN (last task's)
    ac = _clutch_accel(ts, wc_m)
    ts[T_PF] += (pedal - ts[T_PF]) * (TICK_S / 0.2)
    phase = int(ts[T_PHASE])
    tp = t - ts[T_TP0]
    limit = 1e9
    if plan[P_KIND] == LAUNCH:
        if phase == 0:                                    # wait, clutch just open
            ts[T_XREF] = plan[P_KISS] - 0.3
            ts[T_TFCREF] = 0.0
            if pedal > 0.03:
                _enter(ts, 1, t)
                ts[T_WT] = we_m
                ts[T_I] = 0.0
        elif phase == 1 or phase == 2:
            if phase == 1:                                # engine-speed target rises
                prot = 1.0 - 0.25 * min(max((theta_est - 200.0) / 120.0, 0.0), 1.0)
                w_l = 100.0 + plan[P_GAIN] * ts[T_PF] * prot
                dwt = (w_l - ts[T_WT]) / 0.3
                ts[T_WT] += dwt * TICK_S
                wt = ts[T_WT]
                if wc_m >= wt - 35.0:
                    _enter(ts, 2, t)
                    ts[T_SLIP0] = max(wt - wc_m, 0.0)
            else:                                         # target follows the clutch
                f = max(1.0 - tp / plan[P_T_SYNC], 0.0)
                s_ref = ts[T_SLIP0] * f * f
                dwt = ac - 2.0 * ts[T_SLIP0] * f / plan[P_T_SYNC]
                wt = wc_m + s_ref
                ts[T_WT] = wt
                locked = _lock_check(ts, we_m, wc_m)
                if (tp >= 0.8 * plan[P_T_SYNC] and locked) or tp > plan[P_T_SYNC] + 2.0:
                    _enter(ts, 3, t)
                    ts[T_LOCK_T] = t
            ts[T_DWT] = dwt
            if int(ts[T_PHASE]) < 3:
                t_req = _speed_control(ts, we_m, wt, dwt, t_est, j_e)
                ts[T_TFCREF] = t_req
                _move(ts, _position_for(t_req, tab_t, tab_x), X_RATE)
        if int(ts[T_PHASE]) == 3:                         # close after lock-up
            _move(ts, plan[P_XMAX], CLOSE_RATE)
            ts[T_TFCREF] = _torque_for(ts[T_XREF], tab_t, tab_x)
            if ts[T_XREF] >= plan[P_XMAX]:
                _enter(ts, 4, t)
        elif int(ts[T_PHASE]) == 4:
            ts[T_XREF] = plan[P_XMAX]
            ts[T_TFCREF] = _torque_for(ts[T_XREF], tab_t, tab_x)
    else:
        if phase == 0:                                    # driving in 1st
            ts[T_XREF] = plan[P_XMAX]
            ts[T_TFCREF] = _torque_for(ts[T_XREF], tab_t, tab_x)
            if t >= plan[P_T_GO] - 1e-9:
                _enter(ts, 1, t)
                ts[T_TLIM] = max(t_est, 0.0)
                ts[T_W0] = max(t_est, 0.0)
                phase = 1
                tp = 0.0
        if phase == 1:                                    # torque handover
            limit = ts[T_W0] * max(1.0 - tp / plan[P_T_HO], 0.0)
            t_c = 1.5 * max(t_est, 0.0) + 15.0
            x_c = min(ts[T_XREF], _position_for(t_c, tab_t, tab_x))
            _move(ts, x_c, X_RATE)
            ts[T_TFCREF] = t_c
            if tp >= plan[P_T_HO] - 1e-9:
                _enter(ts, 2, t)
                ts[T_TARGET] = 2.0
        elif phase == 2 or phase == 3:                    # open, gear out, neutral, sync
            limit = 0.0 if gear > 0 else -50.0
            _move(ts, plan[P_KISS] - 1.0, X_RATE)
            ts[T_TFCREF] = 0.0
            if phase == 2 and gear == 0:
                _enter(ts, 3, t)
            if phase == 3 and gear == 2:
                _enter(ts, 4, t)
                ts[T_SLIP0] = max(we_m - wc_m, 0.0)
                ts[T_I] = 0.0
                # the synchroniser's transient is not the vehicle's acceleration
                ts[T_AC] = 0.0
                ts[T_WC1] = ts[T_WC2] = ts[T_WC3] = ts[T_WC4] = wc_m
                ts[T_LOCKCNT] = 0.0
                tp = 0.0
                limit = 0.0
        if int(ts[T_PHASE]) == 4:                         # inertia phase
            # engine torque back once the clutch has travelled to its kiss point
            limit = 250.0 * min(max((tp - 0.1) / 0.35, 0.0), 1.0)
            ac = ts[T_AC]
            tin = plan[P_T_SYNC]
            f = min(tp / tin, 1.0)
            wt = wc_m + ts[T_SLIP0] * 0.5 * (1.0 + math.cos(math.pi * f))
            dwt = ac - (ts[T_SLIP0] * 0.5 * math.pi / tin * math.sin(math.pi * f)
                        if f < 1.0 else 0.0)
            ts[T_WT] = wt
            ts[T_DWT] = dwt
            t_req = _speed_control(ts, we_m, wt, dwt, t_est, j_e)
            ts[T_TFCREF] = t_req
            _move(ts, _position_for(t_req, tab_t, tab_x), X_RATE)
            locked = _lock_check(ts, we_m, wc_m)
            if (tp >= tin and locked) or tp > tin + 1.5:
                _enter(ts, 5, t)
                ts[T_LOCK_T] = t
        elif int(ts[T_PHASE]) == 5:                       # close after lock-up
            _move(ts, plan[P_XMAX], CLOSE_RATE)
            ts[T_TFCREF] = _torque_for(ts[T_XREF], tab_t, tab_x)
            if ts[T_XREF] >= plan[P_XMAX]:
                _enter(ts, 6, t)
        elif int(ts[T_PHASE]) == 6:
            ts[T_XREF] = plan[P_XMAX]
            ts[T_TFCREF] = _torque_for(ts[T_XREF], tab_t, tab_x)
    _ecu(ts, pedal, we_m, limit, pv)


# --------------------------------------------------------------------------------------
# Manoeuvre plans (Python, seeded)
# --------------------------------------------------------------------------------------


def _pedal_events(rng: np.random.Generator, p1: float, kick: bool) -> list[list[float]]:
    """2-3 random pedal events after lock-up: tip-out, tip-in, ramps, an optional kick-down."""
    events = []
    first = "kick" if kick else ("tipout" if rng.random() < 0.6 else "tipin")
    kinds = [first]
    kinds.append("tipin" if first == "tipout" else "tipout")
    if rng.random() < 0.6:
        kinds.append("tipout" if kinds[-1] == "tipin" else "tipin")
    for j, kind in enumerate(kinds):
        trig = AFTER_LOCK if j == 0 else AFTER_PREVIOUS
        delay = rng.uniform(0.6, 1.4) if j == 0 else rng.uniform(0.8, 1.6)
        if kind == "kick":
            events.append([trig, delay, rng.uniform(0.75, 0.9), rng.uniform(0.05, 0.2)])
            # the kick-down is short: the driver backs off after 0.6-1.0 s
            events.append([AFTER_PREVIOUS, rng.uniform(0.6, 1.0), rng.uniform(0.2, 0.35),
                           rng.uniform(0.1, 0.3)])
        elif kind == "tipout":
            events.append([trig, delay, rng.uniform(0.0, 0.05), rng.uniform(0.04, 0.15)])
        else:
            step = rng.random() < 0.5
            events.append([trig, delay, rng.uniform(0.18, 0.45),
                           rng.uniform(0.03, 0.08) if step else rng.uniform(0.25, 0.6)])
    return events


def launch_plan(rng: np.random.Generator, theta_cm0: float, kick: bool, pv_nom: np.ndarray):
    """(plan, pedal schedule, duration) of a launch from standstill."""
    hot = theta_cm0 > 270.0
    p1 = rng.uniform(0.28, 0.4) if hot else rng.uniform(0.3, 0.55)
    t_go = rng.uniform(0.3, 0.8)
    plan = np.zeros(N_P)
    plan[P_KIND] = LAUNCH
    plan[P_DUR] = round(rng.uniform(6.5, 9.0), 2)
    plan[P_T_GO] = round(t_go, 2)
    plan[P_GAIN] = rng.uniform(180.0, 220.0)
    plan[P_T_SYNC] = rng.uniform(0.35, 0.6)
    plan[P_W0] = pv_nom[L.ENGINE_IDLE_SPEED_RAD_S]
    plan[P_KISS] = float(kiss_point_mm(80.0, pv_nom))
    plan[P_XMAX] = pv_nom[L.ACTUATOR_STROKE_MAX_MM]
    sched = [[AT_TIME, plan[P_T_GO], p1, rng.uniform(0.05, 0.4)]]
    sched += _pedal_events(rng, p1, kick)
    return plan, np.ascontiguousarray(np.array(sched, dtype=float))


def upshift_plan(rng: np.random.Generator, kick: bool, pv_nom: np.ndarray):
    """(plan, pedal schedule) of a 1st -> 2nd upshift from a locked 1st gear."""
    plan = np.zeros(N_P)
    plan[P_KIND] = UPSHIFT
    plan[P_DUR] = round(rng.uniform(6.0, 8.5), 2)
    plan[P_T_GO] = round(rng.uniform(0.6, 1.2), 2)
    plan[P_GAIN] = 0.0
    plan[P_T_SYNC] = rng.uniform(0.4, 0.7)
    plan[P_T_HO] = rng.uniform(0.15, 0.3)
    plan[P_W0] = rng.uniform(300.0, 335.0)
    plan[P_P0] = rng.uniform(0.22, 0.4)
    plan[P_KISS] = float(kiss_point_mm(80.0, pv_nom))
    plan[P_XMAX] = pv_nom[L.ACTUATOR_STROKE_MAX_MM]
    sched = [[AT_TIME, 0.0, plan[P_P0], 0.01]]
    sched += _pedal_events(rng, plan[P_P0], kick)
    return plan, np.ascontiguousarray(np.array(sched, dtype=float))


def initial_engine_torque(plan: np.ndarray, pv_nom: np.ndarray) -> float:
    """The ECU torque before t = 0: idle governor at idle, or the pedal map in 1st."""
    w = plan[P_W0]
    if plan[P_KIND] == LAUNCH:
        # the ECU torque is net of the engine's own drag: at idle it only balances b_e w
        return float(pv_nom[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * w)
    p = plan[P_P0]
    return float(p * full_load_torque(w, pv_nom) + (1 - p) * motoring_torque(w, pv_nom))

