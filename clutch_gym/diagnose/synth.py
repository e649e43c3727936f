"""Synthetic test-drive recordings from a higher-fidelity *truth* plant with concealed effects.

The recordings test the model-mismatch diagnosis tool (``shared/reference/mismatch_tool.md``
§6.1 tier 2): a truth simulator that shares the nominal physics *functions* (eq. 4 clutch
torque, cushion curve, friction map, road load, inertias, engine envelope, thermal steps) but
not the plant's integrator drives a closed-loop driver/TCU through launches and 1st -> 2nd
upshifts, and may carry effects the nominal model lacks, in functional forms that differ from
the diagnosis library's (§6.1: "results with exactly matching forms are optimistic").
``answer_key.json`` is for the scorer only; the recordings and sidecars do not name the effect.

Truth plant (no effect = the nominal physics)
---------------------------------------------
* Integrator: Heun (RK2) on steps of at most 0.5 ms (the plant: explicit Euler, 2.5 ms), with
  Karnopp-type stick/slip: locked while the torque needed to stay locked is within the static
  capacity; a slip crossing zero inside a step is located by interpolating the predictor, the
  speeds merge with momentum conserved and the stick test decides again. The synchroniser's
  speed match is located the same way; it starts exactly ``neutral_time`` after gear-out.
* Actuator: the nominal first-order lag, stepped exactly (``physics.actuator``).
* Thermal: facing heat balance and cushion eq. (3) stepped once per control period with the
  period's friction power (``physics.thermal``, the plant's semantics); the fade factor is
  taken at the period's start temperature, as the plant does.
* Gear actuator: the TCU pulls the dog clutch out at its 100 Hz tick once it has asked for the
  new gear and the clutch torque is below ``gear_release_torque``; gear-out is on a sample.
* Timing: control loop and logger share the jittered 100 Hz ticks; commands are held from
  their tick to the next; each period is integrated with its true length.

Manoeuvres (seeded; per case ``n_launch`` launches and ``n_upshift`` upshifts)
-----------------------------------------------------------------------------
* launch (7-9 s): standstill in 1st with the clutch 0.4 mm below the TCU's kiss point, the
  engine on its idle governor; then the governor target rises towards 185-230 rad/s and the
  TCU closes the clutch with a rate-limited slip PI (slip reference to zero in 2-2.8 s); at
  lock-up the clutch closes fully and the driver drives on: throttle, tip-out, tip-in.
  Initial facing temperature spread over 80-300 C, cushion near its eq. (1) steady state.
* upshift (6-8 s): engaged in 1st at 335-365 rad/s; torque handover (engine and clutch torque
  ramp down together), clutch open 1 mm below the kiss point, gear out, synchroniser, gear
  in, clutch closes with slip while the engine is pulled down (0.5-0.8 s), lock-up, then
  throttle, tip-out, tip-in in 2nd. Facing temperature 80-280 C.
The TCU maps its clutch torque request to ``x_to_ref`` with the temperature-blind
:func:`clutch_gym.tcu.position_for_torque` (paper §VIII); the driver's pedal always wobbles by
a few N m (0.3-2 Hz).

Effects (``size`` in [0, 1]: 0 = none, 1 = strong but physically plausible; the parameters
grow linearly with size unless noted; ``slip_stribeck`` also takes negative sizes)

============================  ====================  ===  ===========================================
effect                        family                lib  truth form; parameters at size 1
============================  ====================  ===  ===========================================
fade_exponential              friction_fade         yes  mu *= exp(-((theta_cm - 200 C)/T)^2) above
                                                         200 C; T = 80 C / size (200 C at 0.4)
slip_stribeck                 friction_slip_slope   yes  mu *= 1 + g tanh(v_s / 2 m/s); g = 0.3 size
kiss_drift_quadratic          kiss_point_drift      yes  kiss earlier by o + q ((theta_cs-80)/100)^2
                                                         at the bearing; o = 0.12 mm, q = 0.15 mm
cushion_softening_nonlinear   cushion_stiffness     yes  F *= 1 - k max((theta_cs - 80)/100, 0)^1.5;
                                                         k = 0.15
shaft_compliance              driveline_compliance  yes  drive shaft k, c (zeta 0.1) + 10 N m
                                                         Coulomb; locked-1st mode 3 Hz / sqrt(size)
actuator_deadtime_2nd_order   actuator_dynamics     yes  dead time 60 ms, then two lags
                                                         tau1 = 0.06 s, tau2 = 0.04 s (sum 0.1 s)
engine_torque_bias_delay      engine_torque_error   yes  T_crank(t) = g T_ecu(t - d) + T0;
                                                         g = 0.85, d = 80 ms, T0 = -6 N m
mass_grade                    road_load_error       yes  payload +30 %, grade 0.06 rad (hill-hold
                                                         brake at rest); not in vehicle.toml
speed_sensor_gain             sensor_error          yes  omega_c read as (1 + e) omega_c; e = 0.04
backlash                      out_of_library        no   lash, 4 deg at the wheels, in a stiff
                                                         (12 Hz, zeta 0.3) shaft
open_drag                     out_of_library        no   (d0 + d1 |slip|) across the clutch while
                                                         below the kiss point; 3 N m, 0.02 N m s/rad
judder                        out_of_library        no   mu *= 1 + a sin(2 pi f t + phi) in slip;
                                                         a = 0.3, f = 9 Hz, phi per recording
============================  ====================  ===  ===========================================

Sensor chain (every recording)
------------------------------
===============  =============================================================================
channel          model
===============  =============================================================================
t_s              ticks k * 10 ms + U(-1, 1) ms jitter (t_0 = 0), strictly increasing
omega_e, omega_c truth at t_s + N(0, 0.3 rad/s), quantised to 0.1 rad/s
T_e_Nm           ECU torque estimate of the *previous* period (one-sample delay), 0.5 N m steps
x_to_mm          bearing position + N(0, 0.01 mm), quantised to 0.005 mm (optional)
x_to_ref_mm      the TCU command, held from this sample to the next
gear             engaged gear after this tick's gear logic (0 in neutral)
theta_cm/cs_C    TCU estimates: truth + N(0, 1 C), updated every 0.5 s and held (optional)
theta_a_C        ambient, constant 25 C
T_fc_ref_Nm      clutch torque the TCU asked for (0 while the clutch is held open)
===============  =============================================================================

A replay that wants the engine torque of the period [t_k, t_k+1) reads ``T_e_Nm[k + 1]``
(:data:`ENGINE_TORQUE_DELAY_SAMPLES`); :func:`replay_nominal` does so. A launch starts with the
bearing at ``x_to_ref_mm[0]``, an upshift locked in 1st with the clutch closed (8 mm).

Answer key
----------
``{"seed", "effects": [{"name", "family", "in_library", "size", "params",
"effect_to_noise", "effect_to_noise_window_max"}], "total_effect_to_noise", ...,
"noise", "recordings"}``. ``effect_to_noise`` = RMS over all recordings and both speed
channels of (truth with the effect - truth without it, driven open loop by the same recorded
bearing command, ECU torque and gear request), noise-free sensor readings, over the speed
noise sigma; ``..._window_max`` is the largest such RMS over 0.5 s windows (effects that act
only in part of a manoeuvre, e.g. judder in slip, show there).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from clutch_gym import layout as L
from clutch_gym.params import ClutchParams, pack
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
from clutch_gym.physics.engine import delivered_torque, engine_torque
from clutch_gym.physics.friction import temperature_factor
from clutch_gym.physics.thermal import (
    cushion_steady_state_C,
    cushion_temperature_step,
    facing_temperature_step,
)
from clutch_gym.tcu import position_for_torque

# --------------------------------------------------------------------------------------
# Sensor chain and timing
# --------------------------------------------------------------------------------------
SAMPLE_PERIOD_S = 0.01        # 100 Hz CAN logging (mismatch_tool.md §2: median 10 ms)
JITTER_S = 0.001              # brief: |jitter| <= 1 ms, uniform
SPEED_NOISE_RAD_S = 0.3       # brief: Gaussian sigma on both speeds
SPEED_QUANTUM_RAD_S = 0.1     # brief: speed quantisation
TORQUE_QUANTUM_NM = 0.5       # brief: ECU torque signal resolution
ENGINE_TORQUE_DELAY_SAMPLES = 1  # brief: the ECU estimate arrives one sample late
POSITION_NOISE_MM = 0.01      # brief: bearing position sensor sigma
POSITION_QUANTUM_MM = 0.005   # brief: bearing position resolution
TEMPERATURE_NOISE_C = 1.0     # brief: TCU temperature estimate sigma
TEMPERATURE_UPDATE_S = 0.5    # brief: slow channel, sample and hold
AMBIENT_C = 25.0              # brief: ambient air, constant
MAX_STEP_S = 0.5e-3           # brief: truth integrator step (5 per plant substep of 2.5 ms)
WINDOW_S = 0.5                # window of the local effect-to-noise ratio (answer key)

NOISE = {
    "sample_period_s": SAMPLE_PERIOD_S, "jitter_max_s": JITTER_S,
    "speed_sigma_rad_s": SPEED_NOISE_RAD_S, "speed_quantum_rad_s": SPEED_QUANTUM_RAD_S,
    "torque_quantum_Nm": TORQUE_QUANTUM_NM, "torque_delay_samples": ENGINE_TORQUE_DELAY_SAMPLES,
    "position_sigma_mm": POSITION_NOISE_MM, "position_quantum_mm": POSITION_QUANTUM_MM,
    "temperature_sigma_C": TEMPERATURE_NOISE_C, "temperature_update_s": TEMPERATURE_UPDATE_S,
}

# --------------------------------------------------------------------------------------
# Effect vector (compiled code reads it; 0 everywhere = the nominal physics)
# --------------------------------------------------------------------------------------
(E_FADE_INV_T, E_FADE_ONSET, E_STRIB_G, E_STRIB_V, E_KISS_OFF, E_KISS_QUAD, E_SOFT_K,
 E_SHAFT_K, E_SHAFT_C, E_SHAFT_COUL, E_LASH, E_ACT_DELAY, E_ACT_TAU1, E_ACT_TAU2,
 E_ENG_GAIN, E_ENG_OFF, E_ENG_DELAY, E_WC_GAIN, E_DRAG_D0, E_DRAG_D1, E_JUD_A, E_JUD_F,
 E_JUD_PHASE, E_HILL) = range(24)
N_E = 24


def _null_effects() -> np.ndarray:
    ev = np.zeros(N_E)
    ev[E_ENG_GAIN] = 1.0
    ev[E_FADE_ONSET] = 200.0
    ev[E_STRIB_V] = 2.0
    return ev


# ---- driveline numbers used by the shaft effects ------------------------------------
_P0 = ClutchParams()
_R1 = _P0.gear_ratio(1)
_J_E = _P0.driveline.engine_inertia_kg_m2 + _P0.driveline.flywheel_inertia_kg_m2
_J_P = _P0.driveline.clutch_inertia_kg_m2 + _P0.driveline.primary_shaft_inertia_kg_m2
_J_A2 = _P0.driveline.secondary_inertia_kg_m2
_J_WH = _P0.vehicle.wheel_inertia_kg_m2 + _P0.vehicle.mass_kg * _P0.vehicle.wheel_radius_m ** 2
#: gearbox side seen at the wheels with the clutch locked in 1st (engine + primary + J_a2)
_J_GB1 = (_J_E + _J_P) * _R1 ** 2 + _J_A2
_J_MODE1 = _J_GB1 * _J_WH / (_J_GB1 + _J_WH)  # reduced inertia of the first shuffle mode


def _shaft_for_frequency(f_hz: float, zeta: float) -> tuple[float, float]:
    """(k [N m/rad], c [N m s/rad]) at the wheels giving a locked-1st mode f_hz, damping zeta."""
    w = 2.0 * math.pi * f_hz
    k = w * w * _J_MODE1
    return k, 2.0 * zeta * math.sqrt(k * _J_MODE1)


# --------------------------------------------------------------------------------------
# Effects
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EffectSpec:
    """One concealable effect: its diagnosis family and its physical parameters at a size."""

    name: str
    family: str
    in_library: bool
    description: str
    parameters: Callable[[float], dict] = field(repr=False)
    size_range: tuple[float, float] = (0.0, 1.0)


def _p_fade(s):
    # T ~ 80-200 C (brief): 80 C / size; LuK-type resin fade above ~200 C (pp §2.3)
    return {"onset_C": 200.0, "width_C": (80.0 / s) if s > 0 else None,
            "inverse_width_per_K": s / 80.0}


def _p_stribeck(s):
    # assumption: +-30 % mu change between rest and fast sliding (pin-on-disc studies of
    # phenolic facings report 10-40 %, mismatch_tool.md §2); 2 m/s saturation scale (brief)
    return {"gain": 0.30 * s, "speed_scale_m_s": 2.0}


def _p_kiss(s):
    # assumption: 0.12 mm wear/adjustment offset + up to 0.34 mm at 230 C of extra expansion
    # at the bearing (the nominal linear advance is 0.18 mm there; Myklebust & Eriksson report
    # torque-curve shifts of several tens of percent of the range with temperature)
    return {"offset_mm": 0.12 * s, "quadratic_mm_per_100K2": 0.15 * s,
            "reference_C": 80.0, "direction": "earlier kiss (more torque) when hot"}


def _p_soft(s):
    # assumption: up to -28 % load at 230 C for size 1 (spring steel relaxation plus facing
    # creep); the optional linear steel softening of pp §2.4 is 3e-4/K (-4.5 % at 230 C)
    return {"coefficient": 0.15 * s, "exponent": 1.5, "reference_C": 80.0, "scale_C": 100.0}


def _p_shaft(s):
    # 1st mode 3 Hz at size 1, rising as 1/sqrt(size) (compliance ~ size): 8 Hz at 0.14;
    # shuffle 2-10 Hz (mismatch_tool.md §2); zeta 0.10 light damping (assumption: tyres)
    if s <= 0:
        return {"stiffness_Nm_rad": None, "damping_Nms_rad": 0.0, "coulomb_Nm": 0.0,
                "first_mode_hz": None}
    f = 3.0 / math.sqrt(s)
    k, c = _shaft_for_frequency(f, 0.10)
    return {"stiffness_Nm_rad": k, "damping_Nms_rad": c, "coulomb_Nm": 10.0 * s,
            "first_mode_hz": f, "damping_ratio": 0.10}


def _p_actuator(s):
    # transport delay 20-60 ms (brief); the nominal tau = 0.1 s split into two lags so the
    # response becomes S-shaped (critically damped-like) while the total lag stays 0.1 s
    tau = _P0.actuator.time_constant_s
    return {"dead_time_s": 0.060 * s, "tau1_s": tau * (1.0 - 0.4 * s), "tau2_s": tau * 0.4 * s}


def _p_engine(s):
    # gain 0.85-0.95 and 30-80 ms (brief); offset: unmodelled friction (assumption)
    return {"gain": 1.0 - 0.15 * s, "offset_Nm": -6.0 * s, "delay_s": 0.080 * s}


def _p_mass(s):
    # +10..+30 % payload and 1-6 % grade (brief); hill-hold brake while at rest uphill
    return {"mass_factor": 1.0 + 0.30 * s, "mass_kg": _P0.vehicle.mass_kg * (1.0 + 0.30 * s),
            "road_grade_rad": 0.06 * s}


def _p_sensor(s):
    # pulse-wheel tooth count / calibration error 1-4 % (brief)
    return {"omega_c_gain_error": 0.04 * s}


def _p_backlash(s):
    # "a few degrees at the wheels" (brief); contact stiffness: 12 Hz first mode, zeta 0.3
    # (assumption: stiff enough that the lash, not the compliance, dominates)
    k, c = _shaft_for_frequency(12.0, 0.30)
    return {"gap_deg": 4.0 * s, "half_gap_rad": math.radians(2.0 * s),
            "contact_stiffness_Nm_rad": k, "contact_damping_Nms_rad": c}


def _p_drag(s):
    # assumption: residual drag of a sticky release / pilot bearing, a few N m
    return {"d0_Nm": 3.0 * s, "d1_Nms_rad": 0.02 * s}


def _p_judder(s):
    # take-up judder 5-20 Hz (mismatch_tool.md §2), 9 Hz inside the brief's 8-15 Hz;
    # assumption: +-30 % friction oscillation at size 1 (objectionable judder)
    return {"amplitude": 0.30 * s, "frequency_hz": 9.0}


EFFECTS: dict[str, EffectSpec] = {e.name: e for e in (
    EffectSpec("fade_exponential", "friction_fade", True,
               "Gaussian-shoulder friction fade above 200 C on top of the nominal table",
               _p_fade),
    EffectSpec("slip_stribeck", "friction_slip_slope", True,
               "saturating mu - sliding-speed dependence (negative size: falling mu)",
               _p_stribeck, (-1.0, 1.0)),
    EffectSpec("kiss_drift_quadratic", "kiss_point_drift", True,
               "kiss point offset plus a drift quadratic in cushion temperature", _p_kiss),
    EffectSpec("cushion_softening_nonlinear", "cushion_stiffness", True,
               "cushion load falling as ((theta_cs - 80)/100)^1.5", _p_soft),
    EffectSpec("shaft_compliance", "driveline_compliance", True,
               "torsional drive shaft (stiffness, damping, Coulomb) between gearbox and wheels",
               _p_shaft),
    EffectSpec("actuator_deadtime_2nd_order", "actuator_dynamics", True,
               "bearing actuator with dead time and a second-order (two-lag) response",
               _p_actuator),
    EffectSpec("engine_torque_bias_delay", "engine_torque_error", True,
               "crank torque = gain x delayed ECU estimate + offset", _p_engine),
    EffectSpec("mass_grade", "road_load_error", True,
               "extra payload and an uphill grade not in the parameter file", _p_mass),
    EffectSpec("speed_sensor_gain", "sensor_error", True,
               "clutch-speed sensor reads (1 + e) omega_c", _p_sensor),
    EffectSpec("backlash", "out_of_library", False,
               "driveline lash: free play at torque reversals", _p_backlash),
    EffectSpec("open_drag", "out_of_library", False,
               "drag torque across the open clutch (sticky release bearing)", _p_drag),
    EffectSpec("judder", "out_of_library", False,
               "self-excited oscillation of mu during slip at a fixed frequency", _p_judder),
)}


def _apply_effect(name: str, prm: dict, ev: np.ndarray, pv: np.ndarray) -> None:
    """Write one effect's parameters into the effect vector / truth parameter row."""
    if name == "fade_exponential":
        ev[E_FADE_INV_T] = prm["inverse_width_per_K"]
        ev[E_FADE_ONSET] = prm["onset_C"]
    elif name == "slip_stribeck":
        ev[E_STRIB_G] = prm["gain"]
        ev[E_STRIB_V] = prm["speed_scale_m_s"]
    elif name == "kiss_drift_quadratic":
        ev[E_KISS_OFF] = prm["offset_mm"]
        ev[E_KISS_QUAD] = prm["quadratic_mm_per_100K2"]
    elif name == "cushion_softening_nonlinear":
        ev[E_SOFT_K] = prm["coefficient"]
    elif name == "shaft_compliance":
        if prm["stiffness_Nm_rad"] is not None:
            ev[E_SHAFT_K] = prm["stiffness_Nm_rad"]
            ev[E_SHAFT_C] = prm["damping_Nms_rad"]
            ev[E_SHAFT_COUL] = prm["coulomb_Nm"]
    elif name == "actuator_deadtime_2nd_order":
        ev[E_ACT_DELAY] = prm["dead_time_s"]
        ev[E_ACT_TAU1] = prm["tau1_s"]
        ev[E_ACT_TAU2] = prm["tau2_s"]
    elif name == "engine_torque_bias_delay":
        ev[E_ENG_GAIN] = prm["gain"]
        ev[E_ENG_OFF] = prm["offset_Nm"]
        ev[E_ENG_DELAY] = prm["delay_s"]
    elif name == "mass_grade":
        pv[L.VEHICLE_MASS_KG] = prm["mass_kg"]
        pv[L.VEHICLE_ROAD_GRADE_RAD] = prm["road_grade_rad"]
        ev[E_HILL] = 1.0 if prm["road_grade_rad"] > 0 else 0.0
    elif name == "speed_sensor_gain":
        ev[E_WC_GAIN] = prm["omega_c_gain_error"]
    elif name == "backlash":
        if prm["half_gap_rad"] > 0:
            ev[E_LASH] = prm["half_gap_rad"]
            if ev[E_SHAFT_K] == 0.0:  # a compliance effect, if present, supplies the shaft
                ev[E_SHAFT_K] = prm["contact_stiffness_Nm_rad"]
                ev[E_SHAFT_C] = prm["contact_damping_Nms_rad"]
    elif name == "open_drag":
        ev[E_DRAG_D0] = prm["d0_Nm"]
        ev[E_DRAG_D1] = prm["d1_Nms_rad"]
    elif name == "judder":
        ev[E_JUD_A] = prm["amplitude"]
        ev[E_JUD_F] = prm["frequency_hz"]
    else:  # pragma: no cover - guarded by EFFECTS
        raise KeyError(name)


# order in which effects are applied (compliance before backlash: backlash reuses its shaft)
_ORDER = tuple(EFFECTS)


def _build(effects: Sequence[tuple[str, float, dict]], pv_nom: np.ndarray):
    ev = _null_effects()
    pv = pv_nom.copy()
    for name in _ORDER:
        for n, size, prm in effects:
            if n == name and size != 0.0:
                _apply_effect(n, prm, ev, pv)
    return ev, pv


# --------------------------------------------------------------------------------------
# Compiled truth plant
# --------------------------------------------------------------------------------------
# state vector of the truth plant
(S_WE, S_WC, S_WW, S_PHI, S_X, S_X1, S_THCM, S_THCS, S_LOCKED, S_DIR, S_GEAR, S_TARGET,
 S_TOUT, S_SYNC, S_TFC, S_WFRIC, S_TEPREV) = range(17)
N_S = 17
# per-tick outputs
(O_WE, O_WC, O_WW, O_X, O_GEAR, O_THCM, O_THCS, O_TEST, O_TCRANK, O_TFC, O_LOCKED, O_WEM,
 O_WCM, O_TARGET) = range(14)
N_O = 14
# driver / TCU parameters (one vector, meaning by manoeuvre)
(D_TSTART, D_WG, D_TAUG, D_RAMP, D_TSLIP, D_KP, D_KI, D_T1, D_D1, D_TOFF, D_D2, D_T2,
 D_TIP, D_KPG, D_KIG, D_TDRIVE, D_TREQ, D_TRED, D_TDRIVE2, D_WA1, D_WF1, D_WP1, D_WA2, D_WF2,
 D_WP2) = range(25)
N_D = 25
# controller memory
(C_PHASE, C_I, C_IG, C_CNT, C_TPH, C_TFC, C_TE, C_XM, C_S0, C_WSYNC) = range(10)
N_C = 10

_MAX_EVENTS = 8  # events located inside one step (as the plant); the rest runs plainly
_RELEASE_BELOW_KISS_MM = 1.0  # assumption: the TCU opens 1 mm past its kiss point for a shift
_STANDBY_BELOW_KISS_MM = 0.4  # assumption: standstill in gear, clutch held just open (no creep)
_STANDBY_LEAD_S = 0.2         # assumption: the TCU moves to the kiss point this long before
                              # it starts to close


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


@numba.njit(cache=True)
def _meas(v, noise, per_unit):
    """Sensor reading: v + noise rounded to 1/per_unit (division keeps decimals exact)."""
    return math.floor((v + noise) * per_unit + 0.5) / per_unit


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


@numba.njit(cache=True)
def _simulate(closed, kind, pv, pv_tcu, ev, dp, t, init, noise_e, noise_c, tcmd, tfcref, xref,
              reqgear, out):
    """Run one manoeuvre on the ticks t. Closed loop: the driver/TCU writes tcmd, tfcref, xref,
    reqgear; open loop: they are read. ``init`` = (omega_e, theta_cm, theta_cs, theta_a,
    engaged, T_e0)."""
    n = t.shape[0]
    st = np.zeros(N_S)
    cs = np.zeros(N_C)
    theta_a = init[3]
    engaged = init[4] > 0.5
    st[S_WE] = init[0]
    st[S_THCM] = init[1]
    st[S_THCS] = init[2]
    st[S_GEAR] = 1.0
    st[S_TARGET] = 1.0
    if engaged:
        st[S_WC] = init[0]
        st[S_WW] = init[0] / total_ratio(1, pv)
        st[S_X] = pv[L.ACTUATOR_STROKE_MAX_MM]
        st[S_LOCKED] = 1.0
        if ev[E_SHAFT_K] > 0.0:  # shaft pre-twisted by the driving torque
            t_w = init[5] * total_ratio(1, pv)
            st[S_PHI] = t_w / ev[E_SHAFT_K] + ev[E_LASH]
    else:
        st[S_X] = position_for_torque(0.0, pv_tcu) - _STANDBY_BELOW_KISS_MM
        st[S_PHI] = -ev[E_LASH]
    st[S_X1] = st[S_X]
    cs[C_XM] = st[S_X]
    x0 = st[S_X]
    te_prev = init[5]
    te0 = init[5]
    gain_c = 1.0 + ev[E_WC_GAIN]
    # shaft stability: step count per period so that the fastest shaft mode is resolved
    w_fast = 0.0
    if ev[E_SHAFT_K] > 0.0:
        j_min = primary_side_inertia(pv) * total_ratio(2, pv) ** 2 \
            + pv[L.DRIVELINE_SECONDARY_INERTIA_KG_M2]
        w_fast = math.sqrt(ev[E_SHAFT_K] / j_min) + ev[E_SHAFT_C] / j_min \
            + ev[E_SHAFT_COUL] / 0.05 / j_min
    delayed_engine = ev[E_ENG_DELAY] > 0.0 or ev[E_ENG_GAIN] != 1.0 or ev[E_ENG_OFF] != 0.0
    for k in range(n):
        tk = t[k]
        we_m = _meas(st[S_WE], noise_e[k], 1.0 / SPEED_QUANTUM_RAD_S)
        wc_m = _meas(gain_c * st[S_WC], noise_c[k], 1.0 / SPEED_QUANTUM_RAD_S)
        dt = t[k + 1] - tk if k < n - 1 else t[k] - t[k - 1]
        gear = int(st[S_GEAR])
        if closed:
            t_cmd, tfc, x_ref, want = _controller(kind, k, tk, dt, we_m, wc_m, gear, te_prev,
                                                  dp, cs, pv_tcu)
            tcmd[k] = t_cmd
            # CAN resolution of the TCU's signals (assumption: 0.001 mm, 0.1 N m); the truth
            # actuator gets the quantised command, so the recorded command is exact
            tfcref[k] = math.floor(tfc * 10.0 + 0.5) / 10.0
            xref[k] = math.floor(x_ref * 1000.0 + 0.5) / 1000.0
            reqgear[k] = want
        # gear actuator at the tick: dog out once asked and the clutch torque is low
        st[S_TARGET] = reqgear[k]
        if gear > 0 and reqgear[k] != gear and abs(st[S_TFC]) <= \
                pv[L.DRIVELINE_GEAR_RELEASE_TORQUE_NM]:
            st[S_GEAR] = 0.0
            st[S_TOUT] = tk
            st[S_SYNC] = 0.0
            st[S_LOCKED] = 0.0
            if ev[E_LASH] > 0.0:
                st[S_PHI] = min(max(st[S_PHI], -ev[E_LASH]), ev[E_LASH])
            else:
                st[S_PHI] = 0.0
        t_est = engine_torque(tcmd[k], te_prev, st[S_WE], dt, pv)
        out[k, O_WE] = st[S_WE]
        out[k, O_WC] = st[S_WC]
        out[k, O_WW] = st[S_WW]
        out[k, O_X] = st[S_X]
        out[k, O_GEAR] = st[S_GEAR]
        out[k, O_THCM] = st[S_THCM]
        out[k, O_THCS] = st[S_THCS]
        out[k, O_TEST] = t_est
        out[k, O_TFC] = st[S_TFC]
        out[k, O_LOCKED] = st[S_LOCKED]
        out[k, O_WEM] = we_m
        out[k, O_WCM] = wc_m
        out[k, O_TARGET] = reqgear[k]
        if k == n - 1:
            out[k, O_TCRANK] = np.nan
            break
        te_prev = t_est
        n_sub = max(int(math.ceil(dt / MAX_STEP_S - 1e-9)), 1)
        if w_fast > 0.0:
            n_sub = max(n_sub, int(math.ceil(dt * w_fast / 0.3)))
        h = dt / n_sub
        fade = temperature_factor(st[S_THCM], pv)
        if ev[E_FADE_INV_T] > 0.0 and st[S_THCM] > ev[E_FADE_ONSET]:
            z = (st[S_THCM] - ev[E_FADE_ONSET]) * ev[E_FADE_INV_T]
            fade *= math.exp(-z * z)
        work = 0.0
        crank_sum = 0.0
        for j in range(n_sub):
            t0 = tk + j * h
            tm = t0 + 0.5 * h
            if delayed_engine:
                te_d = _lookup(t, out[:, O_TEST], tm - ev[E_ENG_DELAY], k, te0)
                t_crank = delivered_torque(ev[E_ENG_GAIN] * te_d + ev[E_ENG_OFF], pv)
            else:
                t_crank = delivered_torque(t_est, pv)
            if ev[E_ACT_DELAY] > 0.0:
                u = _lookup(t, xref, tm - ev[E_ACT_DELAY], k, x0)
            else:
                u = xref[k]
            crank_sum += t_crank
            work += _step(st, t0, h, u, t_crank, fade, pv, ev)
        out[k, O_TCRANK] = crank_sum / n_sub
        theta_cm = st[S_THCM]
        st[S_THCM] = facing_temperature_step(theta_cm, theta_a, work / dt, dt, pv)
        st[S_THCS] = cushion_temperature_step(st[S_THCS], theta_cm, theta_a, dt, pv)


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


@dataclass
class _Run:
    """One manoeuvre through the truth plant: truth per tick and the commands."""

    m: _Manoeuvre
    out: np.ndarray
    tcmd: np.ndarray
    tfcref: np.ndarray
    xref: np.ndarray
    reqgear: np.ndarray


def _run(m: _Manoeuvre, ev: np.ndarray, pv: np.ndarray, pv_tcu: np.ndarray,
         commands: _Run | None = None) -> _Run:
    """Closed loop (``commands`` None) or open loop on another run's commands."""
    n = m.t.size
    ev = ev.copy()
    ev[E_JUD_PHASE] = m.judder_phase
    out = np.zeros((n, N_O))
    if commands is None:
        tcmd, tfcref, xref = np.zeros(n), np.zeros(n), np.zeros(n)
        reqgear = np.ones(n, dtype=np.int64)
        closed = True
    else:
        # open loop: the ECU estimate of the commanded run is the engine command
        tcmd = commands.out[:, O_TEST].copy()
        tfcref, xref = commands.tfcref.copy(), commands.xref.copy()
        reqgear = commands.reqgear.copy()
        closed = False
    _simulate(closed, m.kind, pv, pv_tcu, ev, m.dp, m.t, m.init, m.noise_e, m.noise_c, tcmd,
              tfcref, xref, reqgear, out)
    return _Run(m, out, tcmd, tfcref, xref, reqgear)


def _speeds(run: _Run, ev: np.ndarray) -> np.ndarray:
    """Noise-free sensor readings (omega_e, omega_c) of a run, (n, 2)."""
    return np.stack([run.out[:, O_WE], (1.0 + ev[E_WC_GAIN]) * run.out[:, O_WC]], axis=1)


def _recording(run: _Run, out_dir: Path, position_sensor: bool, temperature_channels: bool):
    from clutch_gym.recordings import Recording

    m = run.m
    rng = m.rng
    n = m.t.size
    o = run.out
    te = np.empty(n)
    d = ENGINE_TORQUE_DELAY_SAMPLES
    te[d:] = o[:n - d, O_TEST]
    te[:d] = m.init[5]
    te = np.round(te / TORQUE_QUANTUM_NM) * TORQUE_QUANTUM_NM
    cols = {
        "t_s": m.t.copy(),
        "omega_e_rad_s": o[:, O_WEM].copy(),
        "omega_c_rad_s": o[:, O_WCM].copy(),
        "T_e_Nm": te,
        "gear": o[:, O_GEAR].astype(np.int64),
        "x_to_ref_mm": run.xref.copy(),
        "theta_a_C": np.full(n, AMBIENT_C),
        "T_fc_ref_Nm": run.tfcref.copy(),
    }
    if position_sensor:
        x = o[:, O_X] + rng.normal(0.0, POSITION_NOISE_MM, n)
        cols["x_to_mm"] = np.floor(x / POSITION_QUANTUM_MM + 0.5) / (1.0 / POSITION_QUANTUM_MM)
    if temperature_channels:
        every = int(round(TEMPERATURE_UPDATE_S / SAMPLE_PERIOD_S))
        for col, idx in (("theta_cm_C", O_THCM), ("theta_cs_C", O_THCS)):
            upd = np.arange(0, n, every)
            vals = np.round(o[upd, idx] + rng.normal(0.0, TEMPERATURE_NOISE_C, upd.size), 1)
            cols[col] = vals[np.arange(n) // every]
    sidecar = {"params": "vehicle.toml",
               "manoeuvre": "launch" if m.kind == 0 else "upshift",
               "initial": {"theta_cm_C": float(m.init[1]), "theta_cs_C": float(m.init[2]),
                           "theta_a_C": float(m.init[3])},
               "known": {"road_grade_rad": _P0.vehicle.road_grade_rad,
                         "mass_kg": _P0.vehicle.mass_kg}}
    return Recording(name=m.name, path=None, sidecar=sidecar,
                     params_path=out_dir / "vehicle.toml", **cols)


def _resolve(effects) -> list[tuple[str, float, dict]]:
    resolved = []
    for item in effects:
        name, size = (item, 0.6) if isinstance(item, str) else item
        if name not in EFFECTS:
            raise ValueError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}")
        spec = EFFECTS[name]
        size = float(size)
        lo, hi = spec.size_range
        if not (lo <= size <= hi) or not math.isfinite(size):
            raise ValueError(f"effect {name}: size {size} outside [{lo}, {hi}]")
        if any(r[0] == name for r in resolved):
            raise ValueError(f"effect {name} given twice")
        resolved.append((name, size, spec.parameters(size)))
    return resolved


def simulate_case(effects: Sequence[tuple[str, float]] = (), seed: int = 0, n_launch: int = 6,
                  n_upshift: int = 4) -> dict:
    """Run a case without writing files: the truth runs and the per-effect open-loop replays.

    Returns {"manoeuvres", "runs" (with effects, closed loop), "effects" (resolved),
    "effect_to_noise" and "effect_to_noise_window_max" (per effect: this effect's marginal
    change, i.e. all effects against all but this one), "total_effect_to_noise",
    "total_effect_to_noise_window_max" (all effects against none), "pv", "ev"}.
    """
    resolved = _resolve(effects)
    pv_nom = pack(_P0)
    ev, pv = _build(resolved, pv_nom)
    mans = ([_launch(i, n_launch, seed) for i in range(n_launch)]
            + [_upshift(i, n_upshift, seed) for i in range(n_upshift)])
    runs = [_run(m, ev, pv, pv_nom) for m in mans]

    def ratio(ev_b, pv_b):
        """(RMS over everything, largest RMS over a 0.5 s window) of the speed change / sigma."""
        sq, cnt, peak = 0.0, 0, 0.0
        w = int(round(WINDOW_S / SAMPLE_PERIOD_S))
        for r in runs:
            b = _run(r.m, ev_b, pv_b, pv_nom, commands=r)
            diff = _speeds(r, ev) - _speeds(b, ev_b)
            sq += float(np.sum(diff * diff))
            cnt += diff.size
            for i in range(0, diff.shape[0], w):
                peak = max(peak, float(np.sqrt(np.mean(diff[i:i + w] ** 2))))
        return (math.sqrt(sq / max(cnt, 1)) / SPEED_NOISE_RAD_S, peak / SPEED_NOISE_RAD_S)

    ratios, peaks = {}, {}
    for name, size, _ in resolved:
        if size == 0.0:
            ratios[name], peaks[name] = 0.0, 0.0
            continue
        others = [r for r in resolved if r[0] != name]
        ev_b, pv_b = _build(others, pv_nom)
        ratios[name], peaks[name] = ratio(ev_b, pv_b)
    active = [r for r in resolved if r[1] != 0.0]
    if not active:
        total = (0.0, 0.0)
    elif len(active) == 1:
        total = (ratios[active[0][0]], peaks[active[0][0]])
    else:
        total = ratio(*_build([], pv_nom))
    return {"manoeuvres": mans, "runs": runs, "effects": resolved, "effect_to_noise": ratios,
            "effect_to_noise_window_max": peaks, "total_effect_to_noise": total[0],
            "total_effect_to_noise_window_max": total[1], "pv": pv, "ev": ev}


def synthesize(out_dir, effects: Sequence[tuple[str, float]] = (), seed: int = 0,
               n_launch: int = 6, n_upshift: int = 4, position_sensor: bool = True,
               temperature_channels: bool = True, fmt: str = "csv") -> dict:
    """Write a case to ``out_dir``: recordings (+ sidecars), ``vehicle.toml``, and the blind
    ``answer_key.json``; returns the answer key.

    ``effects``: (name, size) pairs from :data:`EFFECTS` (a bare name means size 0.6);
    empty for a null case.
    """
    from clutch_gym.recordings import write_recording

    if fmt not in ("csv", "parquet"):
        raise ValueError(f"fmt must be 'csv' or 'parquet', got {fmt!r}")
    if n_launch < 0 or n_upshift < 0 or n_launch + n_upshift < 1:
        raise ValueError("need at least one recording (n_launch + n_upshift >= 1)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    case = simulate_case(effects, seed, n_launch, n_upshift)
    _P0.to_toml(out_dir / "vehicle.toml")
    names = []
    for run in case["runs"]:
        rec = _recording(run, out_dir, position_sensor, temperature_channels)
        write_recording(rec, out_dir / f"{rec.name}.{fmt}", fmt=fmt)
        names.append(rec.name)
    phases = {r.m.name: r.m.judder_phase for r in case["runs"]}
    key = {
        "seed": int(seed),
        "effects": [{"name": n, "family": EFFECTS[n].family,
                     "in_library": EFFECTS[n].in_library, "size": s,
                     "params": dict(p, phase_rad=phases) if n == "judder" else p,
                     "effect_to_noise": case["effect_to_noise"][n],
                     "effect_to_noise_window_max": case["effect_to_noise_window_max"][n]}
                    for n, s, p in case["effects"]],
        "total_effect_to_noise": case["total_effect_to_noise"],
        "total_effect_to_noise_window_max": case["total_effect_to_noise_window_max"],
        "noise": dict(NOISE, position_sensor=bool(position_sensor),
                      temperature_channels=bool(temperature_channels)),
        "recordings": names,
    }
    path = out_dir / "answer_key.json"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(key, indent=2))
    os.replace(tmp, path)
    return key


# --------------------------------------------------------------------------------------
# Nominal replay (self-check of the null chain)
# --------------------------------------------------------------------------------------


def replay_nominal(rec, omega0: tuple[float, float] | None = None) -> np.ndarray:
    """Replay a recording through the nominal :class:`clutch_gym.plant.Plant` (thermal
    dynamics on), with the recorded command, the delay-corrected engine torque, the recorded
    gear-out, and each period's true length. Returns the replayed (omega_e, omega_c), (n, 2).

    ``omega0`` = initial (omega_e, omega_c); default: idle at rest for a launch, the mean of the
    first 5 samples for an upshift.
    """
    from clutch_gym import plant as P

    mano = rec.sidecar.get("manoeuvre", "launch")
    engaged = mano == "upshift"
    p = P.Plant(1, params=rec.params(), thermal_dynamics=True)
    if omega0 is None:
        we0 = (float(np.mean(rec.omega_e_rad_s[:5])) if engaged
               else p.params.engine.idle_speed_rad_s)
    else:
        we0 = omega0[0]
    p.reset(engaged=engaged, omega_e=we0, theta_cm=rec.initial("theta_cm_C"),
            theta_cs=rec.initial("theta_cs_C"), theta_a=rec.initial("theta_a_C"))
    if not engaged:  # the truth starts a launch with the bearing at its first command
        p.states[0, P.X_TO] = rec.x_to_ref_mm[0]
    if engaged and omega0 is not None:
        p.states[0, P.OMEGA_C] = omega0[1]
        p.states[0, P.OMEGA_W] = omega0[1] / p.params.gear_ratio(1)
    n = rec.n
    out = np.empty((n, 2))
    d = ENGINE_TORQUE_DELAY_SAMPLES
    te = np.concatenate([rec.T_e_Nm[d:], np.repeat(rec.T_e_Nm[-1:], d)])
    xr = rec.x_to_ref_mm
    s = p.states[0]
    for k in range(n):
        out[k] = s[P.OMEGA_E], s[P.OMEGA_C]
        if k == n - 1:
            break
        g = int(rec.gear[k])
        if g == 0 and s[P.GEAR] > 0:
            s[P.GEAR] = 0.0
            s[P.TARGET_GEAR] = 2.0
            s[P.NEUTRAL_TIME] = 0.0
        p.param_rows[0, L.SCENARIO_CONTROL_PERIOD_S] = rec.t_s[k + 1] - rec.t_s[k]
        p.step(np.array([te[k]]), np.array([xr[k]]))
    return out


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def _effect_arg(text: str):
    if text == "none":
        return None
    name, _, size = text.partition("=")
    if name not in EFFECTS:
        raise argparse.ArgumentTypeError(
            f"unknown effect {name!r}; choose from: none, {', '.join(EFFECTS)}")
    try:
        value = float(size) if size else 0.6
    except ValueError:
        raise argparse.ArgumentTypeError(f"effect {name}: size {size!r} is not a number") \
            from None
    lo, hi = EFFECTS[name].size_range
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"effect {name}: size {value} outside [{lo}, {hi}]")
    return (name, value)


def _cli(args) -> int:
    effects = [e for e in (args.effect or []) if e is not None]
    t0 = time.perf_counter()
    key = synthesize(args.out, effects, seed=args.seed, n_launch=args.launches,
                     n_upshift=args.upshifts, position_sensor=not args.no_position_sensor,
                     temperature_channels=not args.no_temperature_channels, fmt=args.format)
    desc = ", ".join(f"{e['name']}={e['size']:g} (effect/noise {e['effect_to_noise']:.1f})"
                     for e in key["effects"]) or "none (null case)"
    print(f"synth-recordings: {len(key['recordings'])} recordings, seed {key['seed']}, "
          f"effects: {desc}, {time.perf_counter() - t0:.1f} s")
    print(Path(args.out) / "answer_key.json")
    return 0


def add_cli(subparsers) -> None:
    """Register ``synth-recordings`` on an argparse subparsers object (handler: ``func``)."""
    p = subparsers.add_parser(
        "synth-recordings", help="write synthetic test-drive recordings with concealed effects",
        description="Truth-plant recordings (launches and 1st->2nd upshifts) with optional "
                    "concealed effects, plus a blind answer_key.json. Effects: "
                    + ", ".join(EFFECTS))
    p.add_argument("--effect", action="append", type=_effect_arg, metavar="NAME[=SIZE]",
                   help="effect to conceal (repeatable; size 0..1, default 0.6; 'none' for a "
                        "null case)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--launches", type=int, default=6)
    p.add_argument("--upshifts", type=int, default=4)
    p.add_argument("--no-position-sensor", action="store_true",
                   help="omit x_to_mm (only the command is recorded)")
    p.add_argument("--no-temperature-channels", action="store_true",
                   help="omit the theta_cm_C / theta_cs_C estimate channels")
    p.add_argument("--format", choices=("csv", "parquet"), default="csv")
    p.set_defaults(func=_cli)
