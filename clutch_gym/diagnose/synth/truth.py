"""The compiled truth plant: state layout, stick/slip Heun step with located events, the
effects' clamp, actuator, drive-shaft and drag terms (numba)."""

from __future__ import annotations

import math

import numba
import numpy as np

from clutch_gym import layout as L
from clutch_gym.diagnose.synth.effects import (
    E_ACT_TAU1,
    E_ACT_TAU2,
    E_DRAG_D0,
    E_DRAG_D1,
    E_HILL,
    E_JUD_A,
    E_JUD_F,
    E_JUD_PHASE,
    E_KISS_OFF,
    E_KISS_QUAD,
    E_LASH,
    E_SHAFT_C,
    E_SHAFT_COUL,
    E_SHAFT_K,
    E_SOFT_K,
    E_STRIB_G,
    E_STRIB_V,
)
from clutch_gym.physics.actuator import actuator_step
from clutch_gym.physics.clutch import torque_capacity_faded
from clutch_gym.physics.cushion import cushion_force, deflection_mm
from clutch_gym.physics.driveline import (
    clutch_side_inertia,
    engine_inertia,
    primary_side_inertia,
    road_load_torque,
    total_ratio,
    wheel_side_inertia,
)

__all__ = [
    "MAX_STEP_S",
    "S_WE", "S_WC", "S_WW", "S_PHI", "S_X", "S_X1", "S_THCM", "S_THCS", "S_LOCKED", "S_DIR",
    "S_GEAR", "S_TARGET", "S_TOUT", "S_SYNC", "S_TFC", "S_WFRIC", "S_TEPREV", "N_S",
    "O_WE", "O_WC", "O_WW", "O_X", "O_GEAR", "O_THCM", "O_THCS", "O_TEST", "O_TCRANK",
    "O_TFC", "O_LOCKED", "O_WEM", "O_WCM", "O_TARGET", "N_O",
]

MAX_STEP_S = 0.5e-3           # brief: truth integrator step (5 per plant substep of 2.5 ms)

# state vector of the truth plant
(S_WE, S_WC, S_WW, S_PHI, S_X, S_X1, S_THCM, S_THCS, S_LOCKED, S_DIR, S_GEAR, S_TARGET,
 S_TOUT, S_SYNC, S_TFC, S_WFRIC, S_TEPREV) = range(17)
N_S = 17
# per-tick outputs
(O_WE, O_WC, O_WW, O_X, O_GEAR, O_THCM, O_THCS, O_TEST, O_TCRANK, O_TFC, O_LOCKED, O_WEM,
 O_WCM, O_TARGET) = range(14)
N_O = 14

_MAX_EVENTS = 8  # events located inside one step (as the plant); the rest runs plainly


@numba.njit(cache=True)
def _lookup(t, y, tq, k, y_before):
    """Value held at time tq of samples (t, y), searching back from index k."""
    j = k
    while j >= 0 and t[j] > tq:
        j -= 1
    if j < 0:
        return y_before
    return y[j]


@numba.njit(cache=True)
def _clamp(x, theta_cs, pv, ev):
    """Clamp load [N] and cushion deflection [mm] with the kiss-drift and softening effects."""
    d = deflection_mm(x, theta_cs, pv)
    if ev[E_KISS_OFF] != 0.0 or ev[E_KISS_QUAD] != 0.0:
        z = (theta_cs - 80.0) / 100.0
        d += (ev[E_KISS_OFF] + ev[E_KISS_QUAD] * z * z) / pv[L.CUSHION_LEVER_RATIO]
    f = cushion_force(d, theta_cs, pv)
    if ev[E_SOFT_K] != 0.0:
        z = max((theta_cs - 80.0) / 100.0, 0.0)
        f *= max(1.0 - ev[E_SOFT_K] * z ** 1.5, 0.0)
    return f, d


@numba.njit(cache=True)
def _actuator(x, x1, u, s, pv, ev):
    """Bearing position after s seconds with the command u held: nominal lag or two lags."""
    if ev[E_ACT_TAU2] <= 0.0:
        return actuator_step(x, u, s, pv), x1
    t1 = ev[E_ACT_TAU1]
    t2 = ev[E_ACT_TAU2]
    e1 = x1 - u
    a1 = math.exp(-s / t1)
    a2 = math.exp(-s / t2)
    c = e1 * t1 / (t1 - t2)
    e = c * a1 + (x - u - c) * a2
    xn = min(max(u + e, pv[L.ACTUATOR_STROKE_MIN_MM]), pv[L.ACTUATOR_STROKE_MAX_MM])
    return xn, u + e1 * a1


@numba.njit(cache=True)
def _shaft_torque(phi, dphi, ev):
    k = ev[E_SHAFT_K]
    c = ev[E_SHAFT_C]
    lash = ev[E_LASH]
    if lash > 0.0:
        if phi > lash:
            t = max(k * (phi - lash) + c * dphi, 0.0)
        elif phi < -lash:
            t = min(k * (phi + lash) + c * dphi, 0.0)
        else:
            t = 0.0
    else:
        t = k * phi + c * dphi
    if ev[E_SHAFT_COUL] > 0.0:
        t += ev[E_SHAFT_COUL] * math.tanh(dphi / 0.05)
    return t


@numba.njit(cache=True)
def _dyn(we, wc, ww, phi, force, defl, tt, gear, target, sync_on, locked, direction,
         t_crank, fade, pv, ev):
    """Speed derivatives in the given mode.

    Returns (d_we, d_wc, d_ww, d_phi, t_fc, cap0, t_sync); for ``locked`` t_fc is the torque
    the clutch must carry to stay locked.
    """
    j_e = engine_inertia(pv)
    b_e = pv[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD]
    b_g = pv[L.DRIVELINE_GEARBOX_DAMPING_NMS_RAD]
    flex = ev[E_SHAFT_K] > 0.0
    cap0 = torque_capacity_faded(force, 0.0, fade, pv)
    t_sync = 0.0
    r_sync = 0.0
    d_phi = 0.0
    t_s = 0.0
    r = 0.0
    if gear > 0:
        r = total_ratio(gear, pv)
        if flex:
            j_c = primary_side_inertia(pv) + pv[L.DRIVELINE_SECONDARY_INERTIA_KG_M2] / (r * r)
            d_phi = wc / r - ww
            t_s = _shaft_torque(phi, d_phi, ev)
            t_sec = -b_g * wc - t_s / r
        else:
            j_c = clutch_side_inertia(r, pv)
            t_sec = -b_g * wc - road_load_torque(ww, pv) / r
    else:
        j_c = primary_side_inertia(pv)
        if sync_on and target > 0 and cap0 <= pv[L.DRIVELINE_GEAR_RELEASE_TORQUE_NM]:
            r_sync = total_ratio(target, pv)
            t_sync = -np.sign(wc - r_sync * ww) * pv[L.DRIVELINE_SYNCHRONIZER_TORQUE_NM]
        t_sec = -b_g * wc + t_sync
    t_prim = t_crank - b_e * we
    slip = we - wc
    if defl < 0.0 and (ev[E_DRAG_D0] > 0.0 or ev[E_DRAG_D1] > 0.0):
        t_d = (ev[E_DRAG_D0] + ev[E_DRAG_D1] * abs(slip)) * math.tanh(slip / 0.5)
        t_prim -= t_d
        t_sec += t_d
    if locked:
        d_w = (t_prim + t_sec) / (j_e + j_c)
        t_fc = t_prim - j_e * d_w
        d_we = d_w
        d_wc = d_w
    else:
        mult = 1.0
        if ev[E_STRIB_G] != 0.0:
            v_s = pv[L.GEOMETRY_MEAN_RADIUS_M] * abs(slip)
            mult *= 1.0 + ev[E_STRIB_G] * math.tanh(v_s / ev[E_STRIB_V])
        if ev[E_JUD_A] != 0.0:
            mult *= 1.0 + ev[E_JUD_A] * math.sin(2.0 * math.pi * ev[E_JUD_F] * tt
                                                  + ev[E_JUD_PHASE])
        t_fc = direction * torque_capacity_faded(force, abs(slip), fade * mult, pv)
        d_we = (t_prim - t_fc) / j_e
        d_wc = (t_sec + t_fc) / j_c
    if gear > 0:
        if flex:
            j_v = wheel_side_inertia(pv) - pv[L.DRIVELINE_SECONDARY_INERTIA_KG_M2]
            d_ww = (t_s - road_load_torque(ww, pv)) / j_v
        else:
            d_ww = d_wc / r
    else:
        d_ww = (-road_load_torque(ww, pv) - r_sync * t_sync) / wheel_side_inertia(pv)
    if ev[E_HILL] > 0.0 and ww <= 0.0 and d_ww < 0.0:  # hill-hold brake: no rolling back
        d_ww = 0.0
        if gear > 0 and not flex and not locked:
            d_wc = 0.0
    return d_we, d_wc, d_ww, d_phi, t_fc, cap0, t_sync


@numba.njit(cache=True)
def _coupled_inertia(gear, pv, ev):
    """Inertia the clutch drives at the primary shaft (for merging speeds at lock-up)."""
    if gear == 0:
        return primary_side_inertia(pv)
    r = total_ratio(gear, pv)
    if ev[E_SHAFT_K] > 0.0:
        return primary_side_inertia(pv) + pv[L.DRIVELINE_SECONDARY_INERTIA_KG_M2] / (r * r)
    return clutch_side_inertia(r, pv)


@numba.njit(cache=True)
def _step(st, t0, h, u, t_crank, fade, pv, ev):
    """Advance the truth state by h seconds (Heun, events located); returns friction work."""
    remaining = h
    tcur = t0
    work = 0.0
    j_e = engine_inertia(pv)
    for it in range(_MAX_EVENTS):
        if remaining <= 1e-12:
            break
        last = it == _MAX_EVENTS - 1  # the rest of the step is integrated plainly
        gear = int(st[S_GEAR])
        target = int(st[S_TARGET])
        tau = remaining
        start_sync = False
        if gear == 0 and st[S_SYNC] < 0.5 and target > 0 and not last:
            t_on = st[S_TOUT] + pv[L.DRIVELINE_NEUTRAL_TIME_S]
            if t_on <= tcur:
                st[S_SYNC] = 1.0
            elif t_on < tcur + tau:
                tau = t_on - tcur
                start_sync = True
        sync_on = st[S_SYNC] > 0.5
        we, wc, ww, phi = st[S_WE], st[S_WC], st[S_WW], st[S_PHI]
        force0, defl0 = _clamp(st[S_X], st[S_THCS], pv, ev)
        # ---- stick / slip decision (Karnopp) ----
        locked = False
        direction = np.sign(we - wc)
        if st[S_LOCKED] > 0.5 or we == wc:
            r0 = _dyn(we, wc, ww, phi, force0, defl0, tcur, gear, target, sync_on, True, 0.0,
                      t_crank, fade, pv, ev)
            if abs(r0[4]) <= r0[5]:
                locked = True
            else:
                direction = np.sign(r0[4])
        st[S_LOCKED] = 1.0 if locked else 0.0
        f0 = _dyn(we, wc, ww, phi, force0, defl0, tcur, gear, target, sync_on, locked,
                  direction, t_crank, fade, pv, ev)
        # ---- predictor ----
        x1e, x1i = _actuator(st[S_X], st[S_X1], u, tau, pv, ev)
        pe = we + tau * f0[0]
        pc = wc + tau * f0[1]
        pw = ww + tau * f0[2]
        event = 0
        slip0 = we - wc
        slip1 = pe - pc
        if not last and not locked and slip0 != 0.0 and slip0 * slip1 <= 0.0:
            event = 1
            tau = tau * slip0 / (slip0 - slip1)
        elif not last and f0[6] != 0.0:
            rs = total_ratio(target, pv)
            m0 = wc - rs * ww
            m1 = pc - rs * pw
            if m0 * m1 <= 0.0 and m0 != m1:
                event = 2
                tau = tau * m0 / (m0 - m1)
        if event > 0:
            start_sync = False
            x1e, x1i = _actuator(st[S_X], st[S_X1], u, tau, pv, ev)
            pe = we + tau * f0[0]
            pc = wc + tau * f0[1]
            pw = ww + tau * f0[2]
        pphi = phi + tau * f0[3]
        force1, defl1 = _clamp(x1e, st[S_THCS], pv, ev)
        f1 = _dyn(pe, pc, pw, pphi, force1, defl1, tcur + tau, gear, target, sync_on, locked,
                  direction, t_crank, fade, pv, ev)
        # ---- corrector ----
        st[S_WE] = we + 0.5 * tau * (f0[0] + f1[0])
        st[S_WC] = wc + 0.5 * tau * (f0[1] + f1[1])
        st[S_WW] = ww + 0.5 * tau * (f0[2] + f1[2])
        st[S_PHI] = phi + 0.5 * tau * (f0[3] + f1[3])
        st[S_X] = x1e
        st[S_X1] = x1i
        st[S_TFC] = f1[4]
        if not locked:
            work += 0.5 * tau * (abs(f0[4] * slip0) + abs(f1[4] * (pe - pc)))
        if gear > 0 and ev[E_SHAFT_K] <= 0.0:
            st[S_WW] = st[S_WC] / total_ratio(gear, pv)
        if ev[E_HILL] > 0.0 and st[S_WW] < 0.0:
            st[S_WW] = 0.0
            if gear > 0 and ev[E_SHAFT_K] <= 0.0:
                st[S_WC] = 0.0
        if event == 1:
            j_c = _coupled_inertia(gear, pv, ev)
            w = (j_e * st[S_WE] + j_c * st[S_WC]) / (j_e + j_c)
            st[S_WE] = w
            st[S_WC] = w
            if gear > 0 and ev[E_SHAFT_K] <= 0.0:
                st[S_WW] = w / total_ratio(gear, pv)
        elif event == 2:
            st[S_GEAR] = st[S_TARGET]
            st[S_WC] = st[S_WW] * total_ratio(int(st[S_GEAR]), pv)
            st[S_SYNC] = 0.0
            st[S_LOCKED] = 0.0
        if start_sync:
            st[S_SYNC] = 1.0
        tcur += tau
        remaining -= tau
    return work

