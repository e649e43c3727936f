"""The batched clutch plant: N vehicles advanced one control period (0.01 s) per call.

Composes the physics modules into one compiled step. Each vehicle's state is a row of a
float64 array ``(N, N_STATE)`` whose columns are the constants below; parameters are a row of
``(N, PACKED_SIZE)`` (vehicles may differ in mass, grade, friction scale, ...). The single
environment is the N = 1 case of this same code.

Inside a control period the engine torque is held (zero-order hold), the actuator moves
exactly along its first-order lag, and the driveline is integrated in ``scenario.substeps``
explicit steps. Events inside a substep (the slip crossing zero, the synchroniser reaching
the new gear's speed) are located exactly, so lock-up happens at the instant the speeds meet:

* **stick -> slip**: while locked, the clutch must carry T_lock = T_e - b_e w - J_e dw/dt; when
  |T_lock| exceeds the static capacity (mu at zero slip), the clutch breaks away.
* **slip -> stick**: when the slip reaches zero and |T_lock| is within the static capacity,
  the clutch locks; otherwise the slip reverses.
* **gear change**: with a new gear requested the gear actuator pulls the dog clutch out once
  the clutch torque is below ``gear_release_torque``; after ``neutral_time``, and while the
  clutch is open (its capacity below that same torque), the synchroniser brakes or drives the
  primary shaft (J_c + J_a1) with a constant torque until it runs at r_new * w_wheel, then the
  new gear engages. The vehicle coasts meanwhile.

Every energy flow is accumulated with the same discretisation as the states (torque held over
the interval times the mean speed), so the energy balance of the model can be checked.

``fidelity=VEHICLE`` runs :func:`_advance_compliant` in the same compiled step: the wheels sit
behind the clutch-disc damper and the half-shafts (``physics/compliance.py``; the shaft torque
held at its midpoint value over a substep, the twists following each segment's mean speeds),
the engine torque passes a transport delay, a rise/fall lag and an idle governor, the
actuator a dead time, play and rate limit, and the synchroniser has a blocking phase and
sleeve travel. Its extra states follow the paper's in the state row; they stay constant at
the paper fidelity. The spring energy (:func:`potential_energy`) and the compliance's damping
(``work_compliance``) close its energy balance.
"""

from __future__ import annotations

import numba
import numpy as np

from clutch_gym import layout as L
from clutch_gym._jit import njit, njit_batch
from clutch_gym.params import ClutchParams, load_params, pack
from clutch_gym.physics.actuator import actuator_step, play_operator
from clutch_gym.physics.clutch import torque_capacity_faded
from clutch_gym.physics.compliance import (
    compliance_potential_J,
    compliance_relax,
    compliance_step,
    damper_twist_for_torque,
    shaft_torque,
)
from clutch_gym.physics.cushion import clamp_force, kiss_point_mm
from clutch_gym.physics.driveline import (
    clutch_side_inertia,
    engine_inertia,
    primary_side_inertia,
    road_load_torque,
    total_ratio,
    wheel_side_inertia,
)
from clutch_gym.physics.engine import (
    delivered_torque,
    engine_torque,
    full_load_torque,
    idle_governor,
    manifold_lag,
    motoring_torque,
)
from clutch_gym.physics.friction import temperature_factor
from clutch_gym.physics.thermal import cushion_temperature_step, facing_temperature_step

# ---- state columns -------------------------------------------------------------------
STATE_NAMES = (
    "omega_e",          # engine + flywheel speed, rad/s
    "omega_c",          # clutch disc / primary shaft speed, rad/s
    "omega_w",          # wheel speed, rad/s (= omega_c / r in gear)
    "x_to",             # throwout-bearing position, mm (0 = open)
    "x_to_ref",         # actuator reference, mm
    "T_e",              # engine (ECU) torque, N m; the crank gets delivered_torque of it
    "T_e_cmd",          # engine torque command of the last period, N m
    "T_fc",             # transmitted clutch torque at the end of the period, N m
    "gear",             # engaged gear: 0 neutral, 1, 2
    "target_gear",      # requested gear
    "locked",           # 1 while the clutch sticks
    "neutral_time",     # time spent in neutral during the current shift, s
    "theta_cm",         # facing temperature, C
    "theta_cs",         # cushion-spring temperature, C
    "theta_a",          # ambient air temperature, C
    "time",             # s
    "accel",            # vehicle acceleration averaged over the last period, m/s^2
    "lock_events",      # slip -> stick transitions in the last period
    "lurch",            # |d slip / dt| just before the last lock-up, rad/s^2
    "gear_out_time",    # time of the last gear-out, s (NaN before)
    "gear_in_time",     # time of the last gear-in, s (NaN before)
    "work_engine",      # cumulative engine work, J
    "work_friction",    # cumulative clutch slip dissipation, J
    "work_damping",     # cumulative viscous damping dissipation, J
    "work_road",        # cumulative road-load work, J
    "work_sync",        # cumulative synchroniser dissipation, J
    "t_e_undelivered",  # |command - what the engine's envelope allows| of the last period, N m
    # ---- vehicle fidelity (constant at the paper fidelity) -------------------------------
    "phi_damper",       # clutch-disc damper twist, rad (at the disc)
    "phi_shaft",        # half-shaft twist, rad (at the wheels)
    "T_shaft",          # torque the compliance transmits at the wheels, N m
    "T_e_lag",          # engine torque request after the delay and the manifold lag, N m
    "governor_integral",  # idle governor's accumulated speed deficit, rad
    "x_play",           # actuator reference after the linkage's play, mm
    "work_compliance",  # cumulative dissipation in the damper and shaft damping, J
    "sync_engage_left",  # after synchronism: time until the dog teeth mesh, s (0: not yet)
)
#: command histories (vehicle fidelity's transport delays): slot 0 is the newest period
HISTORY = 16
STATE_NAMES = STATE_NAMES + tuple(f"t_e_cmd_hist_{k}" for k in range(HISTORY)) + tuple(
    f"x_to_ref_hist_{k}" for k in range(HISTORY))
N_STATE = len(STATE_NAMES)
(
    OMEGA_E, OMEGA_C, OMEGA_W, X_TO, X_TO_REF, T_E, T_E_CMD, T_FC, GEAR, TARGET_GEAR, LOCKED,
    NEUTRAL_TIME, THETA_CM, THETA_CS, THETA_A, TIME, ACCEL, LOCK_EVENTS, LURCH, GEAR_OUT_TIME,
    GEAR_IN_TIME, WORK_ENGINE, WORK_FRICTION, WORK_DAMPING, WORK_ROAD, WORK_SYNC,
    T_E_UNDELIVERED, PHI_DAMPER, PHI_SHAFT, T_SHAFT, T_E_LAG, GOVERNOR_INTEGRAL, X_PLAY,
    WORK_COMPLIANCE, SYNC_ENGAGE_LEFT,
) = range(35)
T_E_CMD_HIST = 35
X_TO_REF_HIST = T_E_CMD_HIST + HISTORY

#: ``fidelity`` argument of the compiled step: the paper's rigid 2-DOF plant, or the vehicle
PAPER, VEHICLE = 0, 1
FIDELITIES = {"paper": PAPER, "vehicle": VEHICLE}

_MAX_EVENTS = 8  # events located inside one substep; past that the rest is integrated plainly


@njit
def _advance(s, pv, t_e, tau, d_we, d_wc, d_ww, t_fc, t_road, t_sync, sync_ratio):
    """Move the speeds by (d_we, d_wc, d_ww) * tau and book the work of each torque."""
    we0, wc0, ww0 = s[OMEGA_E], s[OMEGA_C], s[OMEGA_W]
    s[OMEGA_E] = we0 + d_we * tau
    s[OMEGA_C] = wc0 + d_wc * tau
    s[OMEGA_W] = ww0 + d_ww * tau
    we_mean = 0.5 * (we0 + s[OMEGA_E])
    wc_mean = 0.5 * (wc0 + s[OMEGA_C])
    ww_mean = 0.5 * (ww0 + s[OMEGA_W])
    s[WORK_ENGINE] += t_e * we_mean * tau
    s[WORK_FRICTION] += t_fc * (we_mean - wc_mean) * tau
    s[WORK_DAMPING] += (pv[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * we0 * we_mean
                        + pv[L.DRIVELINE_GEARBOX_DAMPING_NMS_RAD] * wc0 * wc_mean) * tau
    s[WORK_ROAD] += t_road * ww_mean * tau
    s[WORK_SYNC] -= t_sync * (wc_mean - sync_ratio * ww_mean) * tau


@njit
def static_capacity(force, fade, pv):
    """Torque a sticking clutch can hold [N m]: zero-slip capacity times the breakaway ratio."""
    return torque_capacity_faded(force, 0.0, fade, pv) * pv[L.FRICTION_BREAKAWAY_RATIO]


@njit
def _rates(s, pv, t_e, force, fade, t_shaft=0.0, compliant=False):
    """Decide stick or slip at the current state and return the speed derivatives.

    Rigid (the paper): in gear the wheels turn with the primary shaft (eq. 6-8). Compliant
    (vehicle fidelity): the disc and primary shaft (J_c + J_a1) carry the clutch torque, the
    gearbox drag and ``t_shaft`` / r, the wheel side (J_a2 + J_w) carries ``t_shaft`` and the
    road load (``t_shaft`` at the wheels, held over the step). In neutral both are the same.

    Returns (d_we, d_wc, d_ww, t_fc, t_road, t_sync, sync_ratio, ratio); sets ``locked``.
    """
    gear = int(s[GEAR])
    we, wc, ww = s[OMEGA_E], s[OMEGA_C], s[OMEGA_W]
    j_e = engine_inertia(pv)
    j_w = wheel_side_inertia(pv)
    b_g = pv[L.DRIVELINE_GEARBOX_DAMPING_NMS_RAD]
    t_road = road_load_torque(ww, pv)
    t_sync = 0.0
    sync_ratio = 0.0
    if gear > 0:
        ratio = total_ratio(gear, pv)
        if compliant:
            j_c = primary_side_inertia(pv)
            t_secondary = -b_g * wc - t_shaft / ratio
        else:
            j_c = clutch_side_inertia(ratio, pv)
            t_secondary = -b_g * wc - t_road / ratio
    else:
        ratio = 0.0
        j_c = primary_side_inertia(pv)
        target = int(s[TARGET_GEAR])
        # the synchroniser works only with the clutch open (capacity below the release
        # torque): it is sized for the primary shaft, not to brake the engine
        if (target > 0 and s[NEUTRAL_TIME] >= pv[L.DRIVELINE_NEUTRAL_TIME_S]
                and torque_capacity_faded(force, 0.0, fade, pv)
                <= pv[L.DRIVELINE_GEAR_RELEASE_TORQUE_NM]):
            sync_ratio = total_ratio(target, pv)
            t_sync = -np.sign(wc - sync_ratio * ww) * pv[L.DRIVELINE_SYNCHRONIZER_TORQUE_NM]
            if compliant:
                t_sync *= _cone_torque_share(s, pv)
        t_secondary = -b_g * wc + t_sync
    t_primary = t_e - pv[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * we
    slip = we - wc
    if s[LOCKED] > 0.5 or slip == 0.0:
        d_w = (t_primary + t_secondary) / (j_e + j_c)
        t_lock = t_primary - j_e * d_w  # torque the clutch must carry to stay locked
        # static capacity: mu at zero sliding speed (only needed at stick or at zero slip),
        # times the breakaway ratio (static over kinetic; 1 in the paper's map)
        if abs(t_lock) <= static_capacity(force, fade, pv):
            if s[LOCKED] < 0.5:
                s[LOCK_EVENTS] += 1.0
            s[LOCKED] = 1.0
            return (d_w, d_w, _wheel_rate(gear, ratio, d_w, t_shaft, t_road, t_sync,
                                          sync_ratio, j_w, compliant),
                    t_lock, t_road, t_sync, sync_ratio, ratio)
        s[LOCKED] = 0.0
        direction = np.sign(t_lock)
    else:
        direction = np.sign(slip)
    t_fc = direction * torque_capacity_faded(force, abs(slip), fade, pv)
    d_we = (t_primary - t_fc) / j_e
    d_wc = (t_secondary + t_fc) / j_c
    d_ww = _wheel_rate(gear, ratio, d_wc, t_shaft, t_road, t_sync, sync_ratio, j_w, compliant)
    return d_we, d_wc, d_ww, t_fc, t_road, t_sync, sync_ratio, ratio


@njit
def _cone_torque_share(s, pv):
    """Vehicle fidelity's blocking phase: the cone torque builds with the fork force over
    ``sync_torque_rise_s`` after the fork has travelled (``neutral_time_s``), and is gone
    once the speeds have matched and the sleeve indexes through the blocker ring."""
    if s[SYNC_ENGAGE_LEFT] > 0.0:
        return 0.0
    rise = pv[L.DRIVELINE_SYNC_TORQUE_RISE_S]
    if rise <= 0.0:
        return 1.0
    return min(max((s[NEUTRAL_TIME] - pv[L.DRIVELINE_NEUTRAL_TIME_S]) / rise, 0.0), 1.0)


@njit
def _wheel_rate(gear, ratio, d_wc, t_shaft, t_road, t_sync, sync_ratio, j_w, compliant):
    """d omega_w / dt: with the primary shaft (rigid, in gear), behind the compliance, or
    coasting in neutral with the synchroniser's reaction."""
    if gear == 0:
        return (-t_road - sync_ratio * t_sync) / j_w
    if compliant:
        return (t_shaft - t_road) / j_w
    return d_wc / ratio


@njit
def _next_event(s, d_we, d_wc, d_ww, t_sync, sync_ratio, remaining, last):
    """Length of the next segment of a substep and the event that ends it: 1 the slip
    reaches zero, 2 the synchroniser has matched the speeds, 0 neither (or the last
    segment allowed). Returns (tau, event, slip_rate)."""
    tau = remaining
    event = 0
    slip = s[OMEGA_E] - s[OMEGA_C]
    slip_rate = d_we - d_wc
    if s[LOCKED] < 0.5 and slip * slip_rate < 0.0 and abs(slip) <= abs(slip_rate) * tau:
        tau = abs(slip / slip_rate)
        event = 1
    if t_sync != 0.0:
        mismatch = s[OMEGA_C] - sync_ratio * s[OMEGA_W]
        rate = d_wc - sync_ratio * d_ww
        if mismatch * rate < 0.0 and abs(mismatch) <= abs(rate) * tau:
            tau = abs(mismatch / rate)
            event = 2
    if last:
        tau = remaining
        event = 0
    return tau, event, slip_rate


@njit
def _substep(s, pv, t_e, fade, h):
    """Integrate the driveline over h seconds, locating lock-up and gear-in exactly."""
    force = clamp_force(s[X_TO], s[THETA_CS], pv)
    remaining = h
    for it in range(_MAX_EVENTS):
        if remaining <= 0.0:
            break
        d_we, d_wc, d_ww, t_fc, t_road, t_sync, sync_ratio, ratio = _rates(
            s, pv, t_e, force, fade)
        tau, event, slip_rate = _next_event(s, d_we, d_wc, d_ww, t_sync, sync_ratio,
                                            remaining, it == _MAX_EVENTS - 1)
        _advance(s, pv, t_e, tau, d_we, d_wc, d_ww, t_fc, t_road, t_sync, sync_ratio)
        s[T_FC] = t_fc
        remaining -= tau
        if event == 1:
            # the speeds meet: make the slip exactly zero; the next pass decides stick/slip
            s[OMEGA_C] = s[OMEGA_E]
            if ratio > 0.0:
                s[OMEGA_W] = s[OMEGA_C] / ratio
            s[LURCH] = abs(slip_rate)
        elif event == 2:
            _engage_gear(s, pv)


@njit
def _engage_gear(s, pv):
    """The synchroniser has matched speeds: the requested gear engages."""
    s[GEAR] = s[TARGET_GEAR]
    s[OMEGA_W] = s[OMEGA_C] / total_ratio(int(s[GEAR]), pv)
    s[NEUTRAL_TIME] = 0.0
    s[GEAR_IN_TIME] = s[TIME]


@njit
def _gearbox_after_substep(s, pv, h):
    """Clock and gear actuator after a substep: the dog clutch comes out once a new gear is
    requested and the clutch is open (at vehicle fidelity the compliance then relaxes, its
    energy booked as damping); in neutral the shift's time runs."""
    s[TIME] += h
    gear = int(s[GEAR])
    if gear == 0:
        s[NEUTRAL_TIME] += h
    elif (int(s[TARGET_GEAR]) != gear
          and abs(s[T_FC]) <= pv[L.DRIVELINE_GEAR_RELEASE_TORQUE_NM]):
        s[GEAR] = 0.0  # dog clutch out: the primary shaft is free, the vehicle coasts
        s[NEUTRAL_TIME] = 0.0
        s[GEAR_OUT_TIME] = s[TIME]


@njit
def _end_of_period(s, pv, dt, friction_start, ww_start, thermal_dynamics):
    """Temperatures on the period's slip power (facings only with ``thermal_dynamics``;
    the cushion by eq. 3) and the vehicle acceleration averaged over the period."""
    friction_power = (s[WORK_FRICTION] - friction_start) / dt
    theta_cm = s[THETA_CM]
    if thermal_dynamics:
        s[THETA_CM] = facing_temperature_step(theta_cm, s[THETA_A], friction_power, dt, pv)
    s[THETA_CS] = cushion_temperature_step(s[THETA_CS], theta_cm, s[THETA_A], dt, pv)
    s[ACCEL] = pv[L.VEHICLE_WHEEL_RADIUS_M] * (s[OMEGA_W] - ww_start) / dt


# ---- vehicle fidelity ------------------------------------------------------------------
@njit
def _twist(s, pv, ratio, wc0, ww0, tau):
    """Move the compliance over tau along the segment's mean speeds; book its damping."""
    phi_d, phi_s = s[PHI_DAMPER], s[PHI_SHAFT]
    if ratio > 0.0:
        rel = 0.5 * (wc0 + s[OMEGA_C]) / ratio - 0.5 * (ww0 + s[OMEGA_W])
        new_d, new_s = compliance_step(phi_d, phi_s, rel, ratio, tau, pv)
    else:
        new_d, new_s = compliance_relax(phi_d, phi_s, tau, pv)
    if tau > 0.0:
        rate_d = (new_d - phi_d) / tau
        rate_s = (new_s - phi_s) / tau
        s[WORK_COMPLIANCE] += (pv[L.COMPLIANCE_DAMPER_DAMPING_NMS_RAD] * rate_d * rate_d
                               + pv[L.COMPLIANCE_HALFSHAFT_DAMPING_NMS_RAD] * rate_s * rate_s
                               ) * tau
    s[PHI_DAMPER] = new_d
    s[PHI_SHAFT] = new_s



@njit
def set_twist_for_torque(s, t_shaft, ratio, pv):
    """Twist the damper and the half-shafts so that they carry ``t_shaft`` [N m at the
    wheels] at rest relative to each other (a start without a spurious ring)."""
    s[PHI_SHAFT] = t_shaft / pv[L.COMPLIANCE_HALFSHAFT_STIFFNESS_NM_RAD]
    s[PHI_DAMPER] = damper_twist_for_torque(t_shaft / ratio, pv)
    s[T_SHAFT] = t_shaft

@njit
def _shaft_torque(s, pv, ahead=0.0):
    """Torque the compliance transmits at the wheels [N m], 0 in neutral; with ``ahead`` > 0
    at the twists predicted that far ahead at the current rates (half a substep: held over
    the substep, it makes the speed update second order in h, the midpoint rule)."""
    gear = int(s[GEAR])
    if gear == 0:
        return 0.0
    ratio = total_ratio(gear, pv)
    rel = s[OMEGA_C] / ratio - s[OMEGA_W]
    phi_d, phi_s = s[PHI_DAMPER], s[PHI_SHAFT]
    if ahead > 0.0:
        phi_d, phi_s = compliance_step(phi_d, phi_s, rel, ratio, ahead, pv)
    return shaft_torque(phi_d, phi_s, rel, ratio, pv)


@njit
def _substep_compliant(s, pv, t_e, fade, h):
    """:func:`_substep` for the compliant driveline: the shaft torque is held over the
    substep (taken at its midpoint), the twists follow each segment's mean speeds."""
    force = clamp_force(s[X_TO], s[THETA_CS], pv)
    t_shaft = _shaft_torque(s, pv, 0.5 * h)
    s[T_SHAFT] = t_shaft
    remaining = h
    for it in range(_MAX_EVENTS):
        if remaining <= 0.0:
            break
        d_we, d_wc, d_ww, t_fc, t_road, t_sync, sync_ratio, ratio = _rates(
            s, pv, t_e, force, fade, t_shaft, True)
        tau, event, slip_rate = _next_event(s, d_we, d_wc, d_ww, t_sync, sync_ratio,
                                            remaining, it == _MAX_EVENTS - 1)
        wc0, ww0 = s[OMEGA_C], s[OMEGA_W]
        _advance(s, pv, t_e, tau, d_we, d_wc, d_ww, t_fc, t_road, t_sync, sync_ratio)
        _twist(s, pv, ratio, wc0, ww0, tau)
        s[T_FC] = t_fc
        remaining -= tau
        if event == 1:
            s[OMEGA_C] = s[OMEGA_E]       # the wheels are behind the compliance: left alone
            s[LURCH] = abs(slip_rate)
        elif event == 2:
            # synchronised: the sleeve indexes through the blocker ring; the dog teeth mesh
            # sync_engage_time_s later (_advance_compliant), whatever the speeds do meanwhile
            s[SYNC_ENGAGE_LEFT] = max(pv[L.DRIVELINE_SYNC_ENGAGE_TIME_S], 1e-12)


@njit
def _delayed(s, first, value, delay, dt):
    """Push ``value`` into the history at ``first`` (slot 0 newest); the value ``delay`` ago.

    Linear interpolation between periods; the history holds HISTORY - 1 periods.
    """
    for k in range(HISTORY - 1, 0, -1):
        s[first + k] = s[first + k - 1]
    s[first] = value
    pos = min(delay / dt, HISTORY - 1.0)
    i = int(pos)
    if i >= HISTORY - 1:
        return s[first + HISTORY - 1]
    f = pos - i
    return (1.0 - f) * s[first + i] + f * s[first + i + 1]


@njit
def _engine_vehicle(s, pv, command, dt):
    """Engine torque of the next period for a ``command`` already inside [T_e^min, T_e^max]:
    transport delay, manifold lag and idle governor, then the rate limit and envelope of
    :func:`engine_torque`. Returns T_e."""
    delayed = _delayed(s, T_E_CMD_HIST, command, pv[L.ENGINE_TORQUE_DELAY_S], dt)
    governor, s[GOVERNOR_INTEGRAL] = idle_governor(s[OMEGA_E], s[GOVERNOR_INTEGRAL], dt, pv)
    lag = manifold_lag(delayed + governor, s[T_E_LAG], dt, pv)
    s[T_E_LAG] = lag
    return engine_torque(lag, s[T_E], s[OMEGA_E], dt, pv)


@njit
def _actuator_half_substep(s, pv, h, max_move):
    """The bearing's first-order lag towards the play's output over h / 2, at most
    ``max_move`` mm (the rate limit); the clamp load is taken between two such halves."""
    x0 = s[X_TO]
    s[X_TO] = min(max(actuator_step(x0, s[X_PLAY], 0.5 * h, pv), x0 - max_move), x0 + max_move)


@njit
def _advance_compliant(s, pv, engine_torque_cmd, x_to_ref, thermal_dynamics):
    """:func:`advance_vehicle` at vehicle fidelity (see the ``fidelity`` table there)."""
    dt = pv[L.SCENARIO_CONTROL_PERIOD_S]
    n_sub = int(pv[L.SCENARIO_SUBSTEPS])
    h = dt / n_sub
    # a command outside the engine's envelope at this speed cannot be delivered (the lag is
    # the engine's dynamics, not a violation)
    cmd = min(max(engine_torque_cmd, pv[L.ENGINE_TORQUE_MIN_NM]), pv[L.ENGINE_TORQUE_MAX_NM])
    feasible = min(max(cmd, motoring_torque(s[OMEGA_E], pv)), full_load_torque(s[OMEGA_E], pv))
    s[T_E_UNDELIVERED] = abs(engine_torque_cmd - feasible)
    t_e = _engine_vehicle(s, pv, cmd, dt)
    s[T_E_CMD] = engine_torque_cmd
    s[T_E] = t_e
    s[X_TO_REF] = x_to_ref
    s[LOCK_EVENTS] = 0.0
    # actuator: dead time, then the linkage's play, then the lag with a rate limit
    ref = _delayed(s, X_TO_REF_HIST, x_to_ref, pv[L.ACTUATOR_DEAD_TIME_S], dt)
    s[X_PLAY] = play_operator(s[X_PLAY], ref, pv[L.ACTUATOR_PLAY_MM])
    max_move = 0.5 * h * pv[L.ACTUATOR_RATE_LIMIT_MM_S]
    ww_start = s[OMEGA_W]
    friction_start = s[WORK_FRICTION]
    fade = temperature_factor(s[THETA_CM], pv)
    t_crank = delivered_torque(t_e, pv)
    for _ in range(n_sub):
        _actuator_half_substep(s, pv, h, max_move)
        _substep_compliant(s, pv, t_crank, fade, h)
        _actuator_half_substep(s, pv, h, max_move)
        _gearbox_after_substep(s, pv, h)
        if s[SYNC_ENGAGE_LEFT] > 0.0:
            s[SYNC_ENGAGE_LEFT] -= h
            if s[SYNC_ENGAGE_LEFT] <= 1e-12:
                # the dog teeth mesh: a speed difference left is the compliance's to take
                s[SYNC_ENGAGE_LEFT] = 0.0
                s[GEAR] = s[TARGET_GEAR]
                s[NEUTRAL_TIME] = 0.0
                s[GEAR_IN_TIME] = s[TIME]
    s[T_SHAFT] = _shaft_torque(s, pv)
    _end_of_period(s, pv, dt, friction_start, ww_start, thermal_dynamics)


# called, not inlined: the serial and the parallel build of step_batch (and every other
# kernel stepping a row) then share one compiled step; inlined, numba compiled the whole
# step once per caller, and its parfor passes walked it in the parallel build
@njit(inline="never")
def advance_vehicle(s, pv, engine_torque_cmd, x_to_ref, thermal_dynamics, fidelity=PAPER):
    """Advance one vehicle (state row ``s``, parameter row ``pv``) by one control period.

    ``engine_torque_cmd`` [N m] is rate limited and held inside the engine envelope;
    ``x_to_ref`` [mm] is the actuator reference. With ``thermal_dynamics`` the facing
    temperature follows its heat balance, otherwise it stays as imposed; the cushion spring
    always follows eq. (3).

    ``fidelity``: :data:`PAPER` (the paper's rigid 2-DOF driveline with an ideal engine and
    actuator) or :data:`VEHICLE` (:func:`_advance_compliant`: clutch-disc damper and
    half-shafts, engine delay / lag / idle governor, actuator dead time / play / rate limit).
    """
    if fidelity == VEHICLE:
        _advance_compliant(s, pv, engine_torque_cmd, x_to_ref, thermal_dynamics)
        return
    dt = pv[L.SCENARIO_CONTROL_PERIOD_S]
    n_sub = int(pv[L.SCENARIO_SUBSTEPS])
    h = dt / n_sub
    t_e = engine_torque(engine_torque_cmd, s[T_E], s[OMEGA_E], dt, pv)
    s[T_E_UNDELIVERED] = abs(engine_torque_cmd - t_e)
    s[T_E_CMD] = engine_torque_cmd
    s[T_E] = t_e
    s[X_TO_REF] = x_to_ref
    s[LOCK_EVENTS] = 0.0
    ww_start = s[OMEGA_W]
    friction_start = s[WORK_FRICTION]
    fade = temperature_factor(s[THETA_CM], pv)  # theta_cm is held over the period
    t_crank = delivered_torque(t_e, pv)
    for _ in range(n_sub):
        # clamp load at the actuator's mid-substep position (midpoint rule: the throwout
        # bearing moves fastest of all states, and the start-of-step load lags it by h/2)
        s[X_TO] = actuator_step(s[X_TO], x_to_ref, 0.5 * h, pv)
        _substep(s, pv, t_crank, fade, h)
        s[X_TO] = actuator_step(s[X_TO], x_to_ref, 0.5 * h, pv)
        _gearbox_after_substep(s, pv, h)
    _end_of_period(s, pv, dt, friction_start, ww_start, thermal_dynamics)


@njit_batch
def step_batch(states, params, engine_torque_cmd, x_to_ref, thermal_dynamics, fidelity):
    """Advance every row of ``states`` (N, N_STATE) by one control period, in place."""
    for i in numba.prange(states.shape[0]):
        advance_vehicle(states[i], params[i], engine_torque_cmd[i], x_to_ref[i],
                        thermal_dynamics, fidelity)


@njit
def init_vehicle(s, pv, engaged, omega_e, theta_cm, theta_cs, theta_a, fidelity=PAPER):
    """Put one vehicle at the start of a manoeuvre.

    Launch (``engaged`` False): engine at ``omega_e`` (idle), vehicle at rest in 1st gear,
    clutch held at the TCU's kiss point, engine torque balancing its own damping.
    Engaged: 1st gear locked at ``omega_e``, clutch fully closed.
    """
    s[:] = 0.0
    s[OMEGA_E] = omega_e
    s[GEAR] = 1.0
    s[TARGET_GEAR] = 1.0
    s[THETA_CM] = theta_cm
    s[THETA_CS] = theta_cs
    s[THETA_A] = theta_a
    s[GEAR_OUT_TIME] = np.nan
    s[GEAR_IN_TIME] = np.nan
    s[LURCH] = np.nan
    if engaged:
        s[OMEGA_C] = omega_e
        s[OMEGA_W] = omega_e / total_ratio(1, pv)
        s[X_TO] = pv[L.ACTUATOR_STROKE_MAX_MM]
        s[LOCKED] = 1.0
        s[T_E] = pv[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * omega_e
    else:
        s[X_TO] = kiss_point_mm(pv[L.TCU_CALIBRATION_TEMPERATURE_C], pv)
        s[T_E] = pv[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * omega_e
    s[X_TO_REF] = s[X_TO]
    s[T_E_CMD] = s[T_E]
    s[T_E_LAG] = s[T_E]
    s[X_PLAY] = s[X_TO_REF]
    for k in range(HISTORY):
        s[T_E_CMD_HIST + k] = s[T_E]
        s[X_TO_REF_HIST + k] = s[X_TO_REF]
    if fidelity == VEHICLE and engaged:
        # cruising in 1st: the compliance already carries the road load (no start transient)
        ratio = total_ratio(1, pv)
        t_shaft = road_load_torque(s[OMEGA_W], pv)
        set_twist_for_torque(s, t_shaft, ratio, pv)
        cruise = (pv[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * omega_e
                  + pv[L.DRIVELINE_GEARBOX_DAMPING_NMS_RAD] * omega_e + t_shaft / ratio)
        # a steep descent can need more braking than the engine has: start at its limit
        # (the car then accelerates from t = 0) rather than with an undeliverable torque
        low = max(pv[L.ENGINE_TORQUE_MIN_NM], motoring_torque(omega_e, pv))
        high = min(pv[L.ENGINE_TORQUE_MAX_NM], full_load_torque(omega_e, pv))
        s[T_E] = min(max(cruise, low), high)
        s[T_E_CMD] = s[T_E]
        s[T_E_LAG] = s[T_E]
        for k in range(HISTORY):
            s[T_E_CMD_HIST + k] = s[T_E]


def kinetic_energy(states: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Kinetic energy [J] of each vehicle from its speeds and the physical inertias."""
    states = np.atleast_2d(states)
    params = np.atleast_2d(params)
    out = np.empty(states.shape[0])
    for i in range(states.shape[0]):
        pv = params[i]
        out[i] = 0.5 * (engine_inertia(pv) * states[i, OMEGA_E] ** 2
                        + primary_side_inertia(pv) * states[i, OMEGA_C] ** 2
                        + wheel_side_inertia(pv) * states[i, OMEGA_W] ** 2)
    return out


def potential_energy(states: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Energy [J] stored in the compliance (damper and half-shaft springs) of each vehicle;
    zero at the paper fidelity."""
    states = np.atleast_2d(states)
    params = np.atleast_2d(params)
    return np.array([compliance_potential_J(states[i, PHI_DAMPER], states[i, PHI_SHAFT],
                                            params[i]) for i in range(states.shape[0])])


def dissipated_energy(states: np.ndarray) -> np.ndarray:
    """Energy [J] every loss has taken so far: slip, viscous drag, road load, synchroniser and
    the compliance's damping (the booked works; engine work minus this minus the stores'
    change is the energy balance's error)."""
    states = np.atleast_2d(states)
    return (states[:, WORK_FRICTION] + states[:, WORK_DAMPING] + states[:, WORK_ROAD]
            + states[:, WORK_SYNC] + states[:, WORK_COMPLIANCE])


def resolve_fidelity(fidelity: str) -> int:
    """``"paper"`` or ``"vehicle"`` -> the compiled step's code; anything else is an error."""
    if fidelity not in FIDELITIES:
        raise ValueError(f"fidelity must be one of {sorted(FIDELITIES)}, got {fidelity!r}")
    return FIDELITIES[fidelity]


class Plant:
    """N vehicles stepped together; the Python face of :func:`step_batch`.

    >>> plant = Plant(n=4)
    >>> plant.reset(engaged=False, theta_cm=80.0, theta_cs=80.0)
    >>> plant.step(engine_torque_Nm=np.full(4, 60.0), x_to_ref_mm=np.full(4, 6.0))
    >>> plant["omega_e"].shape
    (4,)
    """

    def __init__(self, n: int = 1, params: ClutchParams | str | None = None,
                 thermal_dynamics: bool = False, fidelity: str = "paper"):
        if int(n) < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self.fidelity = fidelity
        self._fidelity = resolve_fidelity(fidelity)
        self.n = int(n)
        self.params = load_params(params)
        self.thermal_dynamics = bool(thermal_dynamics)
        self.param_rows = np.tile(pack(self.params), (self.n, 1))
        self.states = np.zeros((self.n, N_STATE))

    def reset(self, engaged: bool = False, omega_e=None, theta_cm=80.0, theta_cs=80.0,
              theta_a=None) -> None:
        """Start every vehicle at a launch (idle, at rest) or engaged in 1st gear.

        ``theta_a`` defaults to the ambient that keeps (theta_cm, theta_cs) a steady state of
        eq. (1) (see :func:`clutch_gym.physics.thermal.implied_ambient_C`).
        """
        from clutch_gym.physics.thermal import implied_ambient_C

        n = self.n
        if omega_e is None:
            omega_e = (self.params.scenario.upshift_start_speed_rad_s if engaged
                       else self.params.engine.idle_speed_rad_s)
        omega_e = np.broadcast_to(np.asarray(omega_e, float), (n,))
        theta_cm = np.broadcast_to(np.asarray(theta_cm, float), (n,))
        theta_cs = np.broadcast_to(np.asarray(theta_cs, float), (n,))
        if theta_a is None:
            theta_a = np.array([implied_ambient_C(theta_cm[i], theta_cs[i], self.param_rows[i])
                                for i in range(n)])
        theta_a = np.broadcast_to(np.asarray(theta_a, float), (n,))
        for i in range(n):
            init_vehicle(self.states[i], self.param_rows[i], bool(engaged), omega_e[i],
                         theta_cm[i], theta_cs[i], theta_a[i], self._fidelity)

    def step(self, engine_torque_Nm, x_to_ref_mm) -> None:
        """Advance all vehicles by one control period."""
        t_e = np.ascontiguousarray(np.broadcast_to(np.asarray(engine_torque_Nm, float), (self.n,)))
        x = np.ascontiguousarray(np.broadcast_to(np.asarray(x_to_ref_mm, float), (self.n,)))
        step_batch(self.states, self.param_rows, t_e, x, self.thermal_dynamics, self._fidelity)

    def request_gear(self, gear: int) -> None:
        """Ask the gearbox for another gear (the shift starts once the clutch opens)."""
        self.states[:, TARGET_GEAR] = float(gear)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.states[:, STATE_NAMES.index(name)]

