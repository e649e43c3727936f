"""Concealed effects: per-vehicle parameter hooks, their defaults and the effect catalogue.

Every hook of the plant reads ``E[key]`` (an array over vehicles); the defaults make every
hook the identity (nominal = ClutchParams()).  An effect is a function of one ``size``.
"""
from __future__ import annotations

import numpy as np

DEFAULTS = {
    # friction_fade
    "fade_A": 0.0, "fade_T0": 190.0, "fade_w": 22.0, "knee_k": 0.0, "knee_T": 130.0,
    # friction_slip_slope (+ out-of-library sliding-acceleration term)
    "sneg_s": 0.0, "sneg_v0": 2.5, "ssqrt_g": 0.0, "sacc_k": 0.0, "sacc_a0": 3.0,
    # kiss_point_drift
    "kiss_off": 0.0, "kiss_beta": 0.0, "kiss_T1": 100.0,
    # cushion_stiffness
    "cush_lin": 0.0, "cush_soft": 0.0, "cush_T1": 60.0,
    # driveline: compliant shaft at the wheels (two-stage spring with optional lash)
    "shaft_on": 0.0, "shaft_k1": 14000.0, "shaft_k2": 14000.0, "shaft_phi1": 10.0,
    "shaft_c": 80.0, "lash": 0.0,
    # actuator
    "act_delay": 0.0, "act_tau": None, "act_rate": 1e9, "act_play": 0.0,
    # engine (true torque vs ECU estimate)
    "eng_delay": 0.0, "eng_loss": 0.0,
    # road load
    "payload": 0.0, "rr_extra": 0.0, "rr_v": 1e9,
    # sensors
    "gain_e": 1.0, "gain_c": 1.0,
    # out of library
    "judder_a": 0.0, "judder_order": 1.0, "drag_T": 0.0, "drag_w": 20.0,
    "dmf_on": 0.0, "dmf_k": 400.0, "dmf_c": 1.5, "dmf_share": 0.4, "je_scale": 1.0,
    "sync_scale": 1.0, "sync_rise_extra": 0.0,
    # out of library: friction peaking at v1 and falling above it (negative dmu/dv) -> judder
    "fgj_k": 0.0, "fgj_v1": 5.5, "fgj_w": 0.5,
}


def default_value(key, nom):
    v = DEFAULTS[key]
    if v is None and key == "act_tau":
        return nom.tau_act
    return v


class Effect:
    def __init__(self, name, family, in_library, form, size_name, build, size_unit=""):
        self.name, self.family, self.in_library, self.form = name, family, in_library, form
        self.size_name, self.size_unit, self._build = size_name, size_unit, build

    def params(self, size: float) -> dict:
        return {k: float(v) for k, v in self._build(size).items()}


def _E(name, family, lib, form, size_name, build, unit=""):
    return Effect(name, family, lib, form, size_name, build, unit)


CATALOGUE = {e.name: e for e in [
    # ---------------- friction_fade ----------------
    _E("fade_logistic", "friction_fade", True,
       "mu *= 1 - A / (1 + exp(-(theta_cm - 190 C) / 22 K)) (extra, logistic loss of friction "
       "centred at 190 C, on top of the nominal fade table)", "A",
       lambda s: {"fade_A": s, "fade_T0": 190.0, "fade_w": 22.0}, "-"),
    _E("fade_knee", "friction_fade", True,
       "mu *= 1 - k * softplus10(theta_cm - 130 C) (a gradual droop from ~130 C, "
       "softplus10(u) = 10 ln(1 + e^(u/10)))", "k",
       lambda s: {"knee_k": s, "knee_T": 130.0}, "1/K"),
    # ---------------- friction_slip_slope ----------------
    _E("slip_negative_saturating", "friction_slip_slope", True,
       "mu *= 1 - s (1 - exp(-v_s / 2.5 m/s)) (mu falls with sliding speed and saturates)", "s",
       lambda s: {"sneg_s": s, "sneg_v0": 2.5}, "-"),
    _E("slip_sqrt_rise", "friction_slip_slope", True,
       "mu *= 1 + g sqrt(v_s [m/s]) (mu keeps rising with sliding speed, square-root law)", "g",
       lambda s: {"ssqrt_g": s}, "(m/s)^-0.5"),
    # ---------------- kiss_point_drift ----------------
    _E("kiss_offset_wear", "kiss_point_drift", True,
       "kiss point later by a constant offset d at the throwout bearing (facing wear / "
       "adjuster), clearance += d / lever_ratio", "d",
       lambda s: {"kiss_off": s}, "mm"),
    _E("kiss_thermal_power15", "kiss_point_drift", True,
       "kiss point earlier by beta * (max(theta_cs - 100 C, 0) / 100 K)^1.5 mm at the "
       "throwout bearing (expansion accelerating with cushion temperature, on top of the "
       "nominal linear expansion)", "beta",
       lambda s: {"kiss_beta": s, "kiss_T1": 100.0}, "mm"),
    # ---------------- cushion_stiffness ----------------
    _E("cushion_hot_soft_quadratic", "cushion_stiffness", True,
       "F *= 1 - c (max(theta_cs - 60 C, 0) / 100 K)^2 (hot cushion softer, quadratic)", "c",
       lambda s: {"cush_soft": s, "cush_T1": 60.0}, "-"),
    _E("cushion_linear_blend", "cushion_stiffness", True,
       "load curve g(d) = (1 - w) (e^{a d/dmax} - 1)/(e^a - 1) + w d/dmax (less progressive, "
       "stiffer near the kiss point; same F_max at full travel), temperature independent", "w",
       lambda s: {"cush_lin": s}, "-"),
    # ---------------- driveline_compliance ----------------
    _E("shaft_linear", "driveline_compliance", True,
       "linear Kelvin-Voigt half-shaft at the wheels, stiffness k, damping 60 N m s/rad "
       "(nominal rigid)", "k",
       lambda s: {"shaft_on": 1.0, "shaft_k1": s, "shaft_k2": s, "shaft_c": 60.0}, "N m/rad"),
    _E("shaft_two_stage", "driveline_compliance", True,
       "two-stage shaft at the wheels: soft k1 within +-0.02 rad, 30000 N m/rad beyond, "
       "damping 100 N m s/rad", "k1",
       lambda s: {"shaft_on": 1.0, "shaft_k1": s, "shaft_k2": 30000.0, "shaft_phi1": 0.02,
                  "shaft_c": 100.0}, "N m/rad"),
    # ---------------- actuator_dynamics ----------------
    _E("actuator_deadtime_lag", "actuator_dynamics", True,
       "dead time d before the lag and a slower lag tau = 0.1 s + 1.5 d", "d",
       lambda s: {"act_delay": s, "act_tau": 0.1 + 1.5 * s}, "s"),
    _E("actuator_play_rate", "actuator_dynamics", True,
       "play (hysteresis) of total width P in the release linkage plus a 50 mm/s rate limit "
       "on the lag output", "P",
       lambda s: {"act_play": s, "act_rate": 50.0}, "mm"),
    # ---------------- engine_torque_error ----------------
    _E("engine_torque_delay", "engine_torque_error", True,
       "true crank torque = ECU estimate delayed by d (the estimate leads the combustion)", "d",
       lambda s: {"eng_delay": s}, "s"),
    _E("engine_speed_loss", "engine_torque_error", True,
       "true torque = gain*logged - c (0.3 + 0.7 (omega_e / 300)^2) (unmodelled friction / "
       "pumping loss growing with engine speed)", "c",
       lambda s: {"eng_loss": s}, "N m"),
    # ---------------- road_load_error ----------------
    _E("payload_mass", "road_load_error", True,
       "campaign-wide payload of M kg on top of every run's mass (inertia and rolling/grade "
       "loads)", "M",
       lambda s: {"payload": s}, "kg"),
    _E("rolling_speed_dependent", "road_load_error", True,
       "extra rolling resistance c_rr += dc (1 + (v / 12 m/s)^2) (soft surface, speed "
       "dependent)", "dc",
       lambda s: {"rr_extra": s, "rr_v": 12.0}, "-"),
    # ---------------- sensor_error ----------------
    _E("clutch_speed_gain", "sensor_error", True,
       "logged omega_c = (1 + eps) omega_c (speed-sensor gain error; TCU's own signal is "
       "correct)", "eps",
       lambda s: {"gain_c": 1.0 + s}, "-"),
    _E("engine_speed_gain", "sensor_error", True,
       "logged omega_e = (1 + eps) omega_e (crank-sensor gain error)", "eps",
       lambda s: {"gain_e": 1.0 + s}, "-"),
    # ---------------- out of library ----------------
    _E("gearbox_backlash", "gearbox_backlash", False,
       "total lash L (rad at the wheels) in the gear mesh, closed by a stiff contact "
       "(60000 N m/rad, 150 N m s/rad); clunk at torque reversals and gear-in", "L",
       lambda s: {"shaft_on": 1.0, "shaft_k1": 60000.0, "shaft_k2": 60000.0,
                  "shaft_c": 150.0, "lash": s}, "rad"),
    _E("geometric_judder", "clutch_judder", False,
       "clamp load modulated by pressure-plate runout: T_fc *= 1 + a sin(psi), psi = "
       "integral of slip speed (once per relative revolution, only while slipping)", "a",
       lambda s: {"judder_a": s, "judder_order": 1.0}, "-"),
    _E("open_clutch_drag", "open_clutch_drag", False,
       "residual drag between facings and plates, T = D tanh(slip / 20 rad/s), present at "
       "every position (dominant when open: idle creep, neutral)", "D",
       lambda s: {"drag_T": s, "drag_w": 20.0}, "N m"),
    _E("heavier_flywheel", "engine_inertia", False,
       "engine + flywheel inertia (1 + s) times the nominal J_e + J_f (a heavier flywheel "
       "than the parameter file's)", "s",
       lambda s: {"je_scale": 1.0 + s}, "-"),
    _E("sliding_acceleration_friction", "sliding_acceleration_friction", False,
       "mu *= 1 - k tanh(a_s / 3 m/s^2), a_s = d v_s/dt low-passed at 20 ms (friction "
       "depends on sliding acceleration, Senatore et al. 2011)", "k",
       lambda s: {"sacc_k": s, "sacc_a0": 3.0}, "-"),
    _E("weak_synchroniser", "synchroniser", False,
       "synchroniser cone torque scaled by (1 - s) and building 0.3 s * s slower (worn "
       "cone)", "s",
       lambda s: {"sync_scale": 1.0 - s, "sync_rise_extra": 0.3 * s}, "-"),
    _E("friction_gradient_judder", "clutch_judder", False,
       "friction-induced self-excited judder: mu *= 1 - k |v_s - 5.5 m/s|_smooth (mu peaks at "
       "57 rad/s slip and falls by k per m/s of sliding speed on either side: a negative "
       "dmu/dv above 57 rad/s), with a compliant half-shaft at the wheels (12000 N m/rad, "
       "25 N m s/rad; slip-phase driveline mode 11.4 Hz in 1st, 19.4 Hz in 2nd): while the "
       "launch slips above ~57 rad/s the negative gradient outweighs the damping and the mode "
       "grows at its own frequency; it dies in the TCU-controlled closing and when locked",
       "k",
       lambda s: {"fgj_k": s, "fgj_v1": 5.5, "fgj_w": 0.5, "shaft_on": 1.0,
                  "shaft_k1": 12000.0, "shaft_k2": 12000.0, "shaft_c": 25.0}, "s/m"),
]}


def build_E(nom, N, effects_per_vehicle):
    """Per-vehicle arrays; ``effects_per_vehicle[i]`` is a list of (Effect, size)."""
    E = {k: np.full(N, default_value(k, nom), dtype=float) for k in DEFAULTS}
    for i, effs in enumerate(effects_per_vehicle):
        for eff, size in effs:
            for k, v in eff.params(size).items():
                E[k][i] = v
    E["shaft_on"] = E["shaft_on"] > 0.5
    E["dmf_on"] = E["dmf_on"] > 0.5
    return E
