"""Concealable effects: their specs (family, parameters at a size), and the effect vector the
compiled truth plant reads (0 everywhere, bar a few neutral entries, = the nominal physics).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from clutch_gym import layout as L
from clutch_gym.params import ClutchParams

__all__ = [
    "E_FADE_INV_T", "E_FADE_ONSET", "E_STRIB_G", "E_STRIB_V", "E_KISS_OFF", "E_KISS_QUAD",
    "E_SOFT_K", "E_SHAFT_K", "E_SHAFT_C", "E_SHAFT_COUL", "E_LASH", "E_ACT_DELAY",
    "E_ACT_TAU1", "E_ACT_TAU2", "E_ENG_GAIN", "E_ENG_OFF", "E_ENG_DELAY", "E_WC_GAIN",
    "E_DRAG_D0", "E_DRAG_D1", "E_JUD_A", "E_JUD_F", "E_JUD_PHASE", "E_HILL", "N_E",
    "EffectSpec", "EFFECTS",
]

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

