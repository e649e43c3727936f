"""Nominal component laws, re-implemented in vectorised numpy from ``ClutchParams()``.

Only the *values* come from clutch_gym.params; every formula here is written from the
parameter docstrings / component modules (friction map, cushion curve, eq. 1-4, engine
envelope, road load).  Effects (gen.effects) enter through the ``E`` dict of per-vehicle
arrays; with the defaults every hook is the identity.
"""
from __future__ import annotations

import numpy as np
from clutch_gym.params import ClutchParams


class Nominal:
    """Plain floats of the nominal vehicle (SI, mm, C)."""

    def __init__(self, p: ClutchParams | None = None):
        p = p or ClutchParams()
        v, d, e, g, f, c, th, a = (p.vehicle, p.driveline, p.engine, p.geometry, p.friction,
                                   p.cushion, p.thermal, p.actuator)
        self.p = p
        # vehicle / road
        self.m, self.Rw, self.Jwheels = v.mass_kg, v.wheel_radius_m, v.wheel_inertia_kg_m2
        self.crr, self.CdA, self.rho, self.g = (v.rolling_resistance, v.drag_area_m2,
                                                v.air_density_kg_m3, v.gravity_m_s2)
        # driveline
        self.Je = d.engine_inertia_kg_m2 + d.flywheel_inertia_kg_m2
        self.Jca = d.clutch_inertia_kg_m2 + d.primary_shaft_inertia_kg_m2
        self.Ja2 = d.secondary_inertia_kg_m2
        self.r = (p.gear_ratio(1), p.gear_ratio(2))
        self.be, self.bg = d.engine_damping_Nms_rad, d.gearbox_damping_Nms_rad
        self.Tsync, self.Trelease = d.synchronizer_torque_Nm, d.gear_release_torque_Nm
        self.t_neutral, self.t_sync_rise, self.t_engage = (d.neutral_time_s, d.sync_torque_rise_s,
                                                           d.sync_engage_time_s)
        # engine
        self.Tmin, self.Tmax = e.torque_min_Nm, e.torque_max_Nm
        self.fl_w = np.array(e.full_load_speed_rad_s)
        self.fl_T = np.array(e.full_load_torque_Nm)
        self.mot0, self.mot1 = e.motoring_torque_Nm, e.motoring_torque_slope_Nms_rad
        self.w_idle = e.idle_speed_rad_s
        # clutch
        self.n, self.Rm, self.area = g.friction_surfaces, g.mean_radius_m, g.face_area_m2
        self.Tfc_max = g.max_torque_Nm
        self.mu0 = f.nominal
        self.mu_ref, self.p_ref, self.mu_p = f.asymptote_ref, f.pressure_ref_MPa, f.pressure_slope_per_MPa
        self.mu_lo, self.mu_hi = f.asymptote_min, f.asymptote_max
        self.k_static, self.vc, self.slip_grad = f.static_ratio, f.sliding_speed_scale_m_s, f.slip_gradient_s_per_m
        self.fade_T = np.array(f.fade_temperature_C)
        self.fade_f = np.array(f.fade_factor)
        self.mu_scale = f.scale
        # cushion
        self.lever, self.clr0, self.travel = c.lever_ratio, c.clearance_ref_mm, c.travel_mm
        self.prog, self.Fmax, self.th_ref = c.progressivity, c.max_force_N, c.reference_temperature_C
        self.expansion, self.soft_k, self.soft_on = (c.expansion_mm_per_K, c.softening_per_K,
                                                    c.softening_onset_C)
        self.prog_k = c.progressivity_per_K
        # thermal
        self.U, self.H, self.Ccs = (th.conductance_facing_cushion_W_K,
                                    th.conductance_cushion_air_W_K, th.cushion_heat_capacity_J_K)
        self.Cf, self.hf, self.share = (th.facing_heat_capacity_J_K, th.facing_cooling_W_K,
                                        th.facing_heat_share)
        # actuator
        self.tau_act, self.x_min, self.x_max = a.time_constant_s, a.stroke_min_mm, a.stroke_max_mm

    # ---- friction ------------------------------------------------------------------
    def fade(self, theta_cm, E):
        f = np.interp(theta_cm, self.fade_T, self.fade_f)
        # friction_fade effects: logistic extra loss, and a smooth "knee" droop
        f = f * (1.0 - E["fade_A"] / (1.0 + np.exp(-(theta_cm - E["fade_T0"]) / E["fade_w"])))
        knee = 10.0 * np.logaddexp(0.0, (theta_cm - E["knee_T"]) / 10.0)   # smooth max(., 0)
        f = f * (1.0 - E["knee_k"] * knee)
        return np.maximum(f, 0.03)

    def mu(self, v_s, p_MPa, fade, E, a_s=0.0):
        """Friction coefficient at sliding speed v_s [m/s], pressure [MPa], fade factor."""
        v = np.abs(v_s)
        asym = np.clip(self.mu_ref + self.mu_p * (p_MPa - self.p_ref), self.mu_lo, self.mu_hi)
        rise = 1.0 - (1.0 - self.k_static) * np.exp(-v / self.vc)
        rise = rise * (1.0 + self.slip_grad * v)
        # friction_slip_slope effects: saturating negative slope, square-root positive slope
        rise = rise * (1.0 - E["sneg_s"] * (1.0 - np.exp(-v / E["sneg_v0"])))
        rise = rise * (1.0 + E["ssqrt_g"] * np.sqrt(v))
        # out-of-library: sliding-acceleration dependence (Senatore et al. 2011)
        rise = rise * (1.0 - E["sacc_k"] * np.tanh(a_s / E["sacc_a0"]))
        # out-of-library: friction peaking at v1 and falling by k per m/s on either side
        # (smooth |v - v1|); the negative dmu/dv above v1 self-excites a compliant driveline
        x = v - E["fgj_v1"]
        tent = np.abs(x) + 2.0 * E["fgj_w"] * np.log1p(np.exp(-np.abs(x) / E["fgj_w"]))
        rise = rise * np.maximum(1.0 - E["fgj_k"] * tent, 0.3)
        return self.mu_scale * fade * asym * rise

    # ---- cushion spring ------------------------------------------------------------
    def clearance(self, theta_cs, E):
        clr = self.clr0 - self.expansion * (theta_cs - self.th_ref)
        # kiss_point_drift effects (given at the throwout bearing, mm; + = later kiss)
        clr = clr + E["kiss_off"] / self.lever
        hot = np.maximum(theta_cs - E["kiss_T1"], 0.0) / 100.0
        clr = clr - E["kiss_beta"] * hot ** 1.5 / self.lever
        return clr

    def clamp_force(self, x_mm, theta_cs, E):
        delta = x_mm / self.lever - self.clearance(theta_cs, E)
        d = np.clip(delta, 0.0, self.travel)
        a = self.prog * np.maximum(1.0 + self.prog_k * (theta_cs - self.th_ref), 0.05)
        g = np.expm1(a * d / self.travel) / np.expm1(a)
        # cushion_stiffness effects: blend toward a linear curve; hot-spring softening
        g = (1.0 - E["cush_lin"]) * g + E["cush_lin"] * d / self.travel
        soft = 1.0 - self.soft_k * np.maximum(theta_cs - self.soft_on, 0.0)
        soft = soft * (1.0 - E["cush_soft"] * (np.maximum(theta_cs - E["cush_T1"], 0.0) / 100.0) ** 2)
        return self.Fmax * g * np.maximum(soft, 0.3)

    def capacity(self, x_mm, theta_cs, fade, slip, E, a_s=0.0):
        F = self.clamp_force(x_mm, theta_cs, E)
        p = F / self.area * 1e-6
        return self.n * self.mu(self.Rm * slip, p, fade, E, a_s) * self.Rm * F

    # ---- TCU's nominal inversion (mu_0, cushion at the reference temperature) -------
    def tcu_position(self, T_Nm):
        """Throwout position [mm] the TCU commands for clutch torque T (paper sec. VIII)."""
        F = np.maximum(T_Nm, 0.0) / (self.n * self.mu0 * self.Rm)
        f = np.clip(F / self.Fmax, 0.0, 1.0)
        delta = self.travel / self.prog * np.log1p(f * np.expm1(self.prog))
        return (self.clr0 + delta) * self.lever

    def tcu_torque(self, x_mm):
        d = np.clip(x_mm / self.lever - self.clr0, 0.0, self.travel)
        F = self.Fmax * np.expm1(self.prog * d / self.travel) / np.expm1(self.prog)
        return self.n * self.mu0 * self.Rm * F

    # ---- engine ----------------------------------------------------------------------
    def full_load(self, w):
        return np.interp(w, self.fl_w, self.fl_T)

    def motoring(self, w):
        return np.maximum(-(self.mot0 * np.tanh(w) + self.mot1 * w), self.Tmin)

    # ---- road load at the wheels -----------------------------------------------------
    def road_load(self, w_wheel, mass, grade, E):
        v = self.Rw * w_wheel
        W = mass * self.g
        crr = self.crr + E["rr_extra"] * (1.0 + (v / E["rr_v"]) ** 2)
        rolling = crr * W * np.cos(grade) * np.tanh(v / 0.05)
        aero = 0.5 * self.rho * self.CdA * v * np.abs(v)
        return self.Rw * (rolling + aero + W * np.sin(grade))

    # ---- thermal ---------------------------------------------------------------------
    def cushion_steady(self, theta_cm, theta_a):
        return (self.U * theta_cm + self.H * theta_a) / (self.U + self.H)
