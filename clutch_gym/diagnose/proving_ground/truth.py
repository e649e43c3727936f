"""The proving ground's truth plant: the vehicle the recordings come from.

It shares only the *component functions* of :mod:`clutch_gym.physics` (friction map, cushion
curve, eq. 4, inertias, ratios, road load, engine envelope, thermal steps) with the model the
diagnosis replays; the way they are put together is its own.

=====================  ====================================================================
part                   truth model
=====================  ====================================================================
integrator             classical RK4, fixed 1 ms step (the plant: explicit Euler 2.5 ms with
                       located events); modes (stick/slip, gear) are decided at the start
                       of each 1 ms step and held over it; a stiff clutch damper (effect)
                       is sub-cycled inside the step
stick / slip           Karnopp velocity band: at a step start with |slip| < 0.05 rad/s (or a
                       slip sign change over the last step) the clutch sticks when the torque
                       needed to stay locked is within the static capacity (speeds merged,
                       momentum conserved); inside the band while not sticking the kinetic
                       torque acts in the direction of that locking torque; a stuck clutch
                       breaks away when the locking torque exceeds the static capacity
bodies                 engine + flywheel; clutch disc (its own body only with the damper
                       effect); primary shaft; wheels + vehicle (J_a2 with the wheels). In
                       gear the primary shaft and wheels are rigid through r unless the
                       half-shaft or backlash effect adds a drive shaft (its gearbox end is
                       massless: in neutral it carries nothing)
states (RK4)           omega_e, omega_d (disc), omega_c (primary), omega_w, damper twist,
                       shaft twist, engine and primary-shaft angles, friction energy
actuator               nominal first-order lag ``actuator.time_constant_s``, evaluated
                       exactly (``physics.actuator.actuator_step``) at the RK4 stage times
engine                 crank torque = ECU torque x campaign gain (the per-campaign ECU
                       tolerance), held from one 10 ms ECU tick to the next
thermal                every 10 ms, with the period's friction energy E: facings by
                       ``facing_temperature_step`` (the share ``thermal.facing_heat_share``
                       of the slip power heats the facings' lumped 190 J/K, the rest goes to
                       pressure plate and flywheel, which are not modelled), cushion by
                       ``cushion_temperature_step`` (eq. 1-3: conduction from the facings,
                       convection to the air); the fade factor is taken at the period's
                       start temperature
gear change            dog out at the end of the first 1 ms step with |clutch torque| below
                       ``gear_release_torque``; after ``neutral_time`` and with the clutch
                       open (static capacity below the release torque) a synchroniser cone
                       torque -min(k |dw|, 15.5 N m) sign(dw), k = 15.5/1.5 N m s/rad, brings
                       the primary shaft to r_new omega_w; within 1 rad/s the dog engages
                       (nominal: 15 N m constant to an exact match; both take 0.14 s for a
                       146 rad/s 1st -> 2nd difference). An open-loop replay given a
                       closed-loop run's gear sequence pulls the dog out and engages at the
                       recorded instants instead
brake                  the driver's foot brake holds the wheels (and the primary shaft in
                       gear) until the launch's go time, while the clutch is still open
=====================  ====================================================================

Effects (:mod:`.effects` sets the vector ``ev``; all zero/neutral = the nominal physics) act
inside :func:`capacity` (fade, slip slope, ripple), on the effective bearing position (kiss
drift, linkage hysteresis), on the cushion's progressivity (updated every 10 ms), in the
actuator (rate limit), in the engine path (lag, gain, droop), in the vehicle parameters
(payload), as extra bodies (clutch damper, half-shaft / lash shaft) and in the sensor reading
(:mod:`.sensors`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from clutch_gym import layout as L
from clutch_gym.physics.actuator import actuator_step
from clutch_gym.physics.clutch import torque_capacity_faded
from clutch_gym.physics.cushion import cushion_force, deflection_mm
from clutch_gym.physics.driveline import (
    engine_inertia,
    road_load_torque,
    total_ratio,
    wheel_side_inertia,
)
from clutch_gym.physics.engine import full_load_torque
from clutch_gym.physics.friction import temperature_factor
from clutch_gym.physics.thermal import cushion_temperature_step, facing_temperature_step


def njit(f):
    """numba, cached on disk, no fastmath (bit-reproducible)."""
    return numba.njit(cache=True, error_model="numpy")(f)


STEP_S = 1e-3            # RK4 step
BAND_RAD_S = 0.05        # Karnopp band
SYNC_MATCH_RAD_S = 1.0   # synchroniser: speed match that lets the dog engage
CONE_MAX_NM = 15.5       # synchroniser cone: torque limit
CONE_KNEE_RAD_S = 1.5    # ... proportional below this speed difference (gearbox drag then
#                          holds the primary at most b_g w / (15.5 / 1.5) ~ 0.7 rad/s off)
DAMPER_EPS_RAD_S = 1.0   # smoothing of the damper's friction hysteresis
JOINT_EPS_RAD_S = 0.2    # smoothing of the half-shaft joints' friction (twist rate)

# ---- effect vector ---------------------------------------------------------------------
(E_FADE_DEPTH, E_FADE_MID, E_FADE_WIDTH,
 E_SLOPE_G, E_SLOPE_V0,
 E_KISS_OFF, E_KISS_COEF, E_KISS_TAU,
 E_CUSH_KAPPA,
 E_DAMP_K1, E_DAMP_K2, E_DAMP_KNEE, E_DAMP_H1, E_DAMP_H2, E_DAMP_C,
 E_ACT_RATE, E_ACT_HYST, E_ACT_XS,
 E_ENG_TAU, E_ENG_GAIN,
 E_TRL_MASS, E_TRL_ROLL, E_TRL_DCDA,
 E_SENS_E,
 E_LASH, E_SHAFT_K, E_SHAFT_C,
 E_RIP_A, E_RIP_PHASE,
 E_DROOP_D, E_DROOP_W0,
 E_GAP_C, E_GAP_G0,
 E_ECU_GAIN, E_SHAFT_MU) = range(35)
N_E = 35


def null_effects() -> np.ndarray:
    """The effect vector of the nominal truth (neutral values everywhere)."""
    ev = np.zeros(N_E)
    ev[E_FADE_MID] = 240.0
    ev[E_FADE_WIDTH] = 20.0
    ev[E_SLOPE_V0] = 0.3
    ev[E_KISS_TAU] = 5.0
    ev[E_ACT_XS] = 0.1
    ev[E_ENG_GAIN] = 1.0
    ev[E_DROOP_W0] = 280.0
    ev[E_GAP_G0] = 0.3
    ev[E_ECU_GAIN] = 1.0
    return ev


# ---- RK4 state -------------------------------------------------------------------------
Y_WE, Y_WD, Y_WC, Y_WW, Y_PHD, Y_PHS, Y_THE, Y_THC, Y_EF = range(9)
N_Y = 9

# ---- discrete state --------------------------------------------------------------------
(D_STUCK, D_DIR, D_GEAR, D_TARGET, D_NEUTRAL_T, D_BRAKED, D_XA, D_Z, D_TCRANK, D_TTARGET,
 D_THCM, D_THCS, D_THA, D_THK, D_FADE, D_TFC, D_PREV_SLIP, D_TIME, D_SYNC,
 D_FIRST_STICK_T, D_GEAR_OUT_T, D_GEAR_IN_T, D_A0, D_XB, D_XREF, D_PEDAL,
 D_STICK_EVENTS, D_RELEASE_T, D_FORCE_OUT_T, D_FORCE_IN_T) = range(30)
N_D = 30


# --------------------------------------------------------------------------------------
# Elements
# --------------------------------------------------------------------------------------


@njit
def kiss_shift_mm(d, ev):
    """How much earlier (mm of bearing travel) the clutch kisses than the nominal model says:
    kiss-point drift effect, offset + slope on the lagged facing temperature."""
    return ev[E_KISS_OFF] + ev[E_KISS_COEF] * (d[D_THK] - 80.0)


@njit
def capacity(x_eff, slip_abs, angle, d, pvw, ev):
    """Clutch torque capacity [N m] at effective bearing position ``x_eff`` [mm], slip speed
    |slip| [rad/s] and primary-shaft angle [rad]; eq. (4) through the physics functions,
    times the slip-slope and ripple effects. At slip 0 it is the static capacity."""
    theta_cs = d[D_THCS]
    force = cushion_force(deflection_mm(x_eff, theta_cs, pvw), theta_cs, pvw)
    t = torque_capacity_faded(force, slip_abs, d[D_FADE], pvw)
    if ev[E_SLOPE_G] != 0.0:
        v = pvw[L.GEOMETRY_MEAN_RADIUS_M] * slip_abs
        t *= 1.0 + ev[E_SLOPE_G] * math.log1p(v / ev[E_SLOPE_V0])
    if ev[E_RIP_A] != 0.0:
        t *= 1.0 + ev[E_RIP_A] * math.sin(angle + ev[E_RIP_PHASE])
    return max(t, 0.0)


@njit
def gap_drag(x_eff, slip, d, pvw, ev):
    """Out-of-library open-clutch drag: viscous in slip, fading with the air gap."""
    if ev[E_GAP_C] == 0.0:
        return 0.0
    gap = -deflection_mm(x_eff, d[D_THCS], pvw) * pvw[L.CUSHION_LEVER_RATIO]
    if gap <= 0.0:
        return 0.0
    return ev[E_GAP_C] * slip * math.exp(-gap / ev[E_GAP_G0])


@njit
def damper_torque(phi, dphi, ev):
    """Two-stage clutch damper: k1 up to the knee, k2 beyond; friction hysteresis h1/h2
    (smoothed Coulomb) plus a little viscous damping."""
    a = abs(phi)
    knee = ev[E_DAMP_KNEE]
    if a <= knee:
        spring = ev[E_DAMP_K1] * phi
        h = ev[E_DAMP_H1]
    else:
        spring = math.copysign(ev[E_DAMP_K1] * knee + ev[E_DAMP_K2] * (a - knee), phi)
        h = ev[E_DAMP_H2]
    return spring + h * math.tanh(dphi / DAMPER_EPS_RAD_S) + ev[E_DAMP_C] * dphi


@njit
def shaft_torque(phi, dphi, ev):
    """Drive shaft at the wheels: free inside +-lash (backlash effect, 0 otherwise); in
    contact a spring, viscous damping and joint friction proportional to the transmitted
    torque (half-shaft effect)."""
    lash = ev[E_LASH]
    if phi > lash:
        spring = ev[E_SHAFT_K] * (phi - lash)
    elif phi < -lash:
        spring = ev[E_SHAFT_K] * (phi + lash)
    else:
        return 0.0
    return (spring + ev[E_SHAFT_C] * dphi
            + ev[E_SHAFT_MU] * abs(spring) * math.tanh(dphi / JOINT_EPS_RAD_S))


@njit
def cone_torque(dw):
    """Synchroniser cone torque on the primary shaft for speed difference dw [rad/s]."""
    t = CONE_MAX_NM / CONE_KNEE_RAD_S * dw
    return -min(max(t, -CONE_MAX_NM), CONE_MAX_NM)


@njit
def droop_torque(we, pedal, pvw, ev):
    """Out-of-library full-load droop: the engine loses d (w - w0)/100 of its full-load torque
    above w0 when the pedal is high (weight 0 below 60 %, 1 above 80 % pedal)."""
    if ev[E_DROOP_D] == 0.0:
        return 0.0
    w = min(max((pedal - 0.6) / 0.2, 0.0), 1.0)
    return ev[E_DROOP_D] * max(we - ev[E_DROOP_W0], 0.0) / 100.0 * full_load_torque(we, pvw) * w


# --------------------------------------------------------------------------------------
# Right-hand side
# --------------------------------------------------------------------------------------


@njit
def rhs(y, x_eff, t_eng, stuck, direction, gear, braked, sync_ratio, d, pvw, ev, dy):
    """Derivatives of the RK4 state for fixed modes; returns the torque through the friction
    interface (the locking torque when stuck)."""
    we = y[Y_WE]
    wc = y[Y_WC]
    ww = y[Y_WW]
    has_d = ev[E_DAMP_K2] > 0.0
    has_s = ev[E_SHAFT_K] > 0.0 and gear > 0
    wd = y[Y_WD] if has_d else wc
    j_e = engine_inertia(pvw)
    j_c = pvw[L.DRIVELINE_CLUTCH_INERTIA_KG_M2]
    j_p = pvw[L.DRIVELINE_PRIMARY_SHAFT_INERTIA_KG_M2] + (0.0 if has_d else j_c)
    j_w = wheel_side_inertia(pvw)
    tau_e = t_eng - pvw[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * we
    tau_d = 0.0
    tau_p = -pvw[L.DRIVELINE_GEARBOX_DAMPING_NMS_RAD] * wc
    tau_w = -road_load_torque(ww, pvw)
    if has_d:
        td = damper_torque(y[Y_PHD], wd - wc, ev)
        tau_d -= td
        tau_p += td
    r = 0.0
    if gear > 0:
        r = total_ratio(gear, pvw)
        if has_s:
            ts = shaft_torque(y[Y_PHS], wc / r - ww, ev)
            tau_p -= ts / r
            tau_w += ts
    elif sync_ratio > 0.0:
        tsy = cone_torque(wc - sync_ratio * ww)
        tau_p += tsy
        tau_w -= sync_ratio * tsy
    tf = 0.0
    if not stuck:
        slip = we - wd
        tf = direction * capacity(x_eff, abs(slip), y[Y_THC], d, pvw, ev) + gap_drag(
            x_eff, slip, d, pvw, ev)
        tau_e -= tf
        if has_d:
            tau_d += tf
        else:
            tau_p += tf
    rigid_pw = gear > 0 and not has_s
    if rigid_pw:
        jpg = j_p + j_w / (r * r)
        tpg = tau_p + tau_w / r
    else:
        jpg = j_p
        tpg = tau_p
    if stuck:
        if has_d:
            a = (tau_e + tau_d) / (j_e + j_c)
            a_e = a
            a_d = a
            a_p = tpg / jpg
        else:
            a = (tau_e + tpg) / (j_e + jpg)
            a_e = a
            a_p = a
            a_d = a
        tf = tau_e - j_e * a
    else:
        a_e = tau_e / j_e
        a_p = tpg / jpg
        a_d = tau_d / j_c if has_d else a_p
    a_w = a_p / r if rigid_pw else tau_w / j_w
    if braked:  # the foot brake holds wheels, gearbox and (clutch open) the disc
        a_p = 0.0
        a_w = 0.0
        a_d = 0.0
    dy[Y_WE] = a_e
    dy[Y_WD] = a_d
    dy[Y_WC] = a_p
    dy[Y_WW] = a_w
    dy[Y_PHD] = (wd - wc) if has_d else 0.0
    dy[Y_PHS] = (wc / r - ww) if has_s else 0.0
    dy[Y_THE] = we
    dy[Y_THC] = wc
    dy[Y_EF] = 0.0 if stuck else tf * (we - wd)
    return tf


# --------------------------------------------------------------------------------------
# Actuator and engine path (exact solutions, evaluated at the RK4 stage times)
# --------------------------------------------------------------------------------------


@njit
def actuator_advance(x, x_ref, dt, pvw, ev):
    """Actuator position after dt [s]: the nominal lag, optionally rate limited (effect)."""
    rate = ev[E_ACT_RATE]
    if rate > 0.0:
        tau = pvw[L.ACTUATOR_TIME_CONSTANT_S]
        e = x_ref - x
        if abs(e) > rate * tau:
            t_lin = (abs(e) - rate * tau) / rate
            if dt <= t_lin:
                return x + math.copysign(rate * dt, e)
            x = x_ref - math.copysign(rate * tau, e)
            dt -= t_lin
    return actuator_step(x, x_ref, dt, pvw)


@njit
def hysteresis_advance(z, x0, x1, ev):
    """Dahl-type linkage hysteresis offset after the actuator moved x0 -> x1 (monotone)."""
    hw = ev[E_ACT_HYST]
    if hw == 0.0 or x1 == x0:
        return z
    s = hw if x1 > x0 else -hw
    return s + (z - s) * math.exp(-abs(x1 - x0) / ev[E_ACT_XS])


@njit
def engine_advance(t, target, dt, ev):
    """Crank torque after dt: first-order lag to target (engine effect) or the target."""
    tau = ev[E_ENG_TAU]
    if tau <= 0.0:
        return target
    return target + (t - target) * math.exp(-dt / tau)


# --------------------------------------------------------------------------------------
# One 1 ms step
# --------------------------------------------------------------------------------------


@njit
def _merge_stick(y, d, pvw, ev, gear, braked):
    """The clutch sticks: engine and disc side take their common, momentum-conserving speed."""
    has_d = ev[E_DAMP_K2] > 0.0
    j_e = engine_inertia(pvw)
    if has_d:
        j_o = pvw[L.DRIVELINE_CLUTCH_INERTIA_KG_M2]
        w = (j_e * y[Y_WE] + j_o * y[Y_WD]) / (j_e + j_o)
        y[Y_WE] = w
        y[Y_WD] = w
        return
    j_o = (pvw[L.DRIVELINE_CLUTCH_INERTIA_KG_M2]
           + pvw[L.DRIVELINE_PRIMARY_SHAFT_INERTIA_KG_M2])
    rigid = gear > 0 and ev[E_SHAFT_K] <= 0.0
    if rigid:
        r = total_ratio(gear, pvw)
        j_o += wheel_side_inertia(pvw) / (r * r)
    if braked:
        w = y[Y_WC]
    else:
        w = (j_e * y[Y_WE] + j_o * y[Y_WC]) / (j_e + j_o)
    y[Y_WE] = w
    y[Y_WC] = w
    y[Y_WD] = w
    if rigid:
        y[Y_WW] = w / total_ratio(gear, pvw)


@njit
def _engage(y, d, pvw, ev):
    """The dog engages the target gear."""
    gear = int(d[D_TARGET])
    d[D_GEAR] = gear
    d[D_SYNC] = 0.0
    d[D_NEUTRAL_T] = 0.0
    d[D_GEAR_IN_T] = d[D_TIME]
    if ev[E_SHAFT_K] <= 0.0:
        r = total_ratio(gear, pvw)
        j_p = (pvw[L.DRIVELINE_PRIMARY_SHAFT_INERTIA_KG_M2]
               + (0.0 if ev[E_DAMP_K2] > 0.0 else pvw[L.DRIVELINE_CLUTCH_INERTIA_KG_M2]))
        j_w = wheel_side_inertia(pvw)
        ww = (j_w * y[Y_WW] + j_p * r * y[Y_WC]) / (j_w + j_p * r * r)
        y[Y_WW] = ww
        y[Y_WC] = r * ww
        if ev[E_DAMP_K2] <= 0.0:
            y[Y_WD] = y[Y_WC]
        if d[D_STUCK] > 0.5 and ev[E_DAMP_K2] <= 0.0:
            y[Y_WE] = y[Y_WC]


@njit
def step(y, d, pvw, ev, dy, k1, k2, k3, k4, ytmp):
    """Advance the truth by STEP_S with the inputs held in ``d`` (x_ref, crank torque target,
    pedal, target gear)."""
    h = STEP_S
    gear = int(d[D_GEAR])
    braked = d[D_BRAKED] > 0.5
    if braked and d[D_TIME] >= d[D_RELEASE_T] - 1e-9:
        d[D_BRAKED] = 0.0
        braked = False
    has_d = ev[E_DAMP_K2] > 0.0
    # ---- inputs at the stage times
    x0 = d[D_XA]
    xr = d[D_XREF]
    xm = actuator_advance(x0, xr, 0.5 * h, pvw, ev)
    x1 = actuator_advance(x0, xr, h, pvw, ev)
    z0 = d[D_Z]
    zm = hysteresis_advance(z0, x0, xm, ev)
    z1 = hysteresis_advance(z0, x0, x1, ev)
    ks = kiss_shift_mm(d, ev)
    xe0 = x0 - z0 + ks
    xem = xm - zm + ks
    xe1 = x1 - z1 + ks
    tt = d[D_TTARGET]
    t0 = d[D_TCRANK]
    tm = engine_advance(t0, tt, 0.5 * h, ev)
    t1 = engine_advance(t0, tt, h, ev)
    pedal = d[D_PEDAL]
    # ---- synchroniser (a replay given the gear sequence engages at the recorded instant)
    sync_ratio = 0.0
    forced = not np.isnan(d[D_FORCE_OUT_T])
    if gear == 0 and int(d[D_TARGET]) > 0:
        if (d[D_NEUTRAL_T] >= pvw[L.DRIVELINE_NEUTRAL_TIME_S] - 1e-12
                and capacity(xe0, 0.0, y[Y_THC], d, pvw, ev)
                <= pvw[L.DRIVELINE_GEAR_RELEASE_TORQUE_NM]):
            sync_ratio = total_ratio(int(d[D_TARGET]), pvw)
        if forced:
            engage = abs(d[D_TIME] - d[D_FORCE_IN_T]) < 0.5 * h
        else:
            engage = (sync_ratio > 0.0
                      and abs(y[Y_WC] - sync_ratio * y[Y_WW]) < SYNC_MATCH_RAD_S)
        if engage:
            _engage(y, d, pvw, ev)
            gear = int(d[D_GEAR])
            sync_ratio = 0.0
    d[D_SYNC] = 1.0 if sync_ratio > 0.0 else 0.0
    # ---- Karnopp stick / slip decision
    wd = y[Y_WD] if has_d else y[Y_WC]
    slip = y[Y_WE] - wd
    stuck = d[D_STUCK] > 0.5
    te0 = t0 - droop_torque(y[Y_WE], pedal, pvw, ev)
    if stuck:
        tl = rhs(y, xe0, te0, True, 0.0, gear, braked, sync_ratio, d, pvw, ev, dy)
        if abs(tl) > capacity(xe0, 0.0, y[Y_THC], d, pvw, ev):
            stuck = False
            d[D_DIR] = 1.0 if tl > 0.0 else -1.0
    else:
        crossed = slip * d[D_PREV_SLIP] < 0.0
        if abs(slip) < BAND_RAD_S or crossed:
            tl = rhs(y, xe0, te0, True, 0.0, gear, braked, sync_ratio, d, pvw, ev, dy)
            if abs(tl) <= capacity(xe0, 0.0, y[Y_THC], d, pvw, ev):
                stuck = True
                _merge_stick(y, d, pvw, ev, gear, braked)
                d[D_STICK_EVENTS] += 1.0
                if np.isnan(d[D_FIRST_STICK_T]):
                    d[D_FIRST_STICK_T] = d[D_TIME]
            else:
                d[D_DIR] = 1.0 if tl > 0.0 else -1.0
        else:
            d[D_DIR] = 1.0 if slip > 0.0 else -1.0
    d[D_STUCK] = 1.0 if stuck else 0.0
    direction = d[D_DIR]
    # ---- RK4 (sub-cycled when a stiff damper is present)
    n_sub = 1
    if has_d:
        j_c = pvw[L.DRIVELINE_CLUTCH_INERTIA_KG_M2]
        j_a = pvw[L.DRIVELINE_PRIMARY_SHAFT_INERTIA_KG_M2]
        j_min = j_c * j_a / (j_c + j_a)
        rate = math.sqrt(ev[E_DAMP_K2] / j_min) + (
            ev[E_DAMP_H2] / DAMPER_EPS_RAD_S + ev[E_DAMP_C]) / j_min
        if gear == 0:
            rate += CONE_MAX_NM / CONE_KNEE_RAD_S / j_a
        n_sub = max(1, int(math.ceil(h * rate / 1.5)))
    if ev[E_SHAFT_K] > 0.0 and gear > 0:
        r = total_ratio(gear, pvw)
        j_g = pvw[L.DRIVELINE_PRIMARY_SHAFT_INERTIA_KG_M2] * r * r
        rate = math.sqrt(ev[E_SHAFT_K] / j_g) + (
            ev[E_SHAFT_C] + ev[E_SHAFT_MU] * ev[E_SHAFT_K] * (abs(y[Y_PHS]) + 0.02)
            / JOINT_EPS_RAD_S) / j_g
        n_sub = max(n_sub, int(math.ceil(h * rate / 1.5)))
    hs = h / n_sub
    n = y.shape[0]
    tf = 0.0
    tf_end = 0.0
    for j in range(n_sub):
        fa = j / n_sub
        fb = (j + 0.5) / n_sub
        fc = (j + 1.0) / n_sub
        # linear interpolation of the (exactly evaluated) stage inputs between 0, h/2, h
        xa = _interp3(fa, xe0, xem, xe1)
        xb = _interp3(fb, xe0, xem, xe1)
        xc = _interp3(fc, xe0, xem, xe1)
        ta = _interp3(fa, t0, tm, t1)
        tb = _interp3(fb, t0, tm, t1)
        tc = _interp3(fc, t0, tm, t1)
        tf = rhs(y, xa, ta - droop_torque(y[Y_WE], pedal, pvw, ev), stuck, direction, gear,
                 braked, sync_ratio, d, pvw, ev, k1)
        for i in range(n):
            ytmp[i] = y[i] + 0.5 * hs * k1[i]
        rhs(ytmp, xb, tb - droop_torque(ytmp[Y_WE], pedal, pvw, ev), stuck, direction, gear,
            braked, sync_ratio, d, pvw, ev, k2)
        for i in range(n):
            ytmp[i] = y[i] + 0.5 * hs * k2[i]
        rhs(ytmp, xb, tb - droop_torque(ytmp[Y_WE], pedal, pvw, ev), stuck, direction, gear,
            braked, sync_ratio, d, pvw, ev, k3)
        for i in range(n):
            ytmp[i] = y[i] + hs * k3[i]
        tf_end = rhs(ytmp, xc, tc - droop_torque(ytmp[Y_WE], pedal, pvw, ev), stuck,
                     direction, gear, braked, sync_ratio, d, pvw, ev, k4)
        for i in range(n):
            y[i] += hs / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    if not has_d:
        y[Y_WD] = y[Y_WC]
    if stuck and not has_d:
        y[Y_WC] = y[Y_WE]
        y[Y_WD] = y[Y_WE]
    elif stuck:
        y[Y_WD] = y[Y_WE]
    # ---- gear actuator: the dog comes out at the end of a step in which the clutch carries
    # (almost) nothing with the inputs now in force
    if forced:
        dog_out = gear > 0 and abs(d[D_TIME] + h - d[D_FORCE_OUT_T]) < 0.5 * h
    else:
        dog_out = gear > 0 and int(d[D_TARGET]) != gear and abs(tf_end) <= pvw[
            L.DRIVELINE_GEAR_RELEASE_TORQUE_NM]
    if dog_out:
        d[D_GEAR] = 0.0
        d[D_NEUTRAL_T] = 0.0
        d[D_GEAR_OUT_T] = d[D_TIME] + h
        lash = ev[E_LASH]
        y[Y_PHS] = min(max(y[Y_PHS], -lash), lash)
    # ---- bookkeeping
    d[D_TFC] = tf
    d[D_XA] = x1
    d[D_Z] = z1
    d[D_XB] = xe1
    d[D_TCRANK] = t1
    wd = y[Y_WD] if has_d else y[Y_WC]
    d[D_PREV_SLIP] = y[Y_WE] - wd
    if gear == 0:
        d[D_NEUTRAL_T] += h
    d[D_TIME] += h


@njit
def _interp3(f, a, m, b):
    """Piecewise-linear through (0, a), (0.5, m), (1, b)."""
    if f <= 0.5:
        return a + (m - a) * (2.0 * f)
    return m + (b - m) * (2.0 * f - 1.0)


@njit
def thermal_tick(y, d, pvw, ev, dt):
    """Temperatures over the last period dt from its friction energy; then the quantities
    held over the next period (fade factor, kiss-drift temperature, cushion progressivity)."""
    power = y[Y_EF] / dt
    y[Y_EF] = 0.0
    theta_cm = d[D_THCM]
    d[D_THCM] = facing_temperature_step(theta_cm, d[D_THA], power, dt, pvw)
    d[D_THCS] = cushion_temperature_step(d[D_THCS], theta_cm, d[D_THA], dt, pvw)
    update_held(d, pvw, ev, dt)


@njit
def update_held(d, pvw, ev, dt):
    """Fade factor, lagged kiss-drift temperature, cushion progressivity from the current
    temperatures (``dt`` = 0 only initialises)."""
    if dt > 0.0:
        d[D_THK] += (d[D_THCM] - d[D_THK]) * (1.0 - math.exp(-dt / ev[E_KISS_TAU]))
    fade = temperature_factor(d[D_THCM], pvw)
    if ev[E_FADE_DEPTH] != 0.0:
        fade *= 1.0 - ev[E_FADE_DEPTH] / (
            1.0 + math.exp(-(d[D_THCM] - ev[E_FADE_MID]) / ev[E_FADE_WIDTH]))
    d[D_FADE] = fade
    if ev[E_CUSH_KAPPA] != 0.0:
        pvw[L.CUSHION_PROGRESSIVITY] = max(
            d[D_A0] * (1.0 + ev[E_CUSH_KAPPA] * (d[D_THCS] - 80.0) / 100.0), 0.3)


def working_params(pv: np.ndarray, ev: np.ndarray) -> np.ndarray:
    """The truth's parameter row: the run's nominal row with the payload effect applied."""
    pvw = np.array(pv, dtype=float)
    pvw[L.VEHICLE_MASS_KG] = pv[L.VEHICLE_MASS_KG] + ev[E_TRL_MASS]
    pvw[L.VEHICLE_ROLLING_RESISTANCE] = pv[L.VEHICLE_ROLLING_RESISTANCE] + ev[E_TRL_ROLL]
    pvw[L.VEHICLE_DRAG_AREA_M2] = pv[L.VEHICLE_DRAG_AREA_M2] + ev[E_TRL_DCDA]
    return pvw


@njit
def pre_twist(y, d, pvw, ev, t_crank):
    """Twist the compliant elements (damper, lash shaft) to carry the torque of a locked
    start in gear (the driveline accelerating as one body), so a run starts settled."""
    gear = int(d[D_GEAR])
    if gear == 0 or d[D_STUCK] < 0.5:
        return
    r = total_ratio(gear, pvw)
    j_e = engine_inertia(pvw)
    j_c = pvw[L.DRIVELINE_CLUTCH_INERTIA_KG_M2]
    j_p = pvw[L.DRIVELINE_PRIMARY_SHAFT_INERTIA_KG_M2]
    j_w = wheel_side_inertia(pvw)
    we = y[Y_WE]
    t_road = road_load_torque(y[Y_WW], pvw)
    tau = (t_crank - pvw[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * we
           - pvw[L.DRIVELINE_GEARBOX_DAMPING_NMS_RAD] * we - t_road / r)
    a = tau / (j_e + j_c + j_p + j_w / (r * r))
    if ev[E_DAMP_K2] > 0.0:
        td = t_crank - pvw[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * we - (j_e + j_c) * a
        k1 = ev[E_DAMP_K1]
        knee = ev[E_DAMP_KNEE]
        if abs(td) <= k1 * knee:
            y[Y_PHD] = td / k1
        else:
            y[Y_PHD] = math.copysign(knee + (abs(td) - k1 * knee) / ev[E_DAMP_K2], td)
    if ev[E_SHAFT_K] > 0.0:
        ts = t_road + j_w * a / r
        y[Y_PHS] = math.copysign(ev[E_LASH] + abs(ts) / ev[E_SHAFT_K], ts)
