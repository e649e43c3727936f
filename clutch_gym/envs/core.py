"""Shared core of the single and the vector environment: one compiled step for N vehicles.

The action mapping, the plant step, the phase logic, reward, constraint signals, metrics and
the observation are computed for all N vehicles in one compiled call, so the single env
(N = 1) and the vector env are the same code. Everything tabulated in the docstring of
:mod:`clutch_gym.envs.clutch_env` is implemented here.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import numba
import numpy as np

from clutch_gym import layout as L
from clutch_gym import plant as P
from clutch_gym._jit import njit, njit_batch
from clutch_gym.comfort import (
    BANDPASS,
    SHUFFLE_WINDOW_S,
    WD_HIGHPASS,
    WD_TRANSITION,
    biquad_step,
    filter_coefficients,
)
from clutch_gym.params import ClutchParams, load_params, pack
from clutch_gym.scenarios import (
    MANOEUVRES,
    VehicleRandomization,
    check_temperatures,
    ramp_origin,
    resolve_temperatures,
    sample_temperatures,
    setpoints,
    upshift_request_time,
)
from clutch_gym.tcu import nominal_torque, position_for_torque

# ---- phases ---------------------------------------------------------------------------
LAUNCH, ENGAGED, OPENING, SYNC, CLOSING = 0, 1, 2, 3, 4
PHASE_NAMES = ("launch", "engaged", "opening", "synchronising", "closing")

# ---- observation ----------------------------------------------------------------------
OBS_NAMES = (
    "omega_e_rad_s", "omega_c_rad_s", "slip_rad_s", "omega_e_sp_rad_s", "omega_c_sp_rad_s",
    "vehicle_speed_m_s", "x_to_mm", "x_to_ref_mm", "T_e_Nm", "prev_action_engine",
    "prev_action_clutch", "gear", "phase", "time_in_phase_s", "theta_cm_C", "theta_cs_C",
)
N_OBS_BASE = 14  # without the two temperatures

# ---- constraint signals ---------------------------------------------------------------
CONSTRAINT_NAMES = ("stall", "overspeed", "clutch_speed", "engine_torque", "clutch_torque")
#: Undelivered engine torque below this is rounding of the float32 action, N m.
ENGINE_TORQUE_TOLERANCE_NM = 1e-4

# ---- per-env bookkeeping columns ------------------------------------------------------
ENV_NAMES = (
    "prev_action_engine", "prev_action_clutch", "request_time", "requested", "request_omega_e",
    "request_omega_w", "ramp_origin", "steps", "final_gear", "is_launch", "phase",
    "phase_start", "launch_engaged_time", "upshift_time", "shift_total_time", "engaged_since",
    "prev_accel", "jerk_sq_integral", "jerk_time", "jerk_peak", "lurch_max", "min_omega_e",
    "max_omega_e", "max_theta_cm", "max_theta_cs", "stalled", "violation_steps", "success",
    "omega_e_sp", "omega_c_sp", "shuffle_z0", "shuffle_z1", "wd_z0", "wd_z1", "wd_z2", "wd_z3",
    "vdv_sum", "shuffle_until", "shuffle_hi", "shuffle_lo", "shuffle_max",
)
N_ENV = len(ENV_NAMES)
(
    M_PREV_ACTION_ENGINE, M_PREV_ACTION_CLUTCH, M_REQUEST_TIME, M_REQUESTED, M_REQUEST_OMEGA_E,
    M_REQUEST_OMEGA_W, M_RAMP_ORIGIN, M_STEPS, M_FINAL_GEAR, M_IS_LAUNCH, M_PHASE,
    M_PHASE_START, M_LAUNCH_ENGAGED_TIME, M_UPSHIFT_TIME, M_SHIFT_TOTAL_TIME, M_ENGAGED_SINCE,
    M_PREV_ACCEL, M_JERK_SQ_INTEGRAL, M_JERK_TIME, M_JERK_PEAK, M_LURCH_MAX, M_MIN_OMEGA_E,
    M_MAX_OMEGA_E, M_MAX_THETA_CM, M_MAX_THETA_CS, M_STALLED, M_VIOLATION_STEPS, M_SUCCESS,
    M_OMEGA_E_SP, M_OMEGA_C_SP, M_SHUFFLE_Z, _M_SHUFFLE_Z1, M_WD_Z, _M_WD_Z1, M_WD_Z2, _M_WD_Z3,
    M_VDV_SUM, M_SHUFFLE_UNTIL, M_SHUFFLE_HI, M_SHUFFLE_LO, M_SHUFFLE_MAX
) = range(41)


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (each term is documented in ``clutch_env``).

    time_per_s: per second spent before the manoeuvre's final engagement, in a slipping,
        opening or synchronising phase;
    jerk: per (m/s^3)^2 s of vehicle jerk;
    lurch: per (rad/s^2)^2 of slip acceleration at each lock-up;
    friction_energy_per_kJ: per kJ dissipated in the clutch;
    stall: once, when the engine stalls (terminates);
    constraint_per_s: per violated constraint per second (overspeed, clutch speed < 0,
        engine torque command not deliverable, clutch torque above its bound);
    slip_progress_per_rad_s: potential-based shaping, + weight * (|slip| before the step -
        |slip| after it): a dense signal toward engagement that sums to weight * (|slip_0| -
        |slip_end|) over an episode, so it cannot change which policy is best (Ng et al. 1999)
        beyond the discount;
    tracking_per_100rad_s: per second and per 100 rad/s of set-point error,
        (|omega_e - omega_e^sp| + |omega_c - omega_c^sp|) / 100 (the MPC's objective);
    shift_progress: potential-based shaping of the gear change, + weight * (stage after -
        stage before) with stage 0 in the old gear, 1 in neutral, 2 in the requested gear; it
        sums to 2 * weight over a completed shift whatever the policy.
    """

    time_per_s: float = 1.0
    jerk: float = 1e-3
    lurch: float = 1e-4
    friction_energy_per_kJ: float = 0.1
    stall: float = 20.0
    constraint_per_s: float = 1.0
    slip_progress_per_rad_s: float = 0.0
    tracking_per_100rad_s: float = 0.0
    shift_progress: float = 0.0

    def __post_init__(self):
        for name, value in zip(self.__dataclass_fields__, astuple(self), strict=True):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"RewardWeights.{name} must be finite and >= 0, got {value}")


@njit
def _phase(s, pv):
    gear = int(s[P.GEAR])
    if gear == 0:
        return SYNC
    if int(s[P.TARGET_GEAR]) != gear:
        return OPENING
    if abs(s[P.OMEGA_E] - s[P.OMEGA_C]) < pv[L.SCENARIO_ENGAGEMENT_SLIP_RAD_S]:
        return ENGAGED
    return LAUNCH if gear == 1 else CLOSING


@njit
def _shift_stage(s):
    """0 in the old gear (or no shift requested), 1 in neutral, 2 in the requested gear."""
    gear = int(s[P.GEAR])
    if gear == 0:
        return 1.0
    if int(s[P.TARGET_GEAR]) == gear and gear == 2:
        return 2.0
    return 0.0


@njit
def _setpoints_now(s, pv, m):
    return setpoints(s[P.TIME], m[M_RAMP_ORIGIN], m[M_REQUEST_TIME] if m[M_REQUESTED] > 0.5
                     else np.inf, m[M_REQUEST_OMEGA_E], m[M_REQUEST_OMEGA_W], 0.0, pv)


@njit
def _observe(s, pv, m, obs):
    we_sp, wc_sp = _setpoints_now(s, pv, m)
    m[M_OMEGA_E_SP] = we_sp
    m[M_OMEGA_C_SP] = wc_sp
    obs[0] = s[P.OMEGA_E]
    obs[1] = s[P.OMEGA_C]
    obs[2] = s[P.OMEGA_E] - s[P.OMEGA_C]
    obs[3] = we_sp
    obs[4] = wc_sp
    obs[5] = s[P.OMEGA_W] * pv[L.VEHICLE_WHEEL_RADIUS_M]
    obs[6] = s[P.X_TO]
    obs[7] = s[P.X_TO_REF]
    obs[8] = s[P.T_E]
    obs[9] = m[M_PREV_ACTION_ENGINE]
    obs[10] = m[M_PREV_ACTION_CLUTCH]
    obs[11] = s[P.GEAR]
    obs[12] = m[M_PHASE]
    obs[13] = s[P.TIME] - m[M_PHASE_START]
    obs[14] = s[P.THETA_CM]
    obs[15] = s[P.THETA_CS]


@njit
def _check_request(s, m):
    if m[M_REQUESTED] < 0.5 and s[P.TIME] >= m[M_REQUEST_TIME] - 1e-9:
        m[M_REQUESTED] = 1.0
        s[P.TARGET_GEAR] = 2.0
        m[M_REQUEST_OMEGA_E] = s[P.OMEGA_E]
        m[M_REQUEST_OMEGA_W] = s[P.OMEGA_W]


@njit
def env_reset_one(s, pv, m, obs, engaged, omega_e, theta_cm, theta_cs, theta_a, request_time,
                  origin, final_gear, position_mode, fidelity):
    """Initial state of one episode; writes the first observation."""
    P.init_vehicle(s, pv, engaged, omega_e, theta_cm, theta_cs, theta_a, fidelity)
    m[:] = 0.0
    t_lo, t_hi = pv[L.ENGINE_TORQUE_MIN_NM], pv[L.ENGINE_TORQUE_MAX_NM]
    m[M_PREV_ACTION_ENGINE] = 2.0 * (s[P.T_E] - t_lo) / (t_hi - t_lo) - 1.0
    if position_mode:
        x_lo, x_hi = pv[L.ACTUATOR_STROKE_MIN_MM], pv[L.ACTUATOR_STROKE_MAX_MM]
        m[M_PREV_ACTION_CLUTCH] = 2.0 * (s[P.X_TO_REF] - x_lo) / (x_hi - x_lo) - 1.0
    else:
        m[M_PREV_ACTION_CLUTCH] = min(
            2.0 * nominal_torque(s[P.X_TO_REF], pv) / pv[L.GEOMETRY_MAX_TORQUE_NM] - 1.0, 1.0)
    m[M_REQUEST_TIME] = request_time
    m[M_RAMP_ORIGIN] = origin
    m[M_FINAL_GEAR] = final_gear
    m[M_IS_LAUNCH] = 0.0 if engaged else 1.0
    for k in (M_LAUNCH_ENGAGED_TIME, M_UPSHIFT_TIME, M_SHIFT_TOTAL_TIME, M_ENGAGED_SINCE,
              M_PREV_ACCEL, M_LURCH_MAX):
        m[k] = np.nan
    m[M_MIN_OMEGA_E] = omega_e
    m[M_MAX_OMEGA_E] = omega_e
    m[M_MAX_THETA_CM] = theta_cm
    m[M_MAX_THETA_CS] = theta_cs
    _check_request(s, m)
    m[M_PHASE] = _phase(s, pv)
    _observe(s, pv, m, obs)


@njit
def env_reset_batch(states, params, env, obs, rows, engaged, omega_e, theta_cm, theta_cs,
                    theta_a, request_time, origin, final_gear, position_mode, fidelity):
    """:func:`env_reset_one` for the rows ``rows`` (temperatures and origins per row)."""
    for j in range(rows.shape[0]):
        i = rows[j]
        env_reset_one(states[i], params[i], env[i], obs[i], engaged, omega_e, theta_cm[j],
                      theta_cs[j], theta_a[j], request_time, origin[j], final_gear,
                      position_mode, fidelity)


@njit
def action_commands(a_engine, a_clutch, pv, pv_tcu, position_mode):
    """(engine torque request [N m], bearing command [mm], clutch torque request [N m] or NaN)
    of an action in [-1, 1]^2: the engine element over [T_e^min, T_e^max] of ``pv``; the
    clutch element over the stroke (position mode) or over [0, T_max] through the TCU's
    temperature-blind inverse of ``pv_tcu`` (torque mode; the env's TCU is calibrated on the
    plant's own parameters, ``pv_tcu`` = ``pv``; a car's TCU may hold another calibration)."""
    t_lo, t_hi = pv[L.ENGINE_TORQUE_MIN_NM], pv[L.ENGINE_TORQUE_MAX_NM]
    t_e_cmd = t_lo + 0.5 * (a_engine + 1.0) * (t_hi - t_lo)
    if position_mode:
        x_lo, x_hi = pv[L.ACTUATOR_STROKE_MIN_MM], pv[L.ACTUATOR_STROKE_MAX_MM]
        return t_e_cmd, x_lo + 0.5 * (a_clutch + 1.0) * (x_hi - x_lo), np.nan
    t_fc = 0.5 * (a_clutch + 1.0) * pv_tcu[L.GEOMETRY_MAX_TORQUE_NM]
    return t_e_cmd, position_for_torque(t_fc, pv_tcu), t_fc


@njit
def track_episode(s, pv, m):
    """The episode bookkeeping of one control period, on the state row ``s`` after it: the
    upshift request, the phase, the engagement times, the time engaged in the final gear,
    success and the vehicle jerk. Returns (phase, success, jerk [m/s^3]).

    The env's step and the sim-to-real car's truth metrics (``eval.real_car``) both call it,
    so "engaged", "launch time", "upshift time", "success" and "jerk" mean one thing."""
    dt = pv[L.SCENARIO_CONTROL_PERIOD_S]
    t = s[P.TIME]
    # the request (and its phase) shows in the observation of the step that reaches it
    _check_request(s, m)
    # phases and engagement times (paper: engaged when |slip| < 1 rad/s)
    phase = _phase(s, pv)
    if phase != int(m[M_PHASE]):
        m[M_PHASE] = phase
        m[M_PHASE_START] = t
    gear = int(s[P.GEAR])
    if phase == ENGAGED:
        if gear == 1 and m[M_IS_LAUNCH] > 0.5 and np.isnan(m[M_LAUNCH_ENGAGED_TIME]):
            m[M_LAUNCH_ENGAGED_TIME] = t
        if gear == 2 and np.isnan(m[M_UPSHIFT_TIME]):
            m[M_UPSHIFT_TIME] = t - s[P.GEAR_OUT_TIME]
            m[M_SHIFT_TOTAL_TIME] = t - m[M_REQUEST_TIME]
    final_engaged = phase == ENGAGED and gear == int(m[M_FINAL_GEAR])
    if final_engaged:
        if np.isnan(m[M_ENGAGED_SINCE]):
            m[M_ENGAGED_SINCE] = t
    else:
        m[M_ENGAGED_SINCE] = np.nan
    # every manoeuvre of the episode must engage: a launch that never locked and was then
    # shifted into 2nd is not a success
    launch_done = m[M_IS_LAUNCH] < 0.5 or not np.isnan(m[M_LAUNCH_ENGAGED_TIME])
    success = (final_engaged and launch_done
               and t - m[M_ENGAGED_SINCE] >= pv[L.SCENARIO_ENGAGED_HOLD_S] - 1e-9)

    # comfort: the vehicle's jerk (the lurch at lock-up is the step's own)
    jerk = 0.0
    if not np.isnan(m[M_PREV_ACCEL]):
        jerk = (s[P.ACCEL] - m[M_PREV_ACCEL]) / dt
        m[M_JERK_SQ_INTEGRAL] += jerk * jerk * dt
        m[M_JERK_TIME] += dt
        m[M_JERK_PEAK] = max(m[M_JERK_PEAK], abs(jerk))
    m[M_PREV_ACCEL] = s[P.ACCEL]
    return phase, success, jerk


# called, not inlined: the serial and the parallel build of env_step_batch (and every other
# kernel stepping a row) then share one compiled step; inlined, numba compiled the whole
# step once per caller, and its parfor passes walked it in the parallel build
@njit(inline="never")
def env_step_one(s, pv, m, a_engine, a_clutch, position_mode, thermal, fidelity, w, max_steps,
                 filters, obs, cons):
    """One control period of one environment. Returns (reward, terminated, truncated, cost)."""
    dt = pv[L.SCENARIO_CONTROL_PERIOD_S]
    t_e_cmd, x_ref, _ = action_commands(a_engine, a_clutch, pv, pv, position_mode)
    friction_start = s[P.WORK_FRICTION]
    slip_start = abs(s[P.OMEGA_E] - s[P.OMEGA_C])
    stage_start = _shift_stage(s)
    P.advance_vehicle(s, pv, t_e_cmd, x_ref, thermal, fidelity)
    m[M_PREV_ACTION_ENGINE] = a_engine
    m[M_PREV_ACTION_CLUTCH] = a_clutch
    m[M_STEPS] += 1.0
    t = s[P.TIME]
    we, wc = s[P.OMEGA_E], s[P.OMEGA_C]

    phase, success, jerk = track_episode(s, pv, m)
    # ride comfort (clutch_gym.comfort): W_d-weighted dose and the first mode's ringing
    a_w = biquad_step(filters[WD_HIGHPASS], m, M_WD_Z, s[P.ACCEL])
    a_w = biquad_step(filters[WD_TRANSITION], m, M_WD_Z2, a_w)
    m[M_VDV_SUM] += a_w * a_w * a_w * a_w * dt
    a_mode = biquad_step(filters[BANDPASS], m, M_SHUFFLE_Z, s[P.ACCEL])
    if s[P.LOCK_EVENTS] > 0.0 and int(s[P.GEAR]) > 0:
        m[M_SHUFFLE_UNTIL] = t + SHUFFLE_WINDOW_S
        m[M_SHUFFLE_HI] = a_mode
        m[M_SHUFFLE_LO] = a_mode
    elif t <= m[M_SHUFFLE_UNTIL] + 1e-9:
        m[M_SHUFFLE_HI] = max(m[M_SHUFFLE_HI], a_mode)
        m[M_SHUFFLE_LO] = min(m[M_SHUFFLE_LO], a_mode)
        m[M_SHUFFLE_MAX] = max(m[M_SHUFFLE_MAX], m[M_SHUFFLE_HI] - m[M_SHUFFLE_LO])
    lurch = 0.0
    if s[P.LOCK_EVENTS] > 0.0:
        lurch = s[P.LURCH]
        if np.isnan(m[M_LURCH_MAX]) or lurch > m[M_LURCH_MAX]:
            m[M_LURCH_MAX] = lurch
    friction_kJ = (s[P.WORK_FRICTION] - friction_start) * 1e-3

    # constraint signals: violation magnitudes, >= 0
    cons[0] = max(0.0, pv[L.ENGINE_STALL_SPEED_RAD_S] - we)
    cons[1] = max(0.0, we - pv[L.ENGINE_MAX_SPEED_RAD_S])
    cons[2] = max(0.0, -wc)
    # commanded engine torque the engine could not deliver; below 1e-4 N m is the float32
    # resolution of the action (300 N m span), not a violation
    undelivered = s[P.T_E_UNDELIVERED]
    cons[3] = undelivered if undelivered > ENGINE_TORQUE_TOLERANCE_NM else 0.0
    cons[4] = max(0.0, abs(s[P.T_FC]) - pv[L.GEOMETRY_MAX_TORQUE_NM])
    cost = 0.0
    for k in range(5):
        if cons[k] > 0.0:
            cost += 1.0
    stalled = we < pv[L.ENGINE_STALL_SPEED_RAD_S]

    reward = 0.0
    if phase != ENGAGED:
        reward -= w[0] * dt
    reward -= w[1] * jerk * jerk * dt
    reward -= w[2] * lurch * lurch
    reward -= w[3] * friction_kJ
    reward -= w[5] * (cost - (1.0 if stalled else 0.0)) * dt
    reward += w[6] * (slip_start - abs(we - wc))
    reward += w[8] * (_shift_stage(s) - stage_start)
    if w[7] > 0.0:
        we_sp, wc_sp = _setpoints_now(s, pv, m)
        reward -= w[7] * (abs(we - we_sp) + abs(wc - wc_sp)) * 0.01 * dt
    if stalled:
        reward -= w[4]

    # episode metrics
    m[M_MIN_OMEGA_E] = min(m[M_MIN_OMEGA_E], we)
    m[M_MAX_OMEGA_E] = max(m[M_MAX_OMEGA_E], we)
    m[M_MAX_THETA_CM] = max(m[M_MAX_THETA_CM], s[P.THETA_CM])
    m[M_MAX_THETA_CS] = max(m[M_MAX_THETA_CS], s[P.THETA_CS])
    if cost > 0.0:
        m[M_VIOLATION_STEPS] += 1.0
    if stalled:
        m[M_STALLED] = 1.0
    if success:
        m[M_SUCCESS] = 1.0
    terminated = stalled or success
    truncated = (not terminated) and max_steps > 0 and m[M_STEPS] >= max_steps
    _observe(s, pv, m, obs)
    return reward, terminated, truncated, cost


@njit_batch
def env_step_batch(states, params, env, actions, active, position_mode, thermal, fidelity, w,
                   max_steps, filters, obs, reward, terminated, truncated, cost, cons):
    """Step every active environment; inactive rows are left untouched."""
    for i in numba.prange(states.shape[0]):
        if active[i]:
            r, te, tr, c = env_step_one(states[i], params[i], env[i], actions[i, 0],
                                        actions[i, 1], position_mode, thermal, fidelity, w,
                                        max_steps, filters, obs[i], cons[i])
            reward[i] = r
            terminated[i] = te
            truncated[i] = tr
            cost[i] = c


#: Columns of :meth:`EnvCore.trajectory_row` (rendering, rollouts, figures).
TRAJECTORY_COLUMNS = ("time", "omega_e", "omega_c", "omega_e_sp", "omega_c_sp", "x_to",
                      "x_to_ref", "T_e", "T_fc", "gear", "vehicle_speed", "accel")


METRIC_NAMES = (
    "engagement_time_s", "upshift_time_s", "shift_time_s", "jerk_rms_m_s3", "jerk_peak_m_s3",
    "lurch_rad_s2", "friction_energy_J", "stalled", "success", "max_theta_cm_C",
    "max_theta_cs_C", "min_omega_e_rad_s", "max_omega_e_rad_s", "constraint_violation_steps",
    "episode_time_s", "shuffle_m_s2", "vdv_m_s1_75",
)

#: Metrics that are the time at which something happened (not reached: NaN in
#: :meth:`EnvCore.metrics_arrays`, +inf in the step info).
TIME_METRICS = ("engagement_time_s", "upshift_time_s", "shift_time_s")

# ---- the step info (issue 12): one flat schema at reset and at every step ---------------
#: (key, dtype) of the info of ``reset`` and of every ``step``, in this order. The single env
#: gives numpy scalars of these dtypes, the vector envs arrays of shape (N,) (plus
#: Gymnasium's ``_key`` masks). Values are never None or NaN: Tianshou's trainer rejects a
#: buffer holding either, Minari's DataCollector needs the same keys at every step and
#: TorchRL's info readers need flat numpy values. The metrics are those of the episode so
#: far; a time not reached is +inf, lurch before the first lock-up 0.
INFO_SCHEMA = (
    ("time_s", np.float64), ("phase", np.int64), ("cost", np.float64),
    ("T_fc_Nm", np.float64), ("theta_cm_C", np.float64), ("theta_cs_C", np.float64),
    ("theta_a_C", np.float64),
    *((f"constraint_{name}", np.float64) for name in CONSTRAINT_NAMES),
    *((name, np.bool_ if name in ("stalled", "success") else
       np.int64 if name == "constraint_violation_steps" else np.float64)
      for name in METRIC_NAMES),
)
INFO_KEYS = tuple(k for k, _ in INFO_SCHEMA)
_INFO_INT = tuple(k for k, (_, t) in enumerate(INFO_SCHEMA) if t is not np.float64)
N_INFO = len(INFO_SCHEMA)


@njit
def env_info_batch(states, env, cost, cons, out):
    """The values of ``INFO_SCHEMA`` for every row, as float64 (in that order)."""
    for i in range(states.shape[0]):
        s, m, o = states[i], env[i], out[i]
        o[0] = s[P.TIME]
        o[1] = m[M_PHASE]
        o[2] = cost[i]
        o[3] = s[P.T_FC]
        o[4] = s[P.THETA_CM]
        o[5] = s[P.THETA_CS]
        o[6] = s[P.THETA_A]
        for k in range(5):
            o[7 + k] = cons[i, k]
        # METRIC_NAMES order; NaN-free (time not reached: inf, no lock-up yet: lurch 0)
        o[12] = np.inf if np.isnan(m[M_LAUNCH_ENGAGED_TIME]) else m[M_LAUNCH_ENGAGED_TIME]
        o[13] = np.inf if np.isnan(m[M_UPSHIFT_TIME]) else m[M_UPSHIFT_TIME]
        o[14] = np.inf if np.isnan(m[M_SHIFT_TOTAL_TIME]) else m[M_SHIFT_TOTAL_TIME]
        jt = m[M_JERK_TIME]
        o[15] = math.sqrt(m[M_JERK_SQ_INTEGRAL] / jt) if jt > 0.0 else 0.0
        o[16] = m[M_JERK_PEAK]
        o[17] = 0.0 if np.isnan(m[M_LURCH_MAX]) else m[M_LURCH_MAX]
        o[18] = s[P.WORK_FRICTION]
        o[19] = 1.0 if m[M_STALLED] > 0.5 else 0.0
        o[20] = 1.0 if m[M_SUCCESS] > 0.5 else 0.0
        o[21] = m[M_MAX_THETA_CM]
        o[22] = m[M_MAX_THETA_CS]
        o[23] = m[M_MIN_OMEGA_E]
        o[24] = m[M_MAX_OMEGA_E]
        o[25] = m[M_VIOLATION_STEPS]
        o[26] = s[P.TIME]
        o[27] = m[M_SHUFFLE_MAX]
        o[28] = m[M_VDV_SUM] ** 0.25


#: Keys of ``reset(options=...)`` (issue 12); each applies to the episode(s) that reset starts.
RESET_OPTIONS = ("temperatures", "mass_kg", "road_grade_rad")


# ---- observation bounds ---------------------------------------------------------------
#: Relative margin on the speed bounds for what the rigid argument below leaves out: the
#: ringing of the compliance at vehicle fidelity and the integration's rounding.
SPEED_MARGIN = 0.05


def engine_runaway_speed(p: ClutchParams) -> float:
    """Highest engine speed the engine can drive itself to [rad/s] (``inf`` if none).

    Above it the crank torque the envelope allows, ``delivered_torque_gain * min(T_e^max,
    full load) + delivered_torque_offset``, no longer exceeds the engine's own damping
    b_e omega: the fuel cut-off of the full-load curve (650 rad/s by default). Faster only
    when the driveline drives the engine.
    """
    e, b_e = p.engine, p.driveline.engine_damping_Nms_rad
    xs = np.asarray(e.full_load_speed_rad_s, dtype=float)
    ys = np.asarray(e.full_load_torque_Nm, dtype=float)
    cap = e.torque_max_Nm

    def excess(w):
        return (e.delivered_torque_gain * np.minimum(np.interp(w, xs, ys), cap)
                + e.delivered_torque_offset_Nm - b_e * w)

    tail = e.delivered_torque_gain * min(ys[-1], cap) + e.delivered_torque_offset_Nm
    if excess(max(xs[-1], 0.0)) > 0.0:               # flat beyond the last knot
        return tail / b_e if b_e > 0.0 else math.inf
    # piecewise linear between the knots and where the curve crosses T_e^max
    crossings = [xs[k] + (cap - ys[k]) / (ys[k + 1] - ys[k]) * (xs[k + 1] - xs[k])
                 for k in range(len(xs) - 1) if (ys[k] - cap) * (ys[k + 1] - cap) < 0.0]
    points = sorted({0.0, *(float(x) for x in (*xs, *crossings) if x > 0.0)})
    f = excess(np.array(points))
    positive = np.flatnonzero(f > 0.0)
    if positive.size == 0:
        return 0.0
    k = int(positive[-1])
    if k == len(points) - 1:
        return points[k]
    return points[k] + f[k] / (f[k] - f[k + 1]) * (points[k + 1] - points[k])


def observation_bounds(p: ClutchParams, manoeuvre: str, horizon_s: float,
                       vehicle_randomization: VehicleRandomization | None = None,
                       thermal_dynamics: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Low and high of every element of ``OBS_NAMES`` (float32), derived from the parameters.

    The single and the vector environment both take their observation space from here
    (issue 11: the bounds used to be hard-coded). Each bound is what the plant can reach
    from the manoeuvre's start within ``horizon_s`` (the episode length), over every vehicle
    ``vehicle_randomization`` can draw (mass, grade):

    * speeds: without a grade neither the engine nor the driveline can turn faster than the
      engine's runaway speed (:func:`engine_runaway_speed`, the full-load curve's cut-off) or
      the upshift's start speed; a downhill grade adds at most g sin|grade| horizon_s to the
      vehicle speed (at the clutch times r_1 / R_w), an uphill grade lets the vehicle roll
      back as fast; ``SPEED_MARGIN`` on top for the compliance's ringing. The engine speed
      falls below the stall speed only in the step that ends the episode, and no lower than
      the clutch speed it locks to;
    * set-points: the launch ramp over the horizon (until the upshift request), then between
      the engine speed and the 2nd gear's speed at the request;
    * x_to, x_to_ref: the actuator stroke, with the TCU's kiss point and fully closed
      position where they lie outside it;
    * T_e: [min(T_e^min, full-load minimum), min(full-load maximum, max(T_e^max, drag at the
      lowest engine speed))], the engine envelope;
    * actions [-1, 1], gear [0, 2], phase [0, 4], time in phase [0, horizon_s];
    * temperatures: the fade table's range (``friction.fade_temperature_C``), the only
      temperatures the environments start from (``check_temperatures``) and the only ones
      eq. (3) can mix from them. With ``thermal_dynamics`` the facings heat: the top rises
      by ``facing_heat_share`` of all the energy that could be dissipated in the clutch
      over the horizon (the engine's peak power, the kinetic energy at the start and the
      grade's work) over ``facing_heat_capacity_J_K``.
    """
    v, d, e = p.vehicle, p.driveline, p.engine
    vr = vehicle_randomization
    grades = (v.road_grade_rad,) if vr is None or vr.road_grade_rad is None else vr.road_grade_rad
    masses = (v.mass_kg,) if vr is None or vr.mass_kg is None else vr.mass_kg
    g, r_w = v.gravity_m_s2, v.wheel_radius_m
    r1, r2 = p.gear_ratio(1), p.gear_ratio(2)
    horizon_s = float(horizon_s)
    sin_down = max(0.0, -math.sin(min(grades)))
    sin_up = max(0.0, math.sin(max(grades)))
    m = SPEED_MARGIN
    top = max(engine_runaway_speed(p), e.idle_speed_rad_s, p.scenario.upshift_start_speed_rad_s)
    gain_down = g * sin_down * horizon_s            # m/s, vehicle speed gained downhill
    gain_back = g * sin_up * horizon_s              # m/s, rolled back uphill
    v_hi = (1 + m) * (r_w * top / r2 + gain_down)
    v_lo = -((1 + m) * gain_back + m * r_w * top / r2)
    wc_hi = (1 + m) * (top + r1 / r_w * gain_down)
    wc_lo = -((1 + m) * r1 / r_w * gain_back + m * top)
    we_hi, we_lo = wc_hi, wc_lo

    # set-points (clutch_gym.scenarios.setpoints)
    idle = e.idle_speed_rad_s
    origin = ramp_origin(manoeuvre, pack(p))
    request = upshift_request_time(manoeuvre, p.scenario)
    slope = (p.scenario.launch_lock_speed_rad_s - idle) / p.scenario.launch_lock_time_s
    ramp = [idle + slope * (-origin), idle + slope * (min(horizon_s, request) - origin)]
    sp_e = [min(ramp), max(ramp)]
    sp_c = [min(ramp) - idle, max(ramp)]
    if request <= horizon_s:
        sp_c = [min(sp_c[0], r2 * v_lo / r_w), max(sp_c[1], r2 * v_hi / r_w)]
        sp_e = [min(sp_e[0], sp_c[0], we_lo), max(sp_e[1], sp_c[1], we_hi)]

    cu, a = p.cushion, p.actuator
    kiss_tcu = cu.lever_ratio * (cu.clearance_ref_mm - cu.expansion_mm_per_K * (
        p.tcu.calibration_temperature_C - cu.reference_temperature_C))
    closed_tcu = kiss_tcu + cu.travel_mm * cu.lever_ratio
    x_lo, x_hi = min(a.stroke_min_mm, kiss_tcu), max(a.stroke_max_mm, kiss_tcu)
    ref_lo, ref_hi = x_lo, max(a.stroke_max_mm, closed_tcu)

    start_torque = d.engine_damping_Nms_rad * top    # T_e at reset (balances the damping)
    drag_lowest = e.motoring_torque_Nm + e.motoring_torque_slope_Nms_rad * max(-we_lo, 0.0)
    t_lo = min(e.torque_min_Nm, min(e.full_load_torque_Nm), 0.0)
    t_hi = max(min(max(e.full_load_torque_Nm), max(e.torque_max_Nm, drag_lowest)),
               start_torque)

    fade = p.friction.fade_temperature_C
    th_lo, th_hi = fade[0], fade[-1]
    if thermal_dynamics and not math.isfinite(we_hi):
        th_hi = math.inf
    elif thermal_dynamics:
        th = p.thermal
        speeds = np.linspace(0.0, we_hi, 4097)
        crank = (e.delivered_torque_gain * np.minimum(np.interp(
            speeds, e.full_load_speed_rad_s, e.full_load_torque_Nm), e.torque_max_Nm)
            + e.delivered_torque_offset_Nm)
        peak_power = 1.01 * max(float(np.max(crank * speeds)), 0.0)   # 1 %: between samples
        j_e = d.engine_inertia_kg_m2 + d.flywheel_inertia_kg_m2
        j_1 = (d.clutch_inertia_kg_m2 + d.primary_shaft_inertia_kg_m2 + (
            d.secondary_inertia_kg_m2 + v.wheel_inertia_kg_m2 + max(masses) * r_w ** 2)
            / r1 ** 2)
        kinetic = 0.5 * (j_e + j_1) * top ** 2
        grade_work = (max(masses) * g * max(sin_down, sin_up) * max(v_hi, -v_lo) * horizon_s)
        energy = peak_power * horizon_s + kinetic + grade_work
        th_hi += th.facing_heat_share * energy / th.facing_heat_capacity_J_K

    low = [we_lo, wc_lo, we_lo - wc_hi, sp_e[0], sp_c[0], v_lo, x_lo, ref_lo, t_lo, -1, -1,
           0, 0, 0, th_lo, th_lo]
    high = [we_hi, wc_hi, we_hi - wc_lo, sp_e[1], sp_c[1], v_hi, x_hi, ref_hi, t_hi, 1, 1,
            2, 4, horizon_s, th_hi, th_hi]
    # every bound includes 0: batched clients fill rows without a final observation with
    # zeros and check them against the space (TorchRL GymEnv(num_envs=N)); the set-points
    # (>= idle) and temperatures (>= the fade table's first point) would refuse that
    low = [min(v, 0.0) for v in low]
    high = [max(v, 0.0) for v in high]
    low32, high32 = np.array(low, dtype=np.float32), np.array(high, dtype=np.float32)
    # float32 rounding must not move a bound inwards
    low32 = np.where(low32 > np.array(low), np.nextafter(low32, np.float32(-np.inf)), low32)
    high32 = np.where(high32 < np.array(high), np.nextafter(high32, np.float32(np.inf)),
                      high32)
    return low32.astype(np.float32), high32.astype(np.float32)


def registered_horizon_steps(manoeuvre: str) -> int:
    """``max_episode_steps`` of the registered id of ``manoeuvre`` (the single env's
    TimeLimit; the horizon its observation bounds cover)."""
    from clutch_gym import ENV_IDS

    return max(steps for m, steps in ENV_IDS.values() if m == manoeuvre)


class EnvCore:
    """State arrays and the Python side of N environments (used by both env classes)."""

    def __init__(self, num_envs: int, manoeuvre: str, params=None, temperatures="random",
                 action_mode: str = "torque", observe_temperature: bool = False,
                 sensor_noise=0.0, thermal_dynamics: bool | None = None,
                 vehicle_randomization: VehicleRandomization | dict | None = None,
                 reward_weights: RewardWeights | dict | None = None, max_episode_steps: int = 0,
                 fidelity: str = "paper"):
        if manoeuvre not in MANOEUVRES:
            raise ValueError(f"manoeuvre must be one of {MANOEUVRES}, got {manoeuvre!r}")
        if action_mode not in ("torque", "position"):
            raise ValueError(f"action_mode must be 'torque' or 'position', got {action_mode!r}")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.n = int(num_envs)
        self.manoeuvre = manoeuvre
        self.params: ClutchParams = load_params(params)
        self.temperatures = resolve_temperatures(temperatures)
        check_temperatures(self.temperatures, self.params)
        self.position_mode = action_mode == "position"
        self.action_mode = action_mode
        self.observe_temperature = bool(observe_temperature)
        self.fidelity = fidelity
        self._fidelity = P.resolve_fidelity(fidelity)
        # the vehicle heats its facings by the slip power; the paper imposes the temperatures
        self.thermal_dynamics = (self._fidelity == P.VEHICLE if thermal_dynamics is None
                                 else bool(thermal_dynamics))
        self.sensor_noise = _resolve_noise(sensor_noise)
        if isinstance(vehicle_randomization, dict):
            vehicle_randomization = VehicleRandomization(**vehicle_randomization)
        self.vehicle_randomization = vehicle_randomization
        #: per-row speed-sensor noise std of the episode (rad/s), drawn at reset when
        #: vehicle_randomization.sensor_noise_rad_s is set, else None
        self.noise_rows = None
        if vehicle_randomization is not None and \
                vehicle_randomization.sensor_noise_rad_s is not None:
            if self.sensor_noise is not None and self.sensor_noise[0] > 0.0:
                raise ValueError(
                    f"sensor_noise.omega_rad_s = {self.sensor_noise[0]} and vehicle_"
                    f"randomization.sensor_noise_rad_s = "
                    f"{vehicle_randomization.sensor_noise_rad_s} both set the speed-sensor "
                    f"noise; give one (the randomisation draws the std per episode)")
            self.noise_rows = np.zeros(self.n)
        if reward_weights is None:
            reward_weights = RewardWeights()
        elif isinstance(reward_weights, dict):
            reward_weights = RewardWeights(**reward_weights)
        self.reward_weights = reward_weights
        self.weights = np.array(astuple(reward_weights), dtype=np.float64)
        self.max_episode_steps = int(max_episode_steps)

        self.base_params = pack(self.params)
        self.param_rows = np.tile(self.base_params, (self.n, 1))
        self.states = np.zeros((self.n, P.N_STATE))
        self.env = np.zeros((self.n, N_ENV))
        self.obs_full = np.zeros((self.n, len(OBS_NAMES)), dtype=np.float32)
        self.reward = np.zeros(self.n)
        self.terminated = np.zeros(self.n, dtype=bool)
        self.truncated = np.zeros(self.n, dtype=bool)
        self.cost = np.zeros(self.n)
        self.constraints = np.zeros((self.n, len(CONSTRAINT_NAMES)))
        self.n_obs = N_OBS_BASE + (2 if self.observe_temperature else 0)
        # the bounds cover an episode of max_episode_steps (the vector env truncates there)
        # or, for the single env, of its registration's TimeLimit
        horizon_steps = (self.max_episode_steps if self.max_episode_steps > 0
                         else registered_horizon_steps(manoeuvre))
        low, high = observation_bounds(
            self.params, manoeuvre, horizon_steps * self.params.scenario.control_period_s,
            vehicle_randomization, self.thermal_dynamics)
        self.obs_low = low[:self.n_obs]
        self.obs_high = high[:self.n_obs]
        self._engaged_start = manoeuvre == "upshift"
        self._request_time = upshift_request_time(manoeuvre, self.params.scenario)
        self._final_gear = 1 if manoeuvre == "launch" else 2
        self._omega_start = (self.params.scenario.upshift_start_speed_rad_s
                             if self._engaged_start else self.params.engine.idle_speed_rad_s)
        self._all = np.ones(self.n, dtype=bool)
        self.filters = filter_coefficients(self.params.scenario.control_period_s)
        self._info_buffer = np.empty((1, N_INFO))

    def reset_indices(self, idx: np.ndarray, rng, episode: dict | None = None) -> None:
        """Start new episodes in rows ``idx`` with temperatures/vehicles drawn from ``rng``.

        ``rng``: one Generator for all rows (drawn as one batch), or a sequence of one
        Generator per row of ``idx``, each drawn as a single env draws (what makes row k of
        the vector env equal a single env seeded seed + k). ``episode``: what
        :meth:`parse_options` made of reset's options, for these episodes only.
        """
        idx = np.asarray(idx, dtype=np.int64)
        k = len(idx)
        if k == 0:
            return
        episode = episode or {}
        spec = episode.get("temperatures", self.temperatures)
        self.param_rows[idx] = self.base_params
        vr = self.vehicle_randomization
        if isinstance(rng, np.random.Generator):
            if vr is not None:
                rows = self.param_rows[idx]
                noise = None if self.noise_rows is None else np.empty(k)
                vr.apply(rows, rng, noise)
                self.param_rows[idx] = rows
                if noise is not None:
                    self.noise_rows[idx] = noise
            theta_cm, theta_cs, theta_a = sample_temperatures(spec, k, rng, self.base_params)
        else:
            if len(rng) != k:
                raise ValueError(f"reset_indices: {len(rng)} generators for {k} rows")
            theta = np.empty((3, k))
            for j in range(k):
                if vr is not None:   # views: drawn in place
                    i = idx[j]
                    vr.apply(self.param_rows[i:i + 1], rng[j],
                             None if self.noise_rows is None else self.noise_rows[i:i + 1])
                for t, v in enumerate(sample_temperatures(spec, 1, rng[j], self.base_params)):
                    theta[t, j] = v[0]
            theta_cm, theta_cs, theta_a = theta
        for column, value in episode.get("vehicle", {}).items():
            self.param_rows[idx, column] = value   # after the draws: the streams stay aligned
        origin = np.full(k, ramp_origin(self.manoeuvre, self.base_params))
        env_reset_batch(self.states, self.param_rows, self.env, self.obs_full, idx,
                        self._engaged_start, self._omega_start, theta_cm, theta_cs, theta_a,
                        self._request_time, origin, self._final_gear, self.position_mode,
                        self._fidelity)
        self.cost[idx] = 0.0
        self.constraints[idx] = 0.0

    def parse_options(self, options: dict | None) -> dict:
        """Check reset's ``options`` (``RESET_OPTIONS``) and resolve them for
        :meth:`reset_indices`; an unknown key or a value out of range raises ValueError
        naming it."""
        if not options:
            return {}
        if not isinstance(options, dict):
            raise ValueError(f"reset options must be a dict, got {type(options).__name__}")
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"reset options: unknown key(s) {unknown}; known keys: "
                             f"{list(RESET_OPTIONS)}")
        out: dict = {}
        if "temperatures" in options:
            spec = resolve_temperatures(options["temperatures"])
            check_temperatures(spec, self.params)
            out["temperatures"] = spec
        vehicle = {}
        vr = self.vehicle_randomization
        for name, column in (("mass_kg", L.VEHICLE_MASS_KG),
                             ("road_grade_rad", L.VEHICLE_ROAD_GRADE_RAD)):
            if name not in options:
                continue
            value = options[name]
            try:   # the parameter's own validation (type, bounds), naming the field
                self.params.replace(vehicle={name: value})
            except (TypeError, ValueError) as exc:
                raise ValueError(f"reset options: {name} = {value!r}: {exc}") from None
            value = float(value)
            span = getattr(vr, name, None) if vr is not None else None
            lo, hi = span if span is not None else (getattr(self.params.vehicle, name),) * 2
            covered = (lo <= value <= hi if name == "road_grade_rad"
                       else (not self.thermal_dynamics or value <= hi))
            if not covered:
                raise ValueError(
                    f"reset options: {name} = {value} lies outside [{lo}, {hi}], the range "
                    f"the observation bounds were derived for (params.vehicle.{name} or "
                    f"vehicle_randomization.{name}); make the env with vehicle_randomization"
                    f"={{'{name}': (low, high)}} covering it")
            vehicle[column] = value
        if vehicle:
            out["vehicle"] = vehicle
        return out

    def step(self, actions: np.ndarray, active: np.ndarray | None = None) -> None:
        """Advance the active rows one control period (results in the arrays of ``self``)."""
        env_step_batch(self.states, self.param_rows, self.env, actions,
                       self._all if active is None else active, self.position_mode,
                       self.thermal_dynamics, self._fidelity, self.weights,
                       self.max_episode_steps, self.filters, self.obs_full, self.reward,
                       self.terminated, self.truncated, self.cost, self.constraints)
        if not np.isfinite(self.reward).all():   # N floats: a cheap guard on every step
            self._raise_non_finite()

    def _raise_non_finite(self) -> None:
        """A state went non-finite although the parameters validated: say where."""
        row = int(np.flatnonzero(~np.isfinite(self.reward))[0])
        bad = [P.STATE_NAMES[k] for k in np.flatnonzero(~np.isfinite(self.states[row]))]
        raise FloatingPointError(
            f"environment row {row}: non-finite reward at t = {self.states[row, P.TIME]:.3f} s"
            f" (non-finite states: {', '.join(bad) or 'none'}; temperatures "
            f"{self.states[row, P.THETA_CM]:.1f} / {self.states[row, P.THETA_CS]:.1f} C); the "
            f"parameter set passed validation, so this is a bug: please report it with the "
            f"parameter file")

    def observations(self, rng: np.random.Generator) -> np.ndarray:
        obs = self.obs_full[:, :self.n_obs].copy()
        rows_std = self.noise_rows
        if self.sensor_noise is not None or rows_std is not None:
            speed_std, x_std, theta_std = self.sensor_noise or (0.0, 0.0, 0.0)
            if rows_std is not None:    # the episode's std of each row (randomised)
                noise = rng.normal(0.0, 1.0, (self.n, 2)) * rows_std[:, None]
                obs[:, 0:2] += noise
                obs[:, 2] += noise[:, 0] - noise[:, 1]
                obs[:, 5] += rng.normal(0.0, 1.0, self.n) * rows_std * float(
                    self.params.vehicle.wheel_radius_m / self.params.gear_ratio(1))
            elif speed_std > 0.0:
                noise = rng.normal(0.0, speed_std, (self.n, 2))
                obs[:, 0:2] += noise
                obs[:, 2] += noise[:, 0] - noise[:, 1]
                obs[:, 5] += rng.normal(0.0, speed_std, self.n) * float(
                    self.params.vehicle.wheel_radius_m / self.params.gear_ratio(1))
            if x_std > 0.0:
                obs[:, 6] += rng.normal(0.0, x_std, self.n)
            if theta_std > 0.0 and self.observe_temperature:
                obs[:, 14:16] += rng.normal(0.0, theta_std, (self.n, 2))
            np.clip(obs, self.obs_low, self.obs_high, out=obs)  # noise only; physics is checked
        return obs

    def check_actions(self, actions: np.ndarray) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.n, 2):
            raise ValueError(f"actions must have shape ({self.n}, 2), got {a.shape}")
        if not np.abs(a).max() <= 1.0:  # NaN fails this too
            bad = np.argwhere(~((a >= -1.0) & (a <= 1.0)))[0]
            raise ValueError(f"action[{bad[0]}][{bad[1]}] = {a[bad[0], bad[1]]} is outside "
                             f"[-1, 1] (element 0: engine torque, 1: clutch) or not a number")
        return np.ascontiguousarray(a)

    def trajectory_row(self, i: int = 0) -> tuple:
        """Row i's current values of ``TRAJECTORY_COLUMNS`` (SI units, mm for x_to)."""
        s, m = self.states[i], self.env[i]
        return (s[P.TIME], s[P.OMEGA_E], s[P.OMEGA_C], m[M_OMEGA_E_SP], m[M_OMEGA_C_SP],
                s[P.X_TO], s[P.X_TO_REF], s[P.T_E], s[P.T_FC], s[P.GEAR],
                s[P.OMEGA_W] * self.params.vehicle.wheel_radius_m, s[P.ACCEL])

    def metrics_arrays(self, mask: np.ndarray | None = None) -> dict:
        """Episode metrics as arrays of length N: NaN where a time was not reached and, if
        ``mask`` is given, in rows outside it (only the masked rows are computed)."""
        rows = np.arange(self.n) if mask is None else np.flatnonzero(mask)
        s, m = self.states[rows], self.env[rows]
        jerk_time = m[:, M_JERK_TIME]
        with np.errstate(invalid="ignore", divide="ignore"):
            jerk_rms = np.where(jerk_time > 0, np.sqrt(m[:, M_JERK_SQ_INTEGRAL] / jerk_time), 0.0)
        values = {
            "engagement_time_s": m[:, M_LAUNCH_ENGAGED_TIME],
            "upshift_time_s": m[:, M_UPSHIFT_TIME],
            "shift_time_s": m[:, M_SHIFT_TOTAL_TIME],
            "jerk_rms_m_s3": jerk_rms,
            "jerk_peak_m_s3": m[:, M_JERK_PEAK],
            "lurch_rad_s2": m[:, M_LURCH_MAX],
            "friction_energy_J": s[:, P.WORK_FRICTION],
            "stalled": m[:, M_STALLED] > 0.5,
            "success": m[:, M_SUCCESS] > 0.5,
            "max_theta_cm_C": m[:, M_MAX_THETA_CM],
            "max_theta_cs_C": m[:, M_MAX_THETA_CS],
            "min_omega_e_rad_s": m[:, M_MIN_OMEGA_E],
            "max_omega_e_rad_s": m[:, M_MAX_OMEGA_E],
            "constraint_violation_steps": m[:, M_VIOLATION_STEPS].astype(np.int64),
            "episode_time_s": s[:, P.TIME],
            "shuffle_m_s2": m[:, M_SHUFFLE_MAX],
            "vdv_m_s1_75": m[:, M_VDV_SUM] ** 0.25,
        }
        if mask is None:
            return values
        out = {}
        for name, v in values.items():
            full = np.zeros(self.n, dtype=v.dtype) if v.dtype.kind in "bi" else np.full(
                self.n, np.nan)
            full[rows] = v
            out[name] = full
        return out

    def metrics(self, i: int) -> dict:
        """Episode metrics of row i as numpy scalars; NaN for a time not reached and for
        lurch before the first lock-up (the step info has +inf and 0 there instead)."""
        return {k: v[i] for k, v in self.metrics_arrays().items()}

    def info_arrays(self, rows: np.ndarray | None = None) -> dict:
        """The step info (``INFO_SCHEMA``) of every row, or of ``rows``: arrays."""
        out = np.empty((self.n, N_INFO))
        env_info_batch(self.states, self.env, self.cost, self.constraints, out)
        if rows is not None:
            out = out[rows]
        return {key: (out[:, k].astype(dtype) if dtype is not np.float64 else out[:, k].copy())
                for k, (key, dtype) in enumerate(INFO_SCHEMA)}

    def info_row(self, i: int = 0) -> dict:
        """The step info (``INFO_SCHEMA``) of row i: numpy scalars of the schema's dtypes."""
        out = self._info_buffer
        env_info_batch(self.states[i:i + 1], self.env[i:i + 1], self.cost[i:i + 1],
                       self.constraints[i:i + 1], out)
        row = out[0]
        info = dict(zip(INFO_KEYS, row, strict=True))   # numpy float64 scalars
        for k in _INFO_INT:
            key, dtype = INFO_SCHEMA[k]
            info[key] = dtype(row[k])
        return info


def _resolve_noise(sensor_noise):
    """(speed std rad/s, x_to std mm, temperature std C) or None."""
    if sensor_noise is None:
        return None
    if isinstance(sensor_noise, (int, float)):
        values = (float(sensor_noise), 0.0, 0.0)
    elif isinstance(sensor_noise, dict):
        allowed = {"omega_rad_s", "x_to_mm", "theta_C"}
        unknown = set(sensor_noise) - allowed
        if unknown:
            raise ValueError(f"sensor_noise: unknown key(s) {sorted(unknown)}; "
                             f"allowed {sorted(allowed)}")
        values = tuple(float(sensor_noise.get(k, 0.0)) for k in ("omega_rad_s", "x_to_mm",
                                                                  "theta_C"))
    else:
        raise ValueError(f"sensor_noise must be a number (speed std, rad/s) or a dict, "
                         f"got {sensor_noise!r}")
    for name, v in zip(("omega_rad_s", "x_to_mm", "theta_C"), values, strict=True):
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"sensor_noise.{name} must be finite and >= 0, got {v}")
    return None if not any(values) else values
