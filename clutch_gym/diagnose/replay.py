"""Replay the simulator on a recording's measured inputs (diagnosis step 1).

The replay feeds the recorded engine torque, throwout-bearing position (or its command) and
gear into the plant's own driveline integrator (:func:`clutch_gym.plant._substep`, the same
stick/slip, synchroniser and eq. 4 code the environments run), so a mismatch found here is a
mismatch of the environments' physics. It runs

* **free**: initialised once from the first samples, then open loop to the end; and
* **windowed** (multiple shooting): re-initialised from the measured speeds at the start of
  every window (0.5 s by default), so an error does not accumulate past one window and the
  residual stays local in time, mode and operating region.

Candidate physics modules (``library.py``) act through the packed parameter row ``pv`` (the
environments' own parameters) and through a short correction vector ``cv`` for the effects the
plant does not represent: a linear fade onset, an engine-torque delay (between the ECU's
report and the crank), an actuator dead time and play on the recorded command (the
vehicle-fidelity plant's :func:`~clutch_gym.physics.actuator.play_operator`), the switch to
the vehicle-fidelity plant's compliant driveline (:func:`clutch_gym.plant._substep_compliant`:
clutch-disc damper and half-shafts, whose parameters are the file's ``compliance`` section),
and speed-sensor gains; and through the
per-run nuisance slots (initial facing temperature offset, the facing's share of the slip
heat, and whether the facing temperature is pulled towards its log or is a state of the heat
balance alone, ``nuisance.py``). With ``cv`` at
:data:`NEUTRAL` and ``pv`` from the vehicle's file the replay *is* the nominal simulator.

Output columns (:data:`OUT_NAMES`): the two speeds as the sensors would read them, the
bearing position the actuator model predicts from the command, the position the clutch was
driven with, lock state, clutch torque and facing temperature.
"""

from __future__ import annotations

import numpy as np

from clutch_gym import layout as L
from clutch_gym import plant as P
from clutch_gym._jit import njit
from clutch_gym.physics.actuator import actuator_step, lag_step, play_operator
from clutch_gym.physics.driveline import (
    engine_inertia,
    locked_shaft_torque,
    primary_side_inertia,
    road_load_torque,
    total_ratio,
)
from clutch_gym.physics.engine import delivered_torque, full_load_torque
from clutch_gym.physics.friction import temperature_factor
from clutch_gym.physics.thermal import (
    cushion_steady_state_C,
    cushion_temperature_step,
    facing_temperature_step,
)

# ---- correction vector: effects beyond the plant's parameter set ---------------------
CV_NAMES = (
    "fade_slope_per_100K",      # extra mu loss per 100 K above the onset (linear hinge), -
    "fade_onset_C",             # onset of that extra fade, C
    "engine_delay_s",           # delivered torque lags the recorded torque by this, s
    "actuator_dead_time_s",     # bearing follows the command delayed by this, s
    "actuator_play_mm",         # width of a play (backlash) operator on the command, mm
    "shaft_stiffness_Nm_rad",   # > 0: the compliant driveline is on (pv holds k and c)
    "shaft_damping_Nms_rad",    # the drive shafts' damping the module fitted, N m s/rad
    "omega_c_sensor_gain",      # relative error of the clutch-speed sensor, -
    "omega_e_sensor_gain",      # relative error of the engine-speed sensor, -
    "theta_cm0_offset_C",       # per-run nuisance: initial facing temperature offset, C
    "heat_share_change",        # per-run nuisance: facing's share of the slip heat x (1 + .)
    "theta_cm_fusion_s",        # time constant pulling the facing temperature to its log, s
    "speed_reading_average",    # sensor chain: 0 = speeds read at the sample instant, 1 = the
    #                             mean over the sample period before it (tooth-period timing)
    "linkage_time_constant_s",  # the clamp follows the measured bearing position through a
    "linkage_play_mm",          # linkage with this lag (s) and play (mm): hydraulics/cable
    #                             between the position sensor and the release bearing
    "engine_lag_s",             # delivered torque follows the recorded torque through a
    #                             first-order lag with this time constant, s
    # proposed corrections for physics outside the library (library.PROPOSED; never accepted)
    "open_drag_Nm",             # drag across the open clutch, engine -> clutch shaft, N m
    "open_drag_slope_Nm",       # ... growing by this per 100 rad/s of slip, N m
    "droop_Nm",                 # full-load torque short of the logged by this per 100 rad/s
    #                             above the onset, at full load
    "droop_onset_rad_s",        # engine speed the droop starts at, rad/s
    "droop_from_load",          # load (T_e / full load) the droop starts at, ramping to 1
    "ripple_amplitude",         # clutch torque x (1 + a cos(k angle + phase + offset))
    "ripple_offset_rad",        # ... the campaign's phase offset, rad
    "ripple_order",             # ... k, per revolution of the angle
    "ripple_angle",             # ... 0: the clutch disc's angle, 1: the slip angle (from
    #                             the measured speeds, integrated over the recording)
    "ripple_phase_rad",         # ... the recording's own phase (its disc's angle at t = 0)
)
N_CV = len(CV_NAMES)
(CV_FADE_SLOPE, CV_FADE_ONSET, CV_ENGINE_DELAY, CV_ACT_DEAD_TIME, CV_ACT_PLAY, CV_SHAFT_K,
 CV_SHAFT_C, CV_WC_GAIN, CV_WE_GAIN, CV_THETA_CM0_OFFSET, CV_HEAT_SHARE,
 CV_THETA_FUSION, CV_SPEED_AVERAGE, CV_LINK_TAU, CV_LINK_PLAY, CV_ENGINE_LAG,
 CV_DRAG, CV_DRAG_SLOPE, CV_DROOP, CV_DROOP_ONSET, CV_DROOP_FROM_LOAD, CV_RIPPLE_AMP,
 CV_RIPPLE_OFFSET, CV_RIPPLE_ORDER, CV_RIPPLE_ANGLE, CV_RIPPLE_PHASE) = range(N_CV)

OUT_NAMES = ("omega_e", "omega_c", "x_to_model", "x_to_used", "locked", "T_fc", "theta_cm")
N_OUT = len(OUT_NAMES)
(O_WE, O_WC, O_X_MODEL, O_X_USED, O_LOCKED, O_TFC, O_THETA_CM) = range(N_OUT)

#: Time constant with which the replay's temperatures follow logged temperature estimates,
#: s (assumption: TCU estimates update every 0.5-2.6 s with ~1 C noise; 5 s averages
#: several updates yet corrects a heat-balance drift within a launch)
TEMPERATURE_FUSION_S = 5.0

#: |omega_e - omega_c| below which a (re-)initialised clutch starts locked, rad/s: a few
#: sensor-noise sigmas of the slip (assumption; a recording's noise floor is ~0.1-0.5 rad/s)
LOCK_TOLERANCE_RAD_S = 1.5

NEUTRAL = np.array([0.0, 250.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                    TEMPERATURE_FUSION_S, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                    0.0, 0.0, 0.0, 0.0, 0.0])
#: ``cv[CV_THETA_FUSION]`` that switches the pull to the log off: the facing temperature is
#: then a state of the heat balance (per-run nuisance estimation, ``nuisance.py``)
NO_FUSION = np.inf


@njit
def _held_at(t, y, tq, width, hint):
    """A zero-order-held signal (samples t, y) averaged over [tq - width/2, tq + width/2].

    Piecewise-constant signals (an ECU torque, a command) are held between samples; the
    short average makes the value continuous in a delay, so a fitted dead time has a
    gradient, and equals the plain hold when the interval lies inside one sample period.
    Returns (value, hint) with ``hint`` the sample index to start the next search from.
    """
    n = t.shape[0]
    a = tq - 0.5 * width
    b = tq + 0.5 * width
    i = hint
    while i < n - 1 and t[i + 1] <= a:
        i += 1
    while i > 0 and t[i] > a:
        i -= 1
    if i >= n - 1 or t[i + 1] >= b or a < t[0]:
        return y[i], i
    w = (t[i + 1] - a) / (b - a)
    return w * y[i] + (1.0 - w) * y[i + 1], i


@njit
def fade_extra(theta_cm, cv):
    """Extra fade factor of the linear-hinge module: 1 - slope * max(theta - onset, 0) / 100."""
    f = 1.0 - cv[CV_FADE_SLOPE] * max(theta_cm - cv[CV_FADE_ONSET], 0.0) / 100.0
    return min(max(f, 0.0), 2.0)


@njit
def droop_torque(te, omega_e, cv, pv):
    """The delivered torque's shortfall of a full-load droop (proposed correction,
    ``library.PROPOSED``): ``cv[CV_DROOP]`` N m per 100 rad/s above ``cv[CV_DROOP_ONSET]``
    at full load, ramping in from the load ``cv[CV_DROOP_FROM_LOAD]`` (a full-load curve's
    error: nothing at part load), N m."""
    full = full_load_torque(omega_e, pv)
    start = cv[CV_DROOP_FROM_LOAD]
    if te <= 0.0 or full <= 1.0 or start >= 1.0:
        return 0.0
    weight = min(max((te / full - start) / (1.0 - start), 0.0), 1.0)
    return cv[CV_DROOP] * max(omega_e - cv[CV_DROOP_ONSET], 0.0) / 100.0 * weight


@njit
def ripple_factor(angle, cv):
    """The clutch torque's factor of an order ripple (proposed correction,
    ``library.proposed_ripple``): 1 + a cos(k angle + phase + offset)."""
    return 1.0 + cv[CV_RIPPLE_AMP] * np.cos(cv[CV_RIPPLE_ORDER] * angle + cv[CV_RIPPLE_PHASE]
                                            + cv[CV_RIPPLE_OFFSET])


@njit
def open_drag_step(s, cv, pv, h):
    """A drag across the open clutch over h seconds (proposed correction,
    ``library.PROPOSED``): d0 + d1 |slip| / 100 N m from the engine to the clutch shaft, in
    the direction of slip. In neutral the primary shaft takes it; in gear the vehicle behind
    the shaft does, a negligible speed change there. Applied after the substep (operator
    splitting), limited so that it never reverses the slip."""
    slip = s[P.OMEGA_E] - s[P.OMEGA_C]
    torque = max(cv[CV_DRAG] + cv[CV_DRAG_SLOPE] * abs(slip) / 100.0, 0.0)
    if slip == 0.0 or torque == 0.0:
        return
    j_e = engine_inertia(pv)
    j_c = primary_side_inertia(pv) if s[P.GEAR] < 0.5 else np.inf
    closing = torque * h * (1.0 / j_e + 1.0 / j_c)
    if closing > abs(slip):
        torque *= abs(slip) / closing
    sign = 1.0 if slip > 0.0 else -1.0
    s[P.OMEGA_E] -= sign * torque * h / j_e
    if s[P.GEAR] < 0.5:
        s[P.OMEGA_C] += sign * torque * h / j_c


@njit
def replay(pv, cv, t, te, x_meas, x_ref, gear, next_gear, neutral_elapsed, theta_cm_in,
           theta_cs_in, theta_a, theta_cm0, theta_cs0, we_init, wc_init, x_init, window_start,
           n_sub, out):
    """Replay one recording; fills ``out`` (n, N_OUT). NaN arrays mark missing channels.

    ``we_init`` / ``wc_init`` / ``x_init`` are the (smoothed) measured speeds and position
    used to (re-)initialise at the samples flagged in ``window_start`` (sample 0 must be
    flagged; the actuator model starts from ``x_init[0]`` and then runs free).
    """
    n = t.shape[0]
    has_x = not np.isnan(x_meas[0])
    has_ref = not np.isnan(x_ref[0])
    has_cm = not np.isnan(theta_cm_in[0])
    has_cs = not np.isnan(theta_cs_in[0])
    s = np.zeros(P.N_STATE)
    s[P.THETA_A] = theta_a
    s[P.GEAR_OUT_TIME] = np.nan
    s[P.GEAR_IN_TIME] = np.nan
    theta_cm = theta_cm0 + cv[CV_THETA_CM0_OFFSET]
    # an unknown cushion temperature (NaN) starts where eq. (3) settles it for the facings'
    # initial temperature: its time constant is seconds, so it has followed their history
    theta_cs = theta_cs0 if not np.isnan(theta_cs0) else cushion_steady_state_C(
        theta_cm, theta_a, pv)
    heat_scale = 1.0 + cv[CV_HEAT_SHARE]
    fusion = min(max(cv[CV_THETA_FUSION], 1e-9), 1e300)
    x_model = x_meas[0] if has_x else (x_ref[0] if has_ref else 0.0)
    y_play = x_model
    # the linkage behind a logged position (module actuator_linkage): play, then a lag
    linkage = has_x and (cv[CV_LINK_TAU] > 0.0 or cv[CV_LINK_PLAY] > 0.0)
    y_link = x_meas[0] if has_x else 0.0
    x_link = y_link
    # the engine's torque lag (module engine_torque_lag): a state across window restarts
    te_lag = te[0]
    k_shaft = cv[CV_SHAFT_K]     # > 0: the drive_shaft module is on (pv holds k and c)
    drag = cv[CV_DRAG] != 0.0 or cv[CV_DRAG_SLOPE] != 0.0
    ripple = cv[CV_RIPPLE_AMP] != 0.0
    angle = 0.0       # the ripple's angle at sample k, from the measured speeds
    w_angle = 0.0
    we_gain = 1.0 + cv[CV_WE_GAIN]
    wc_gain = 1.0 + cv[CV_WC_GAIN]
    hint_te = 0
    hint_ref = 0
    we_mean = 0.0
    wc_mean = 0.0
    for k in range(n):
        g = gear[k]
        if window_start[k]:
            # the shaft's twist rate is a hidden state: keep the model's across the restart
            rel = 0.0
            if k_shaft > 0.0 and k > 0 and s[P.GEAR] > 0.5 and g > 0:
                rel = s[P.OMEGA_C] / total_ratio(int(s[P.GEAR]), pv) - s[P.OMEGA_W]
            s[P.OMEGA_E] = we_init[k] / we_gain
            s[P.OMEGA_C] = wc_init[k] / wc_gain
            s[P.GEAR] = g
            s[P.TARGET_GEAR] = g if g > 0 else next_gear[k]
            s[P.NEUTRAL_TIME] = neutral_elapsed[k]
            if g > 0:
                s[P.OMEGA_W] = s[P.OMEGA_C] / total_ratio(g, pv) - rel
            elif k == 0:
                s[P.OMEGA_W] = 0.0
            s[P.LOCKED] = 0.0
            if g > 0 and abs(s[P.OMEGA_E] - s[P.OMEGA_C]) < LOCK_TOLERANCE_RAD_S:
                j_e = engine_inertia(pv)
                j_c = primary_side_inertia(pv)
                merged = (j_e * s[P.OMEGA_E] + j_c * s[P.OMEGA_C]) / (j_e + j_c)
                s[P.OMEGA_E] = merged
                s[P.OMEGA_C] = merged
                s[P.LOCKED] = 1.0
            if k == 0 and k_shaft > 0.0 and g > 0:
                # a recording that starts in gear starts with its shafts carrying the torque:
                # locked, the share of the engine's that drives the wheels; slipping, the road
                # load (untwisted, the model would ring where the car does not)
                ratio = total_ratio(g, pv)
                t_road = road_load_torque(s[P.OMEGA_W], pv)
                t_shaft = t_road
                if s[P.LOCKED] > 0.5:
                    net = delivered_torque(te[0], pv) - (
                        pv[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD]
                        + pv[L.DRIVELINE_GEARBOX_DAMPING_NMS_RAD]) * s[P.OMEGA_E]
                    t_shaft = locked_shaft_torque(net, t_road, ratio, pv)
                P.set_twist_for_torque(s, t_shaft, ratio, pv)
            if has_x and k == 0:
                # the actuator model is a stable filter of the command: it runs free (a
                # restart from the noisy measurement would only add a decaying error)
                x_model = x_init[k]
                y_play = x_model
                y_link = x_model
                x_link = x_model
        elif g != int(s[P.GEAR]):
            if g == 0:                          # gear out: primary shaft free
                s[P.GEAR] = 0.0
                s[P.TARGET_GEAR] = next_gear[k]
                s[P.NEUTRAL_TIME] = 0.0
                s[P.PHI_DAMPER] = 0.0
                s[P.PHI_SHAFT] = 0.0
            else:                               # gear in: the synchroniser matched speeds
                s[P.GEAR] = g
                s[P.TARGET_GEAR] = g
                s[P.OMEGA_C] = s[P.OMEGA_W] * total_ratio(g, pv)
                s[P.LOCKED] = 0.0
        s[P.THETA_CM] = theta_cm
        s[P.THETA_CS] = theta_cs
        # a speed sensor that times teeth reads the mean speed of the period before the
        # sample (blend weight cv[CV_SPEED_AVERAGE]); after a restart only the instant is known
        w_avg = cv[CV_SPEED_AVERAGE] if (k > 0 and not window_start[k]) else 0.0
        out[k, O_WE] = ((1.0 - w_avg) * s[P.OMEGA_E] + w_avg * we_mean) * we_gain
        out[k, O_WC] = ((1.0 - w_avg) * s[P.OMEGA_C] + w_avg * wc_mean) * wc_gain
        out[k, O_X_MODEL] = x_model
        out[k, O_LOCKED] = s[P.LOCKED]
        out[k, O_TFC] = s[P.T_FC]
        out[k, O_THETA_CM] = s[P.THETA_CM]
        if k == n - 1:
            out[k, O_X_USED] = x_meas[k] if has_x else x_model
            break
        dt = t[k + 1] - t[k]
        h = dt / n_sub
        fade = temperature_factor(s[P.THETA_CM], pv) * fade_extra(s[P.THETA_CM], cv)
        if ripple:
            # the measured speed that turns the ripple's angle over this sample period
            w_angle = wc_init[k] if cv[CV_RIPPLE_ANGLE] < 0.5 else we_init[k] - wc_init[k]
        friction_work = 0.0
        x_used_mean = 0.0
        we_mean = 0.0
        wc_mean = 0.0
        for j in range(n_sub):
            t_mid = t[k] + (j + 0.5) * h
            # engine torque and bearing command are held between samples (an ECU value and a
            # command are piecewise constant); the measured position is interpolated
            te_j, hint_te = _held_at(t, te, t_mid - cv[CV_ENGINE_DELAY], h, hint_te)
            if cv[CV_ENGINE_LAG] > 0.0:
                te_lag = lag_step(te_lag, te_j, h, cv[CV_ENGINE_LAG])
                te_j = te_lag
            t_crank = delivered_torque(te_j, pv)
            if cv[CV_DROOP] != 0.0:
                t_crank -= droop_torque(te_j, s[P.OMEGA_E], cv, pv)
            # the actuator model runs on the command (dead time, play, first-order lag)
            if has_ref:
                ref, hint_ref = _held_at(t, x_ref, t_mid - cv[CV_ACT_DEAD_TIME], h, hint_ref)
                y_play = play_operator(y_play, ref, cv[CV_ACT_PLAY])
                x_model = actuator_step(x_model, y_play, h, pv)
            if has_x:
                w = (j + 0.5) / n_sub
                s[P.X_TO] = x_meas[k] + w * (x_meas[k + 1] - x_meas[k])
                if linkage:
                    y_link = play_operator(y_link, s[P.X_TO], cv[CV_LINK_PLAY])
                    x_link = lag_step(x_link, y_link, h, cv[CV_LINK_TAU])
                    s[P.X_TO] = x_link
            else:
                s[P.X_TO] = x_model
            x_used_mean += s[P.X_TO] / n_sub
            slip_before = s[P.OMEGA_E] - s[P.OMEGA_C]
            friction = fade
            if ripple:
                friction = fade * ripple_factor(angle + w_angle * (j + 0.5) * h, cv)
            if k_shaft > 0.0 and s[P.GEAR] > 0.5:
                # the vehicle-fidelity plant's own compliant driveline (damper and shafts)
                P._substep_compliant(s, pv, t_crank, friction, h)
            else:
                P._substep(s, pv, t_crank, friction, h)
            friction_work += abs(s[P.T_FC]) * abs(
                0.5 * (slip_before + s[P.OMEGA_E] - s[P.OMEGA_C])) * h
            if drag and s[P.LOCKED] < 0.5 and s[P.T_FC] == 0.0:
                open_drag_step(s, cv, pv, h)
            we_mean += s[P.OMEGA_E] / n_sub
            wc_mean += s[P.OMEGA_C] / n_sub
            if s[P.GEAR] < 0.5:
                s[P.NEUTRAL_TIME] += h
            elif s[P.OMEGA_W] < 0.0:
                # launches and shifts drive forwards: at rest the brakes (hill hold) keep a
                # vehicle on a grade from rolling back
                s[P.OMEGA_W] = 0.0
                s[P.OMEGA_C] = max(s[P.OMEGA_C], 0.0)
        out[k, O_X_USED] = x_used_mean
        if ripple:
            angle += w_angle * dt
        # temperatures: the heat balances on the replay's own slip power, pulled towards
        # the logged estimates (complementary filter): a noisy, lagging TCU estimate must not
        # put its noise into a steep fade curve, and the balance must not drift away
        theta_cm = facing_temperature_step(theta_cm, theta_a, heat_scale * friction_work / dt,
                                           dt, pv)
        theta_cs = cushion_temperature_step(theta_cs, s[P.THETA_CM], theta_a, dt, pv)
        if has_cm:
            theta_cm += min(dt / fusion, 1.0) * (theta_cm_in[k + 1] - theta_cm)
        if has_cs:
            theta_cs += min(dt / TEMPERATURE_FUSION_S, 1.0) * (theta_cs_in[k + 1] - theta_cs)
