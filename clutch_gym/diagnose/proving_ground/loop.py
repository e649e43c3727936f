"""One manoeuvre, compiled: the truth plant at 1 ms, sensors and controllers at 10 ms, the
logger every ``stride`` ms.

=============  =============================================================================
rate           what happens at that instant (in this order)
=============  =============================================================================
every 10 ms    thermal step of the period just ended; TCU thermal estimate; speeds read from
               the tooth wheels; driver + ECU + TCU task (closed loop) or the recorded
               commands (open loop); commands held until the next task
every stride   a logger row: the readings, the commands in force, the engaged gear, the
               truth (for the answer key and the checks)
every 1 ms     truth RK4 step; tooth edges registered
=============  =============================================================================

Closed loop runs the controllers; open loop replays the ticks of a closed-loop run (bearing
command, ECU torque, target gear, pedal) and its gear sequence (dog-out and gear-in instants,
``init[I_FORCE_OUT / I_FORCE_IN]``) through a truth with other effects, for the answer key's
effect-to-noise ratios. Both paths share every line of the plant.
"""

from __future__ import annotations

import math

import numpy as np

from clutch_gym import layout as L
from clutch_gym.physics.engine import delivered_torque

from . import driver as DR
from . import sensors as S
from . import truth as T
from .truth import njit

# ---- initial conditions ----------------------------------------------------------------
(I_WE, I_WC, I_GEAR, I_STUCK, I_X, I_THCM, I_THCS, I_THA, I_TECU, I_SE, I_SC,
 I_RELEASE, I_FORCE_OUT, I_FORCE_IN) = range(14)
N_I = 14
# ---- TCU thermal estimate configuration ------------------------------------------------
C_TAU, C_PERIOD, C_PHASE, C_EST_CM0, C_EST_CS0, C_SIGMA = range(6)
# ---- logger rows -----------------------------------------------------------------------
(R_T, R_WE_M, R_WC_M, R_WE_NF, R_WC_NF, R_WE, R_WC, R_WW, R_XA, R_XB, R_XREF, R_GEAR,
 R_TECU, R_TFCREF, R_THCM_EST, R_THCS_EST, R_THCM, R_THCS, R_STUCK, R_PEDAL, R_TFC,
 R_TCRANK, R_PHASE, R_WD, R_PHD, R_PHS, R_SYNC) = range(27)
N_R = 27
# ---- controller ticks ------------------------------------------------------------------
K_XREF, K_TECU, K_TARGET, K_PEDAL = range(4)
N_K = 4
# ---- summary ---------------------------------------------------------------------------
(S_LOCK, S_MIN_WE, S_MAX_WE, S_FINAL_GEAR, S_FINAL_STUCK, S_GEAR_OUT, S_GEAR_IN, S_TCU_LOCK,
 S_UNSTICK_AFTER_LOCK, S_NONFINITE) = range(10)
N_S = 10

TICK_STEPS = 10
RING = 16


@njit
def run(closed, plan, sched, pvw, pv_tcu, ev, init, tab_t, tab_x, noise_e, noise_c, sigma,
        temp_noise, temp_cfg, stride, n_rows, inputs, rows, ticks, summary):
    """Simulate one manoeuvre; fills ``rows`` (n_rows, N_R), ``ticks`` (n_ticks, N_K) and
    ``summary`` (N_S)."""
    h = T.STEP_S
    n_steps = (n_rows - 1) * stride
    y = np.zeros(T.N_Y)
    d = np.zeros(T.N_D)
    dy = np.zeros(T.N_Y)
    k1 = np.zeros(T.N_Y)
    k2 = np.zeros(T.N_Y)
    k3 = np.zeros(T.N_Y)
    k4 = np.zeros(T.N_Y)
    ytmp = np.zeros(T.N_Y)
    gear0 = int(init[I_GEAR])
    y[T.Y_WE] = init[I_WE]
    y[T.Y_WC] = init[I_WC]
    y[T.Y_WD] = init[I_WC]
    y[T.Y_WW] = init[I_WC] / T.total_ratio(gear0, pvw)
    y[T.Y_THE] = init[I_SE]
    y[T.Y_THC] = init[I_SC]
    d[T.D_GEAR] = gear0
    d[T.D_TARGET] = gear0
    d[T.D_STUCK] = init[I_STUCK]
    d[T.D_DIR] = 1.0
    d[T.D_XA] = init[I_X]
    d[T.D_XREF] = init[I_X]
    d[T.D_THCM] = init[I_THCM]
    d[T.D_THCS] = init[I_THCS]
    d[T.D_THA] = init[I_THA]
    d[T.D_THK] = init[I_THCM]
    d[T.D_A0] = pvw[L.CUSHION_PROGRESSIVITY]
    d[T.D_FIRST_STICK_T] = np.nan
    d[T.D_GEAR_OUT_T] = np.nan
    d[T.D_GEAR_IN_T] = np.nan
    d[T.D_RELEASE_T] = init[I_RELEASE]
    # open loop: the closed-loop run's gear sequence (NaN: the dog follows its own rule)
    d[T.D_FORCE_OUT_T] = np.nan if closed else init[I_FORCE_OUT]
    d[T.D_FORCE_IN_T] = np.nan if closed else init[I_FORCE_IN]
    d[T.D_BRAKED] = 1.0 if init[I_RELEASE] > 0.0 else 0.0
    d[T.D_PREV_SLIP] = y[T.Y_WE] - y[T.Y_WC]
    T.update_held(d, pvw, ev, 0.0)
    t_crank0 = ev[T.E_ECU_GAIN] * ev[T.E_ENG_GAIN] * delivered_torque(init[I_TECU], pvw)
    d[T.D_TCRANK] = t_crank0
    d[T.D_TTARGET] = t_crank0
    T.pre_twist(y, d, pvw, ev, t_crank0)
    # for the locking torque at t = 0
    d[T.D_TFC] = t_crank0
    # ---- sensors
    e_times = np.zeros(S.NB)
    e_pos = np.zeros(S.NB)
    e_meta = np.zeros(5)
    c_times = np.zeros(S.NB)
    c_pos = np.zeros(S.NB)
    c_meta = np.zeros(5)
    S.wheel_init(e_times, e_pos, e_meta, S.ENGINE_TEETH, S.ENGINE_MISSING, init[I_SE],
                 init[I_WE], 0.0)
    S.wheel_init(c_times, c_pos, c_meta, S.CLUTCH_TEETH, 0, init[I_SC], abs(init[I_WC]), 0.0)
    ang_e = np.zeros(RING)
    ang_c = np.zeros(RING)
    for j in range(RING):
        ang_e[(RING - j) % RING] = init[I_SE] - init[I_WE] * j * h
        ang_c[(RING - j) % RING] = init[I_SC] - init[I_WC] * j * h
    gain_e = 1.0 + ev[T.E_SENS_E]
    # ---- TCU thermal estimate
    f_cm = temp_cfg[C_EST_CM0]
    f_cs = temp_cfg[C_EST_CS0]
    held_cm = math.floor(f_cm / S.TEMPERATURE_QUANTUM_C + 0.5) * S.TEMPERATURE_QUANTUM_C
    held_cs = math.floor(f_cs / S.TEMPERATURE_QUANTUM_C + 0.5) * S.TEMPERATURE_QUANTUM_C
    next_update = temp_cfg[C_PHASE]
    i_update = 0
    a_filt = 1.0 - math.exp(-DR.TICK_S / temp_cfg[C_TAU])
    # ---- controllers
    ts = np.zeros(DR.N_T)
    DR.controller_init(ts, plan, init[I_TECU])
    # ---- bookkeeping
    row = 0
    tick = 0
    min_we = 1e9
    max_we = -1e9
    lock_t = np.nan
    unstick = 0
    prev_stuck = d[T.D_STUCK] > 0.5
    nonfinite = 0
    we_m = 0.0
    wc_m = 0.0
    for n in range(n_steps + 1):
        t = n * h
        is_tick = n % TICK_STEPS == 0
        is_row = n % stride == 0
        if is_tick or is_row:
            we_m = S.reading(gain_e * S.wheel_read(e_times, e_pos, e_meta, t), sigma * noise_e[n])
            wc_m = S.reading(S.wheel_read(c_times, c_pos, c_meta, t), sigma * noise_c[n])
        if is_tick:
            if n > 0:
                T.thermal_tick(y, d, pvw, ev, DR.TICK_S)
            f_cm += (d[T.D_THCM] - f_cm) * a_filt
            f_cs += (d[T.D_THCS] - f_cs) * a_filt
            if t >= next_update - 1e-9:
                nz = temp_noise.shape[0]
                v = f_cm + temp_cfg[C_SIGMA] * temp_noise[(2 * i_update) % nz]
                held_cm = math.floor(v / S.TEMPERATURE_QUANTUM_C + 0.5) * S.TEMPERATURE_QUANTUM_C
                v = f_cs + temp_cfg[C_SIGMA] * temp_noise[(2 * i_update + 1) % nz]
                held_cs = math.floor(v / S.TEMPERATURE_QUANTUM_C + 0.5) * S.TEMPERATURE_QUANTUM_C
                i_update += 1
                next_update += temp_cfg[C_PERIOD]
            if closed:
                DR.controller_tick(ts, t, we_m, wc_m, held_cm, int(d[T.D_GEAR]), plan, sched,
                                   tab_t, tab_x, pv_tcu)
                x_ref = ts[DR.T_XREF]
                t_ecu = ts[DR.T_TECU]
                target = ts[DR.T_TARGET]
                pedal = ts[DR.T_PEDAL_EFF]
            else:
                x_ref = inputs[tick, K_XREF]
                t_ecu = inputs[tick, K_TECU]
                target = inputs[tick, K_TARGET]
                pedal = inputs[tick, K_PEDAL]
            ticks[tick, K_XREF] = x_ref
            ticks[tick, K_TECU] = t_ecu
            ticks[tick, K_TARGET] = target
            ticks[tick, K_PEDAL] = pedal
            tick += 1
            d[T.D_XREF] = x_ref
            d[T.D_TTARGET] = ev[T.E_ECU_GAIN] * ev[T.E_ENG_GAIN] * delivered_torque(t_ecu, pvw)
            d[T.D_TARGET] = target
            d[T.D_PEDAL] = pedal
        if is_row:
            i0 = n % RING
            i1 = (n - 10) % RING
            r = rows[row]
            r[R_T] = t
            r[R_WE_M] = we_m
            r[R_WC_M] = wc_m
            r[R_WE_NF] = gain_e * (ang_e[i0] - ang_e[i1]) / (10 * h)
            r[R_WC_NF] = (ang_c[i0] - ang_c[i1]) / (10 * h)
            r[R_WE] = y[T.Y_WE]
            r[R_WC] = y[T.Y_WC]
            r[R_WW] = y[T.Y_WW]
            r[R_XA] = d[T.D_XA]
            r[R_XB] = d[T.D_XB]
            r[R_XREF] = d[T.D_XREF]
            r[R_GEAR] = d[T.D_GEAR]
            r[R_TECU] = ticks[tick - 1, K_TECU]
            r[R_TFCREF] = ts[DR.T_TFCREF]
            r[R_THCM_EST] = held_cm
            r[R_THCS_EST] = held_cs
            r[R_THCM] = d[T.D_THCM]
            r[R_THCS] = d[T.D_THCS]
            r[R_STUCK] = d[T.D_STUCK]
            r[R_PEDAL] = d[T.D_PEDAL]
            r[R_TFC] = d[T.D_TFC]
            r[R_TCRANK] = d[T.D_TCRANK]
            r[R_PHASE] = ts[DR.T_PHASE]
            r[R_WD] = y[T.Y_WD]
            r[R_PHD] = y[T.Y_PHD]
            r[R_PHS] = y[T.Y_PHS]
            r[R_SYNC] = d[T.D_SYNC]
            row += 1
        if n == n_steps:
            break
        th_c0 = y[T.Y_THC]
        T.step(y, d, pvw, ev, dy, k1, k2, k3, k4, ytmp)
        # tooth edges over the step just done
        S.wheel_advance(e_times, e_pos, e_meta, y[T.Y_THE], t, h)
        S.wheel_advance(c_times, c_pos, c_meta, c_meta[S.M_S] + abs(y[T.Y_THC] - th_c0), t, h)
        ang_e[(n + 1) % RING] = y[T.Y_THE]
        ang_c[(n + 1) % RING] = y[T.Y_THC]
        we = y[T.Y_WE]
        if not math.isfinite(we) or not math.isfinite(y[T.Y_WC]):
            nonfinite = 1
            break
        min_we = min(min_we, we)
        max_we = max(max_we, we)
        stuck = d[T.D_STUCK] > 0.5
        if stuck and not prev_stuck:
            if plan[DR.P_KIND] == DR.LAUNCH:
                if np.isnan(lock_t) and t > plan[DR.P_T_GO]:
                    lock_t = t + h
            elif not np.isnan(d[T.D_GEAR_IN_T]) and np.isnan(lock_t):
                lock_t = t + h
        if prev_stuck and not stuck and not np.isnan(lock_t):
            unstick += 1
        prev_stuck = stuck
    summary[S_LOCK] = lock_t
    summary[S_MIN_WE] = min_we
    summary[S_MAX_WE] = max_we
    summary[S_FINAL_GEAR] = d[T.D_GEAR]
    summary[S_FINAL_STUCK] = d[T.D_STUCK]
    summary[S_GEAR_OUT] = d[T.D_GEAR_OUT_T]
    summary[S_GEAR_IN] = d[T.D_GEAR_IN_T]
    summary[S_TCU_LOCK] = ts[DR.T_LOCK_T]
    summary[S_UNSTICK_AFTER_LOCK] = unstick
    summary[S_NONFINITE] = nonfinite
