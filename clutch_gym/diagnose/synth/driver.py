"""The closed-loop driver, ECU governor and TCU (numba), and the seeded manoeuvres (launches
and 1st -> 2nd upshifts) they drive."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from clutch_gym import layout as L
from clutch_gym.diagnose.synth.effects import _P0
from clutch_gym.diagnose.synth.sensors import (
    AMBIENT_C,
    JITTER_S,
    SAMPLE_PERIOD_S,
    SPEED_NOISE_RAD_S,
)
from clutch_gym.diagnose.synth.tolerances import Nuisance
from clutch_gym.params import pack
from clutch_gym.physics.driveline import engine_inertia, total_ratio
from clutch_gym.physics.thermal import cushion_steady_state_C
from clutch_gym.tcu import position_for_torque

__all__ = [
    "D_TSTART", "D_WG", "D_TAUG", "D_RAMP", "D_TSLIP", "D_KP", "D_KI", "D_T1", "D_D1",
    "D_TOFF", "D_D2", "D_T2", "D_TIP", "D_KPG", "D_KIG", "D_TDRIVE", "D_TREQ", "D_TRED",
    "D_TDRIVE2", "D_WA1", "D_WF1", "D_WP1", "D_WA2", "D_WF2", "D_WP2", "N_D",
    "C_PHASE", "C_I", "C_IG", "C_CNT", "C_TPH", "C_TFC", "C_TE", "C_XM", "C_S0", "C_WSYNC",
    "N_C",
]

# driver / TCU parameters (one vector, meaning by manoeuvre)
(D_TSTART, D_WG, D_TAUG, D_RAMP, D_TSLIP, D_KP, D_KI, D_T1, D_D1, D_TOFF, D_D2, D_T2,
 D_TIP, D_KPG, D_KIG, D_TDRIVE, D_TREQ, D_TRED, D_TDRIVE2, D_WA1, D_WF1, D_WP1, D_WA2, D_WF2,
 D_WP2) = range(25)
N_D = 25
# controller memory
(C_PHASE, C_I, C_IG, C_CNT, C_TPH, C_TFC, C_TE, C_XM, C_S0, C_WSYNC) = range(10)
N_C = 10

_RELEASE_BELOW_KISS_MM = 1.0  # assumption: the TCU opens 1 mm past its kiss point for a shift
_STANDBY_BELOW_KISS_MM = 0.4  # assumption: standstill in gear, clutch held just open (no creep)
_STANDBY_LEAD_S = 0.2         # assumption: the TCU moves to the kiss point this long before
                              # it starts to close


@numba.njit(cache=True)
def _ramp(a, b, s, dur):
    if dur <= 0.0 or s >= dur:
        return b
    if s <= 0.0:
        return a
    return a + (b - a) * s / dur


@numba.njit(cache=True)
def _wobble(tk, dp):
    """The driver's foot is never still: two slow sines on the torque demand, N m."""
    return (dp[D_WA1] * math.sin(2.0 * math.pi * dp[D_WF1] * tk + dp[D_WP1])
            + dp[D_WA2] * math.sin(2.0 * math.pi * dp[D_WF2] * tk + dp[D_WP2]))


@numba.njit(cache=True)
def _throttle(s, te0, dp):
    """Driver torque s seconds after lock-up: blend to T1, tip-out to T_off, tip-in to T2."""
    if s < dp[D_D1]:
        return _ramp(te0, dp[D_T1], s, 0.3)
    s2 = s - dp[D_D1]
    if s2 < dp[D_D2]:
        return _ramp(dp[D_T1], dp[D_TOFF], s2, dp[D_TIP])
    return _ramp(dp[D_TOFF], dp[D_T2], s2 - dp[D_D2], dp[D_TIP])


@numba.njit(cache=True)
def _clutch_pi(cs, dp, pi, e, dt, t_max, unwind_when_limited):
    """The TCU's slip PI output ``pi`` as a clutch-torque request, its rise rate limited.

    Anti-windup: no integration while the rate limit holds the request, except (launch)
    when the error is negative and integrating unwinds the integrator.
    """
    limit = cs[C_TFC] + dp[D_RAMP] * dt
    if pi > limit:
        tfc = limit
        if unwind_when_limited and e < 0.0:
            cs[C_I] += dp[D_KI] * e * dt
    else:
        tfc = pi
        cs[C_I] += dp[D_KI] * e * dt
    return min(max(tfc, 0.0), t_max)


@numba.njit(cache=True)
def _stuck_two_ticks(cs, slip):
    """True once the slip has stayed under 1 rad/s for two consecutive ticks (lock-up)."""
    if abs(slip) < 1.0:
        cs[C_CNT] += 1.0
    else:
        cs[C_CNT] = 0.0
    return cs[C_CNT] >= 2.0


@numba.njit(cache=True)
def _controller(kind, k, tk, dt, we_m, wc_m, gear, te_prev, dp, cs, pv_tcu):
    """Driver + ECU + TCU at tick k: returns (engine torque command, clutch torque request,
    bearing command, requested gear)."""
    t_max = pv_tcu[L.GEOMETRY_MAX_TORQUE_NM]
    idle = pv_tcu[L.ENGINE_IDLE_SPEED_RAD_S]
    b_e = pv_tcu[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD]
    kiss = position_for_torque(0.0, pv_tcu)
    slip = we_m - wc_m
    phase = int(cs[C_PHASE])
    want_gear = 1
    x_ref = -1.0
    if kind == 0:  # ---------------- launch ----------------
        if phase == 0:
            s = tk - dp[D_TSTART]
            w_tgt = idle
            tfc = 0.0
            if s < -_STANDBY_LEAD_S:
                x_ref = kiss - _STANDBY_BELOW_KISS_MM
            if s >= 0.0:
                w_tgt = idle + (dp[D_WG] - idle) * (1.0 - math.exp(-s / dp[D_TAUG]))
                u = min(s / dp[D_TSLIP], 1.0)
                slip_ref = w_tgt * (1.0 - u) ** 2
                e = slip - slip_ref
                pi = cs[C_I] + dp[D_KP] * e
                tfc = _clutch_pi(cs, dp, pi, e, dt, t_max, True)
                if _stuck_two_ticks(cs, slip) or s > dp[D_TSLIP] + 1.5:
                    cs[C_PHASE] = 1.0
                    cs[C_TPH] = tk
                    cs[C_TE] = te_prev
                    cs[C_S0] = tfc
            e_g = w_tgt - we_m
            cs[C_IG] += dp[D_KIG] * e_g * dt
            t_cmd = b_e * we_m + tfc + dp[D_KPG] * e_g + cs[C_IG]
            cs[C_TFC] = tfc
        else:
            s = tk - cs[C_TPH]
            tfc = _ramp(cs[C_S0], t_max, s, 0.3)
            t_cmd = _throttle(s, cs[C_TE], dp) + _wobble(tk, dp) * min(s / 0.3, 1.0)
            cs[C_TFC] = tfc
    else:  # ---------------- upshift ----------------
        want_gear = 1
        tfc = t_max
        t_cmd = dp[D_TDRIVE] + _wobble(tk, dp)
        if phase == 0:
            if tk >= dp[D_TREQ]:
                cs[C_PHASE] = 1.0
                cs[C_TPH] = tk
                cs[C_TE] = te_prev
                phase = 1
        if phase == 1:  # torque handover: engine torque and clutch load ramp down together
            u = (tk - cs[C_TPH]) / dp[D_TRED]
            if u < 1.0:
                t_cmd = cs[C_TE] * (1.0 - u)
                tfc = t_max * (1.0 - u)
            else:
                cs[C_PHASE] = 2.0
                phase = 2
                cs[C_WSYNC] = wc_m * total_ratio(2, pv_tcu) / total_ratio(1, pv_tcu)
        if phase == 2 or phase == 3:  # clutch open, gear out, neutral, synchroniser
            tfc = 0.0
            x_ref = kiss - _RELEASE_BELOW_KISS_MM
            e_g = cs[C_WSYNC] - we_m
            t_cmd = b_e * we_m + 2.0 * e_g
            if phase == 2:
                # the TCU's own first-order model of the bearing says the clutch is open
                cs[C_XM] = x_ref + (cs[C_XM] - x_ref) * math.exp(
                    -dt / pv_tcu[L.ACTUATOR_TIME_CONSTANT_S])
                if cs[C_XM] < kiss - 0.3:
                    cs[C_PHASE] = 3.0
                    phase = 3
            if phase == 3:
                want_gear = 2
                if gear == 2:
                    cs[C_PHASE] = 4.0
                    phase = 4
                    cs[C_TPH] = tk
                    cs[C_S0] = slip
                    cs[C_I] = 0.0
                    cs[C_TFC] = 0.0
                    cs[C_TE] = te_prev
        if phase == 4:  # engage 2nd with slip, pull the engine down, lock up
            want_gear = 2
            s = tk - cs[C_TPH]
            u = min(s / dp[D_TSLIP], 1.0)
            slip_ref = cs[C_S0] * (1.0 - u) ** 2
            d_ref = -2.0 * cs[C_S0] * (1.0 - u) / dp[D_TSLIP] if u < 1.0 else 0.0
            e = slip - slip_ref
            ff = te_prev - engine_inertia(pv_tcu) * d_ref
            pi = ff + cs[C_I] + dp[D_KP] * e
            tfc = _clutch_pi(cs, dp, pi, e, dt, t_max, False)
            cs[C_TFC] = tfc
            t_cmd = _ramp(cs[C_TE], dp[D_TDRIVE2], s, 0.3)
            if _stuck_two_ticks(cs, slip) or s > dp[D_TSLIP] + 1.0:
                cs[C_PHASE] = 5.0
                cs[C_TPH] = tk
                cs[C_S0] = tfc
                cs[C_TE] = t_cmd
        elif phase == 5:
            want_gear = 2
            s = tk - cs[C_TPH]
            tfc = _ramp(cs[C_S0], t_max, s, 0.25)
            t_cmd = _throttle(s + 0.3, dp[D_TDRIVE2], dp) + _wobble(tk, dp) * min(s / 0.3, 1.0)
    if x_ref < 0.0:
        x_ref = position_for_torque(tfc, pv_tcu)
    return t_cmd, tfc, x_ref, want_gear


# --------------------------------------------------------------------------------------
# Manoeuvres
# --------------------------------------------------------------------------------------


@dataclass
class _Manoeuvre:
    name: str
    kind: int              # 0 launch, 1 upshift
    t: np.ndarray
    init: np.ndarray
    dp: np.ndarray
    noise_e: np.ndarray
    noise_c: np.ndarray
    rng: np.random.Generator
    judder_phase: float
    nuisance: Nuisance | None = None  # the run's tolerance draws (None: the nominal vehicle)


def _ticks(duration: float, rng: np.random.Generator) -> np.ndarray:
    n = int(round(duration / SAMPLE_PERIOD_S)) + 1
    t = np.arange(n) * SAMPLE_PERIOD_S + rng.uniform(-JITTER_S, JITTER_S, n)
    t[0] = 0.0
    return t


def _pedal(dp: np.ndarray, rng: np.random.Generator) -> None:
    """Pedal wobble: a few N m at 0.3-2 Hz (assumption: a human foot on a smooth road). It
    also keeps the 0.5 N m torque quantisation from becoming a constant bias while the
    throttle is nominally held."""
    dp[D_WA1] = rng.uniform(1.5, 3.0)
    dp[D_WF1] = rng.uniform(0.3, 0.7)
    dp[D_WP1] = rng.uniform(0.0, 2.0 * math.pi)
    dp[D_WA2] = rng.uniform(0.8, 1.5)
    dp[D_WF2] = rng.uniform(1.1, 2.0)
    dp[D_WP2] = rng.uniform(0.0, 2.0 * math.pi)


def _start_temperatures(rng, i: int, n: int, lo: float, hi: float) -> tuple[float, float]:
    """Facing temperature of manoeuvre i of n, spread over [lo, hi] C, and the cushion a few
    degrees below its steady state with the facing and ambient air (eq. 1)."""
    theta_cm = lo + (hi - lo) * (i + rng.uniform(0.1, 0.9)) / max(n, 1)
    theta_cs = float(cushion_steady_state_C(theta_cm, AMBIENT_C, pack(_P0))) \
        - rng.uniform(0.0, 8.0)
    return theta_cm, theta_cs


def _manoeuvre(name: str, kind: int, duration: float, init: np.ndarray, dp: np.ndarray,
               rng) -> _Manoeuvre:
    """Ticks, speed-sensor noise and the judder phase drawn for one manoeuvre."""
    t = _ticks(duration, rng)
    return _Manoeuvre(name, kind, t, init, dp,
                      rng.normal(0.0, SPEED_NOISE_RAD_S, t.size),
                      rng.normal(0.0, SPEED_NOISE_RAD_S, t.size), rng,
                      float(rng.uniform(0.0, 2.0 * math.pi)))


def _launch(i: int, n: int, seed: int) -> _Manoeuvre:
    rng = np.random.default_rng([seed, 1, i])
    # initial facing temperatures spread over 80-300 C (brief: ~80-320 C; above ~300 C the
    # nominal fade table, 0.35 at 350 C, lets a launch's own heat stop it locking)
    theta_cm, theta_cs = _start_temperatures(rng, i, n, 80.0, 300.0)
    dp = np.zeros(N_D)
    dp[D_TSTART] = rng.uniform(0.5, 1.0)     # assumption: standstill before the launch
    dp[D_WG] = rng.uniform(185.0, 230.0)     # brief: launch speed ~200-250 rad/s
    dp[D_TAUG] = rng.uniform(0.3, 0.6)
    dp[D_RAMP] = rng.uniform(150.0, 300.0)   # N m/s clutch-request rate limit
    dp[D_TSLIP] = rng.uniform(2.0, 2.8)      # s to lock-up (paper: ~2.5 s launches)
    dp[D_KP] = 0.8                           # N m per rad/s slip (assumption: ~5 rad/s loop)
    dp[D_KI] = 3.0
    dp[D_KPG] = 2.0                          # governor: 10 rad/s on J_e = 0.2 kg m^2
    dp[D_KIG] = 8.0
    dp[D_T1] = rng.uniform(40.0, 80.0)       # after lock-up: moderate throttle ...
    dp[D_D1] = rng.uniform(0.8, 1.5)
    dp[D_TOFF] = rng.uniform(-30.0, 0.0)     # ... tip-out (motoring) ...
    dp[D_D2] = rng.uniform(0.5, 1.0)
    dp[D_T2] = rng.uniform(35.0, 70.0)       # ... tip-in
    dp[D_TIP] = rng.uniform(0.03, 0.12)      # s: quick pedal moves excite shuffle
    _pedal(dp, rng)
    duration = dp[D_TSTART] + dp[D_TSLIP] + 0.3 + dp[D_D1] + dp[D_D2] + rng.uniform(2.5, 3.5)
    idle = _P0.engine.idle_speed_rad_s
    init = np.array([idle, theta_cm, theta_cs, AMBIENT_C, 0.0,
                     _P0.driveline.engine_damping_Nms_rad * idle])
    return _manoeuvre(f"launch_{i + 1:02d}", 0, duration, init, dp, rng)


def _upshift(i: int, n: int, seed: int) -> _Manoeuvre:
    rng = np.random.default_rng([seed, 2, i])
    theta_cm, theta_cs = _start_temperatures(rng, i, n, 80.0, 280.0)
    dp = np.zeros(N_D)
    w0 = rng.uniform(335.0, 365.0)           # brief: ~350 rad/s in 1st (pp §4)
    dp[D_TDRIVE] = rng.uniform(40.0, 80.0)
    dp[D_TREQ] = rng.uniform(0.3, 0.8)
    dp[D_TRED] = rng.uniform(0.12, 0.2)      # s: torque handover ramp
    dp[D_TSLIP] = rng.uniform(0.5, 0.8)      # s: 2nd-gear slip phase (paper ~1.1 s shift)
    dp[D_RAMP] = rng.uniform(600.0, 1000.0)
    dp[D_KP] = 0.8
    dp[D_KI] = 3.0
    dp[D_TDRIVE2] = rng.uniform(30.0, 70.0)
    dp[D_T1] = dp[D_TDRIVE2]
    dp[D_D1] = rng.uniform(1.0, 1.6)
    dp[D_TOFF] = rng.uniform(-30.0, 0.0)
    dp[D_D2] = rng.uniform(0.5, 1.0)
    dp[D_T2] = rng.uniform(50.0, 100.0)
    dp[D_TIP] = rng.uniform(0.03, 0.12)
    _pedal(dp, rng)
    duration = (dp[D_TREQ] + dp[D_TRED] + 0.25 + dp[D_TSLIP] + dp[D_D1] + dp[D_D2]
                + rng.uniform(3.0, 4.0))
    init = np.array([w0, theta_cm, theta_cs, AMBIENT_C, 1.0, dp[D_TDRIVE]])
    return _manoeuvre(f"upshift_{i + 1:02d}", 1, duration, init, dp, rng)

