"""Concealed effects of the proving ground, in forms unlike both the diagnosis library's
modules and the project's first generator (``clutch_gym.diagnose.synth``).

``size`` in [0, 1]: 0 = none, 1 = strong but physically plausible; the parameters grow with
size (linearly unless noted).

=======================  ====================  ===  ==========================================
effect                   family                lib  truth form; parameters at size 1
=======================  ====================  ===  ==========================================
fade_logistic            friction_fade         yes  mu x (1 - D / (1 + exp(-(theta_cm - 240 C)
                                                    / 18 K))): a logistic drop starting below
                                                    the nominal 250 C knee; D = 0.28
mu_log_sliding           friction_slip_slope   yes  mu x (1 + g ln(1 + v_s / 0.3 m/s)), v_s the
                                                    sliding speed; g = -0.04 (-14 % at 10 m/s)
kiss_follows_facing      kiss_point_drift      yes  kiss earlier by o + c (theta_lag - 80 C) at
                                                    the bearing, theta_lag the facing
                                                    temperature through a 5 s lag; o = 0.04 mm,
                                                    c = 6e-4 mm/K (half the nominal cushion
                                                    expansion, 1.2e-3 mm/K at the bearing)
cushion_progressivity    cushion_stiffness     yes  cushion curve shape a(theta_cs) = a0 (1 +
                                                    k (theta_cs - 80)/100) (F_max kept: a hot
                                                    cushion carries less at part travel);
                                                    k = 0.18
halfshaft_joint_friction driveline_compliance  yes  the half-shaft pair as one shaft at the
                                                    wheels, locked-1st mode 2.5 Hz / sqrt(size),
                                                    viscous zeta 0.05 (0.05/sqrt(size) <= 1)
                                                    plus CV-joint friction 0.06 x |spring
                                                    torque| (a load-proportional loss, not
                                                    viscous)
clutch_damper_two_stage  driveline_compliance  yes  (second, weak) a clutch-disc damper
                                                    between facings and primary shaft (the
                                                    speed sensor): k1 = 40 N m/rad to a knee of
                                                    3 deg, then k2 = 400 N m/rad (locked-1st
                                                    mode 7.8 Hz); Coulomb hysteresis 0.5 / 4
                                                    N m + viscous at zeta 0.1 (0.1/sqrt(size)
                                                    below 1); stiffnesses / size, knee x size
actuator_rate_hysteresis actuator_dynamics     yes  actuator speed limited to 20 mm/s / size,
                                                    plus Dahl-type linkage hysteresis of
                                                    +-0.12 mm (0.1 mm memory) downstream of the
                                                    position sensor
engine_torque_lag_gain   engine_torque_error   yes  crank torque a first-order lag of
                                                    g x ECU torque, tau = 0.1 s, g = 0.97
payload_roofbox          road_load_error       yes  110 kg unlogged payload, rolling resistance
                                                    +0.0025 (soft tyres), roof box +0.3 m^2
                                                    drag area
tooth_count              sensor_error          yes  engine speed computed for 58 instead of 60
                                                    tooth positions: read x 60/58 (+3.45 %)
gearbox_backlash         out_of_library        no   3 deg total lash at the wheels in a stiff
                                                    16 Hz, zeta 0.2 drive shaft (lash x size)
torque_ripple            out_of_library        no   facing runout: clutch torque x (1 + a sin(
                                                    theta_c + phi)), a = 0.2, phi per recording
fullload_droop           out_of_library        no   above 280 rad/s at > 60 % pedal the engine
                                                    loses 0.2 x full-load torque per 100 rad/s
gap_drag                 out_of_library        no   open-clutch drag c slip exp(-gap/0.3 mm),
                                                    c = 0.03 N m s/rad
=======================  ====================  ===  ==========================================
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from clutch_gym.params import ClutchParams

from . import truth as T

FAMILIES = ("friction_fade", "friction_slip_slope", "kiss_point_drift", "cushion_stiffness",
            "driveline_compliance", "actuator_dynamics", "engine_torque_error",
            "road_load_error", "sensor_error")


@dataclass(frozen=True)
class EffectSpec:
    """A concealed effect: identity, family, size range, size -> physical parameters."""

    name: str
    family: str
    in_library: bool
    size_range: tuple[float, float]
    parameters: Callable[[float], dict]
    form: str


_P = ClutchParams()
_R1 = _P.gear_ratio(1)
_J_GB1 = (_P.driveline.engine_inertia_kg_m2 + _P.driveline.flywheel_inertia_kg_m2
          + _P.driveline.clutch_inertia_kg_m2 + _P.driveline.primary_shaft_inertia_kg_m2) \
    * _R1 ** 2
_J_W = (_P.driveline.secondary_inertia_kg_m2 + _P.vehicle.wheel_inertia_kg_m2
        + _P.vehicle.mass_kg * _P.vehicle.wheel_radius_m ** 2)
_J_RED1 = _J_GB1 * _J_W / (_J_GB1 + _J_W)


def _p_fade(s):
    return {"depth": 0.28 * s, "midpoint_C": 240.0, "width_K": 18.0}


def _p_slope(s):
    return {"log_gain": -0.04 * s, "speed_scale_m_s": 0.3}


def _p_kiss(s):
    return {"offset_mm": 0.04 * s, "slope_mm_per_K": 6e-4 * s, "lag_s": 5.0}


def _p_cushion(s):
    return {"progressivity_change_per_100K": 0.18 * s}


#: engine + disc against the gearbox side in 1st (the damper's locked mode)
_J_DAMPER1 = ((_P.driveline.engine_inertia_kg_m2 + _P.driveline.flywheel_inertia_kg_m2
               + _P.driveline.clutch_inertia_kg_m2)
              * (_P.driveline.primary_shaft_inertia_kg_m2 + _J_W / _R1 ** 2)
              / (_P.driveline.engine_inertia_kg_m2 + _P.driveline.flywheel_inertia_kg_m2
                 + _P.driveline.clutch_inertia_kg_m2 + _P.driveline.primary_shaft_inertia_kg_m2
                 + _J_W / _R1 ** 2))


def _p_damper(s):
    s = max(s, 1e-6)
    k2 = 400.0 / s
    return {"k1_Nm_rad": 40.0 / s, "k2_Nm_rad": k2,
            "knee_rad": math.radians(3.0) * s, "hysteresis1_Nm": 0.5, "hysteresis2_Nm": 4.0,
            # the friction pack damps the small twist of a stiff damper relatively more:
            # zeta = 0.1 / sqrt(size), at most 1, so size -> 0 tends to the rigid driveline
            "damping_Nms_rad": 2.0 * min(0.1 / math.sqrt(s), 1.0) * math.sqrt(k2 * _J_DAMPER1)}


def _p_halfshaft(s):
    s = max(s, 1e-6)
    w = 2.0 * math.pi * 2.5 / math.sqrt(s)
    k = w * w * _J_RED1
    return {"k_Nm_rad": k, "locked_1st_mode_Hz": 2.5 / math.sqrt(s),
            "damping_Nms_rad": 2.0 * min(0.05 / math.sqrt(s), 1.0) * math.sqrt(k * _J_RED1),
            "joint_friction": 0.06}


def _p_actuator(s):
    return {"rate_limit_mm_s": 20.0 / max(s, 1e-6), "hysteresis_mm": 0.12 * s,
            "memory_mm": 0.1}


def _p_engine(s):
    return {"lag_s": 0.1 * s, "gain": 1.0 - 0.03 * s}


def _p_payload(s):
    return {"payload_kg": 110.0 * s, "rolling_increase": 0.0025 * s,
            "extra_drag_area_m2": 0.3 * s}


def _p_tooth(s):
    return {"engine_speed_gain_error": (60.0 / 58.0 - 1.0) * s}


def _p_backlash(s):
    w = 2.0 * math.pi * 16.0
    k = w * w * _J_RED1
    return {"lash_total_deg_at_wheels": 3.0 * s, "shaft_k_Nm_rad": k,
            "shaft_c_Nms_rad": 2.0 * 0.2 * math.sqrt(k * _J_RED1)}


def _p_ripple(s):
    return {"amplitude": 0.2 * s}


def _p_droop(s):
    return {"loss_per_100_rad_s": 0.2 * s, "onset_rad_s": 280.0}


def _p_gap(s):
    return {"drag_Nms_rad": 0.03 * s, "gap_scale_mm": 0.3}


_SPECS = (
    ("fade_logistic", "friction_fade", True, _p_fade, "logistic mu drop in theta_cm"),
    ("mu_log_sliding", "friction_slip_slope", True, _p_slope, "mu x (1 + g ln(1 + v/v0))"),
    ("kiss_follows_facing", "kiss_point_drift", True, _p_kiss,
     "offset + slope on the lagged facing temperature"),
    ("cushion_progressivity", "cushion_stiffness", True, _p_cushion,
     "cushion curve progressivity grows with theta_cs"),
    ("halfshaft_joint_friction", "driveline_compliance", True, _p_halfshaft,
     "half-shafts with torque-proportional joint friction"),
    ("clutch_damper_two_stage", "driveline_compliance", True, _p_damper,
     "two-stage clutch damper with Coulomb hysteresis"),
    ("actuator_rate_hysteresis", "actuator_dynamics", True, _p_actuator,
     "rate limit + Dahl linkage hysteresis"),
    ("engine_torque_lag_gain", "engine_torque_error", True, _p_engine,
     "first-order torque lag + gain"),
    ("payload_roofbox", "road_load_error", True, _p_payload,
     "unlogged payload, soft tyres and a roof box"),
    ("tooth_count", "sensor_error", True, _p_tooth, "engine speed x 60/58 (wrong tooth count)"),
    ("gearbox_backlash", "out_of_library", False, _p_backlash, "lash in a stiff shaft"),
    ("torque_ripple", "out_of_library", False, _p_ripple, "order-1 clutch torque ripple"),
    ("fullload_droop", "out_of_library", False, _p_droop, "full-load torque droop"),
    ("gap_drag", "out_of_library", False, _p_gap, "open-clutch viscous drag"),
)

EFFECTS: dict[str, EffectSpec] = {
    n: EffectSpec(n, f, lib, (0.0, 1.0), fn, form) for n, f, lib, fn, form in _SPECS}
IN_LIBRARY: tuple[str, ...] = tuple(n for n, e in EFFECTS.items() if e.in_library)
OUT_OF_LIBRARY: tuple[str, ...] = tuple(n for n, e in EFFECTS.items() if not e.in_library)


def apply(ev: np.ndarray, name: str, prm: dict, ripple_phase: float = 0.0) -> None:
    """Write effect ``name`` with parameters ``prm`` into the effect vector ``ev``."""
    if name == "fade_logistic":
        ev[T.E_FADE_DEPTH] = prm["depth"]
        ev[T.E_FADE_MID] = prm["midpoint_C"]
        ev[T.E_FADE_WIDTH] = prm["width_K"]
    elif name == "mu_log_sliding":
        ev[T.E_SLOPE_G] = prm["log_gain"]
        ev[T.E_SLOPE_V0] = prm["speed_scale_m_s"]
    elif name == "kiss_follows_facing":
        ev[T.E_KISS_OFF] = prm["offset_mm"]
        ev[T.E_KISS_COEF] = prm["slope_mm_per_K"]
        ev[T.E_KISS_TAU] = prm["lag_s"]
    elif name == "cushion_progressivity":
        ev[T.E_CUSH_KAPPA] = prm["progressivity_change_per_100K"]
    elif name == "halfshaft_joint_friction":
        ev[T.E_SHAFT_K] = prm["k_Nm_rad"]
        ev[T.E_SHAFT_C] = prm["damping_Nms_rad"]
        ev[T.E_SHAFT_MU] = prm["joint_friction"]
    elif name == "clutch_damper_two_stage":
        ev[T.E_DAMP_K1] = prm["k1_Nm_rad"]
        ev[T.E_DAMP_K2] = prm["k2_Nm_rad"]
        ev[T.E_DAMP_KNEE] = prm["knee_rad"]
        ev[T.E_DAMP_H1] = prm["hysteresis1_Nm"]
        ev[T.E_DAMP_H2] = prm["hysteresis2_Nm"]
        ev[T.E_DAMP_C] = prm["damping_Nms_rad"]
    elif name == "actuator_rate_hysteresis":
        ev[T.E_ACT_RATE] = prm["rate_limit_mm_s"]
        ev[T.E_ACT_HYST] = prm["hysteresis_mm"]
        ev[T.E_ACT_XS] = prm["memory_mm"]
    elif name == "engine_torque_lag_gain":
        ev[T.E_ENG_TAU] = prm["lag_s"]
        ev[T.E_ENG_GAIN] = prm["gain"]
    elif name == "payload_roofbox":
        ev[T.E_TRL_MASS] = prm["payload_kg"]
        ev[T.E_TRL_ROLL] = prm["rolling_increase"]
        ev[T.E_TRL_DCDA] = prm["extra_drag_area_m2"]
    elif name == "tooth_count":
        ev[T.E_SENS_E] = prm["engine_speed_gain_error"]
    elif name == "gearbox_backlash":
        ev[T.E_LASH] = 0.5 * math.radians(prm["lash_total_deg_at_wheels"])
        if ev[T.E_SHAFT_K] == 0.0:  # with the half-shaft effect the lash sits in that shaft
            ev[T.E_SHAFT_K] = prm["shaft_k_Nm_rad"]
            ev[T.E_SHAFT_C] = prm["shaft_c_Nms_rad"]
    elif name == "torque_ripple":
        ev[T.E_RIP_A] = prm["amplitude"]
        ev[T.E_RIP_PHASE] = ripple_phase
    elif name == "fullload_droop":
        ev[T.E_DROOP_D] = prm["loss_per_100_rad_s"]
        ev[T.E_DROOP_W0] = prm["onset_rad_s"]
    elif name == "gap_drag":
        ev[T.E_GAP_C] = prm["drag_Nms_rad"]
        ev[T.E_GAP_G0] = prm["gap_scale_mm"]
    else:
        raise KeyError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}")


def effect_vector(effects, ecu_gain: float = 1.0, ripple_phase: float = 0.0) -> np.ndarray:
    """The effect vector of a list of (name, size, params) with the campaign's ECU gain."""
    ev = T.null_effects()
    ev[T.E_ECU_GAIN] = ecu_gain
    # the half-shaft before the backlash (which then puts its lash into that shaft)
    for name, size, prm in sorted(effects, key=lambda e: e[0] != "halfshaft_joint_friction"):
        if size != 0.0:
            apply(ev, name, prm, ripple_phase)
    return ev


def resolve(effects) -> list[tuple[str, float, dict]]:
    """(name, size, params) from names, (name, size) pairs or 'name=size' strings."""
    out = []
    seen = set()
    for e in effects:
        if isinstance(e, str):
            name, _, size = e.partition("=")
            size = float(size) if size else 0.6
        else:
            name, size = e
        if name not in EFFECTS:
            raise KeyError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}")
        lo, hi = EFFECTS[name].size_range
        size = float(size)
        if not lo <= size <= hi:
            raise ValueError(f"effect {name}: size {size} outside [{lo}, {hi}]")
        if name in seen:
            raise ValueError(f"effect {name} given twice")
        seen.add(name)
        out.append((name, size, EFFECTS[name].parameters(size)))
    return out
