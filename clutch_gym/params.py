"""Every physical and scenario parameter of the clutch simulator, with unit and source.

Parameters are data: frozen dataclasses grouped by component, loaded from and saved to a
human-editable TOML file, validated with errors that name the field and the bound.

Sources (cited per field as ``source``):

* ``paper``: Pisaturo, Senatore et al., "Influence of the temperature on the dry-clutch
  engagement control in gear-shift manoeuvres" (``shared/paper.txt``), by equation or section.
* ``pp §x``: ``shared/reference/physics_params.md``, the team's sourced parameter set; that
  file gives the original source (Bemporad's Hybrid Toolbox clutch demo, Modelica, ...) or marks
  the value as an assumption with its reasoning.

The compiled plant cannot take dataclasses, so :func:`pack` flattens a :class:`ClutchParams`
into one float64 vector whose layout (``clutch_gym.layout``) is derived from the field order
here: one name, one index, no hand-kept copy.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

ABSOLUTE_ZERO_C = -273.15
#: Longest knot table a curve field may hold (engine full-load curve, friction fade table).
MAX_KNOTS = 12


class ParameterError(ValueError):
    """A parameter value or file is invalid; the message names the field and the bound."""


def _p(default, unit: str, source: str, lo=None, hi=None, lo_open=False, knots=False, doc=""):
    """A dataclass field with unit, source and bounds in its metadata."""
    meta = dict(unit=unit, source=source, lo=lo, hi=hi, lo_open=lo_open, knots=knots, doc=doc)
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------------------
# Components
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleParams:
    """Longitudinal vehicle and road load (paper eq. 6-7; pp §2.1)."""

    mass_kg: float = _p(1300.0, "kg", "pp §2.1 (S~, small/mid car; J_v(1st) matches Bemporad)",
                        lo=0.0, lo_open=True)
    wheel_radius_m: float = _p(0.30, "m", "pp §2.1 (A, 15-16 inch tyre)", lo=0.0, lo_open=True)
    wheel_inertia_kg_m2: float = _p(2.7, "kg m^2", "pp §2.1 (S, four wheels and axles)", lo=0.0)
    rolling_resistance: float = _p(0.013, "-", "pp §2.1 (S~, asphalt 0.01-0.015)", lo=0.0, hi=0.1)
    drag_area_m2: float = _p(0.68, "m^2", "pp §2.1 (S~, C_d 0.31 x A 2.2 m^2)", lo=0.0)
    air_density_kg_m3: float = _p(1.2, "kg/m^3", "pp §2.1 (S, Modelica Vehicle default)", lo=0.0)
    road_grade_rad: float = _p(0.0, "rad", "assumption: flat road; positive is uphill",
                               lo=-0.3, hi=0.3)
    gravity_m_s2: float = _p(9.81, "m/s^2", "standard gravity", lo=0.0, lo_open=True)


@dataclass(frozen=True)
class DrivelineParams:
    """Inertias, ratios and viscous damping of the 2-DOF driveline (paper eq. 5-8; pp §2.1)."""

    engine_inertia_kg_m2: float = _p(0.10, "kg m^2", "pp §2.1 (S, J_e; Bemporad Ie=0.2 lumped)",
                                     lo=0.0, lo_open=True)
    flywheel_inertia_kg_m2: float = _p(0.10, "kg m^2", "pp §2.1 (S, J_f)", lo=0.0)
    clutch_inertia_kg_m2: float = _p(0.01, "kg m^2", "pp §2.1 (A, J_c disc+facings+cushion)",
                                     lo=0.0, lo_open=True)
    primary_shaft_inertia_kg_m2: float = _p(0.005, "kg m^2", "pp §2.1 (A, J_a1)", lo=0.0)
    secondary_inertia_kg_m2: float = _p(0.05, "kg m^2", "pp §2.1 (S~, J_a2, CarSim)", lo=0.0)
    gear_ratios: tuple[float, float] = _p((3.60, 2.10), "-", "pp §2.1 (S~, 1st / 2nd gearbox)",
                                          lo=0.0, lo_open=True)
    final_drive_ratio: float = _p(3.50, "-", "pp §2.1 (A, gives r1 = 12.6, r2 = 7.35)",
                                  lo=0.0, lo_open=True)
    engine_damping_Nms_rad: float = _p(0.005, "N m s/rad", "assumption (issue 10): the ECU's "
                                       "torque is brake torque, engine friction is already "
                                       "out of it; 1.5 N m at 300 rad/s of flywheel windage "
                                       "and accessories left (Bemporad's be = 0.03 gave 9 N m)",
                                       lo=0.0)
    gearbox_damping_Nms_rad: float = _p(0.005, "N m s/rad", "assumption (issue 10): manual-"
                                        "gearbox no-load churning and bearing losses of 1-3 N m "
                                        "at the input shaft at 2000-4000 rpm (Changenet & "
                                        "Velex, ASME J. Mech. Des. 129, 2007); 1.5 N m at 300 "
                                        "rad/s (Bemporad's bv = 0.03 took 3.2 kW at 28 km/h, "
                                        "2.2x the road load)", lo=0.0)
    synchronizer_torque_Nm: float = _p(15.0, "N m",
                                       "assumption: cone torque at the primary shaft that "
                                       "synchronises 350 -> 204 rad/s in ~0.15 s",
                                       lo=0.0, lo_open=True)
    gear_release_torque_Nm: float = _p(5.0, "N m",
                                       "assumption: clutch torque below which the gear "
                                       "actuator can pull the dog clutch out, and clutch "
                                       "capacity below which the clutch counts as open for "
                                       "the synchroniser", lo=0.0)
    neutral_time_s: float = _p(0.03, "s", "assumption: selector travel from gear-out to the "
                               "synchronizer cone touching", lo=0.0)
    # ---- vehicle fidelity only (the paper plant's cone torque is constant from the start) --
    sync_torque_rise_s: float = _p(0.05, "s", "assumption: the shift actuator's fork force, and "
                                   "the cone torque with it, builds over ~50 ms in the "
                                   "blocking phase; vehicle fidelity", lo=0.0)
    sync_engage_time_s: float = _p(0.015, "s", "assumption: after synchronism the sleeve turns "
                                   "the blocker ring and meshes the dog teeth before the gear "
                                   "carries torque (no cone torque meanwhile); vehicle "
                                   "fidelity", lo=0.0)


@dataclass(frozen=True)
class EngineParams:
    """Engine torque envelope and the controller's torque bounds (paper eq. 11, 13; pp §2.2)."""

    torque_min_Nm: float = _p(-50.0, "N m", "paper §VII-A, T_e^min")
    torque_max_Nm: float = _p(250.0, "N m", "paper §VII-A, T_e^max")
    torque_rate_Nm_s: float = _p(10000.0, "N m/s",
                                 "paper §VII-A '100 N m in one step' at Ts = 0.01 s "
                                 "(pp §1 item 1: per-step reading is the default)",
                                 lo=0.0, lo_open=True)
    full_load_speed_rad_s: tuple = _p((0.0, 100.0, 170.0, 330.0, 500.0, 600.0, 650.0), "rad/s",
                                      "pp §2.2 (A), plus fuel cut-off at 650 rad/s", knots=True)
    full_load_torque_Nm: tuple = _p((0.0, 150.0, 250.0, 250.0, 200.0, 150.0, 0.0), "N m",
                                    "pp §2.2 (A)", knots=True)
    motoring_torque_Nm: float = _p(10.0, "N m", "pp §2.2 (A): drag -(10 + 0.06 w_e)", lo=0.0)
    motoring_torque_slope_Nms_rad: float = _p(0.06, "N m s/rad", "pp §2.2 (A)", lo=0.0)
    idle_speed_rad_s: float = _p(100.0, "rad/s", "pp §2.2 (S~, Bemporad we0 = 95)",
                                 lo=0.0, lo_open=True)
    stall_speed_rad_s: float = _p(80.0, "rad/s", "paper eq. 14, no-kill bound w_e^kill", lo=0.0)
    max_speed_rad_s: float = _p(600.0, "rad/s", "paper eq. 14, w_e^max", lo=0.0, lo_open=True)
    delivered_torque_gain: float = _p(1.0, "-", "assumption: the crank torque is the ECU's "
                                      "torque (the env's T_e) times this gain plus the offset; "
                                      "1 = the paper's ideal engine; a diagnosed engine-torque "
                                      "error (clutch_gym.diagnose) lands here",
                                      lo=0.5, hi=1.5)
    delivered_torque_offset_Nm: float = _p(0.0, "N m", "assumption: see delivered_torque_gain",
                                           lo=-50.0, hi=50.0)
    # ---- vehicle fidelity only (``fidelity="vehicle"``; the paper's engine is ideal) ----
    torque_delay_s: float = _p(0.03, "s", "assumption: induction-to-power-stroke transport "
                               "delay, about half an engine cycle at 2000 rpm (a 4-stroke cycle "
                               "is 60 ms there); vehicle fidelity", lo=0.0, hi=0.15)
    torque_lag_rise_s: float = _p(0.10, "s", "assumption: intake-manifold filling, the 50-150 "
                                  "ms of a torque increase (issue 10); vehicle fidelity",
                                  lo=0.0, hi=1.0)
    torque_lag_fall_s: float = _p(0.03, "s", "assumption: a torque decrease by spark retard "
                                  "and fuel cut is faster than the air path; vehicle fidelity",
                                  lo=0.0, hi=1.0)
    idle_governor_gain_Nms_rad: float = _p(1.5, "N m s/rad", "assumption: idle-speed "
                                           "controller, proportional torque per rad/s below "
                                           "idle; vehicle fidelity", lo=0.0)
    idle_governor_integral_Nm_rad: float = _p(8.0, "N m/rad", "assumption: its integral "
                                              "gain, N m per rad of accumulated speed deficit; "
                                              "vehicle fidelity", lo=0.0)
    idle_governor_max_Nm: float = _p(40.0, "N m", "assumption: torque reserve the idle "
                                     "controller may add; vehicle fidelity", lo=0.0)


@dataclass(frozen=True)
class ClutchGeometry:
    """Friction surfaces and radii (paper eq. 4; pp §2.3)."""

    friction_surfaces: float = _p(2.0, "-", "pp §2.3 (S, single plate)", lo=1.0)
    outer_radius_m: float = _p(0.114, "m", "pp §2.3 (S~, 228 mm disc)", lo=0.0, lo_open=True)
    inner_radius_m: float = _p(0.0775, "m", "pp §2.3 (S~, 155 mm)", lo=0.0, lo_open=True)
    max_torque_Nm: float = _p(315.0, "N m", "paper eq. 12, T_fc^max", lo=0.0, lo_open=True)

    @property
    def mean_radius_m(self) -> float:
        """R_m of eq. (4), uniform-wear form (R_o + R_i)/2 (Modelica Clutch; pp §2.3)."""
        return 0.5 * (self.outer_radius_m + self.inner_radius_m)

    @property
    def face_area_m2(self) -> float:
        """Area of one friction face, m^2."""
        return math.pi * (self.outer_radius_m**2 - self.inner_radius_m**2)


@dataclass(frozen=True)
class FrictionMap:
    """mu(v_s, p, theta_cm) of paper §IV (pp §2.3, §5).

    mu = scale * f(theta_cm) * mu_a(p) * (1 - (1 - static_ratio) * exp(-v_s / v_c)),
    mu_a(p) = clip(mu_ref + slope * (p - p_ref), mu_a_min, mu_a_max).
    """

    nominal: float = _p(0.30, "-", "pp §2.3 (S~): mu_0 of the TCU inversion (paper §VIII). "
                        "A stated mismatch, kept as the paper has it: at launch operating "
                        "points (x_to 5.6-7.4 mm, slip 10-150 rad/s) the plant's mu at 80 C is "
                        "8-25 % below it (the map's pressure slope and static ratio), so the "
                        "'cold' reference is itself mismatched; clutch-gym paper's "
                        "sensitivity varies it as friction.scale", lo=0.0, lo_open=True)
    asymptote_ref: float = _p(0.30, "-", "pp §2.3 (A): asymptotic mu at p_ref", lo=0.0,
                              lo_open=True)
    pressure_ref_MPa: float = _p(0.24, "MPa", "paper Fig. 3, lower tribometer pressure", lo=0.0)
    pressure_slope_per_MPa: float = _p(0.25, "1/MPa", "pp §2.3 (A): 'nearly linear' in p")
    asymptote_min: float = _p(0.20, "-", "pp §2.3 (A)", lo=0.0)
    asymptote_max: float = _p(0.45, "-", "pp §2.3 (A)", lo=0.0)
    static_ratio: float = _p(0.85, "-", "pp §2.3 (A): mu(v_s = 0) / mu asymptote", lo=0.0,
                             hi=1.0, lo_open=True)
    sliding_speed_scale_m_s: float = _p(1.5, "m/s", "pp §2.3 (A): v_c of the rise",
                                        lo=0.0, lo_open=True)
    slip_gradient_s_per_m: float = _p(0.0, "s/m",
                                      "assumption: linear mu-sliding-speed gradient beyond the "
                                      "Fig. 3 rise, mu x (1 + g v_s); 0 = the paper's map; "
                                      "negative gradients cause judder (Crowther et al. 2004, "
                                      "mismatch_tool.md §2)", lo=-0.04, hi=0.04)
    fade_temperature_C: tuple = _p((-50.0, 100.0, 250.0, 275.0, 300.0, 325.0, 350.0, 369.0,
                                    600.0), "C",
                                   "pp §2.3 (A) after LuK R-233: flat to 100 C, 0.95 at 250 C, "
                                   "then 0.95 - 6e-5 (theta - 250)^2, floor 0.10", knots=True)
    fade_factor: tuple = _p((1.0, 1.0, 0.95, 0.9125, 0.80, 0.6125, 0.35, 0.10, 0.10), "-",
                            "pp §2.3 (A), same table", knots=True)
    scale: float = _p(1.0, "-", "vehicle-to-vehicle friction spread (1 = nominal)", lo=0.0,
                      lo_open=True)
    breakaway_ratio: float = _p(1.0, "-", "assumption: static over zero-speed kinetic mu "
                                "for the stick test (breakaway; 1 = the paper's map, real "
                                "facings 1.0-1.2)", lo=1.0, hi=2.0)


@dataclass(frozen=True)
class CushionSpring:
    """Cushion-spring load-deflection with thermal kiss-point advance (paper §III; pp §2.4).

    x_pp = x_to / lever_ratio; delta = x_pp - clearance(theta_cs);
    clearance = clearance_ref - expansion * (theta_cs - theta_ref);
    F = F_max (exp(a delta / delta_max) - 1) / (exp(a) - 1) for 0 <= delta <= delta_max,
    times 1 - softening max(theta_cs - softening_onset, 0) for a hot spring; the progressivity
    a = progressivity (1 + progressivity_per_K (theta_cs - theta_ref)) for a hot spring whose
    curve changes shape (F_max at full travel and the kiss point stay).
    """

    lever_ratio: float = _p(4.0, "-", "pp §2.4 (A): diaphragm fingers x_to : x_pp",
                            lo=0.0, lo_open=True)
    clearance_ref_mm: float = _p(1.2, "mm", "pp §2.4 (A): pressure-plate travel to kiss point "
                                 "at theta_ref (x_to,kiss = 4.8 mm)", lo=0.0)
    travel_mm: float = _p(0.8, "mm", "pp §2.4 (A): cushion travel delta_max", lo=0.0,
                          lo_open=True)
    progressivity: float = _p(2.5, "-", "pp §2.4 (A): a of the exponential curve; at most "
                              "50 (exp(a) must stay finite, and beyond a ~ 50 the curve is a "
                              "step at full travel)", lo=0.0, hi=50.0, lo_open=True)
    max_force_N: float = _p(5483.1, "N", "derived as pp §2.3: n mu_0 R_m F_max = 315 N m with "
                            "the uniform-wear R_m = 0.09575 m (pp rounds R_m to 0.096: 5470)",
                            lo=0.0, lo_open=True)
    reference_temperature_C: float = _p(80.0, "C", "paper §IX-A: reference pair (80, 80)")
    expansion_mm_per_K: float = _p(3.0e-4, "mm/K", "pp §2.4 (A): 0.03 mm per 100 K at the "
                                   "pressure plate; a diagnosed kiss-point drift may be of "
                                   "either sign", lo=-3.0e-3, hi=3.0e-3)
    softening_per_K: float = _p(0.0, "1/K", "pp §2.4 optional steel softening 3e-4 (off); "
                                "negative = stiffening", lo=-3.0e-3, hi=3.0e-3)
    softening_onset_C: float = _p(80.0, "C", "pp §2.4: softening counts from the reference "
                                  "temperature; a diagnosed softening may start later")
    progressivity_per_K: float = _p(0.0, "1/K", "relative change of the curve's progressivity a "
                                    "per K of cushion temperature from the reference (a hot "
                                    "cushion's load curve changing shape, not only scale; 0 in "
                                    "the paper; a diagnosed change may be of either sign)",
                                    lo=-0.01, hi=0.01)


@dataclass(frozen=True)
class ThermalParams:
    """Cushion-spring eq. (1)-(3) and the optional facing heat balance (pp §2.3, §2.5, §5)."""

    conductance_facing_cushion_W_K: float = _p(0.1, "W/K", "paper eq. 1, U", lo=0.0)
    conductance_cushion_air_W_K: float = _p(0.04, "W/K", "paper eq. 1, H (> 0: the ambient "
                                            "a fixed temperature pair implies divides by it)",
                                            lo=0.0, lo_open=True)
    cushion_heat_capacity_J_K: float = _p(1.0, "J/K", "paper eq. 1, C", lo=0.0, lo_open=True)
    ambient_C: float = _p(25.0, "C", "pp §2.5 (A): reproduces the (144, 110) pair")
    facing_heat_capacity_J_K: float = _p(190.0, "J/K", "pp §2.3: 2 facings, c_p 542, "
                                         "2000 kg/m^3, 4 mm", lo=0.0, lo_open=True)
    facing_cooling_W_K: float = _p(1.0, "W/K", "assumption: minutes-long cool-down", lo=0.0)
    facing_heat_share: float = _p(0.5, "-", "pp §5: about half the slip power per side",
                                  lo=0.0, hi=1.0)


@dataclass(frozen=True)
class ComplianceParams:
    """Torsional compliance of the driveline, vehicle fidelity only (the paper's is rigid).

    The clutch-disc damper (two-stage springs and their stop, at the disc) and the
    half-shafts (both together, at the wheels) are in series through a massless node (the
    gearbox inertias are lumped to its ends, ``clutch_gym.physics.compliance``).
    Sized for a small/mid car: first shuffle mode about 3.5 Hz in 1st, 5 Hz in 2nd (issue 10:
    2-6 Hz in 1st; Pettersson & Nielsen, IEEE TCST 8(3) 2000, find the drive shaft the
    dominant compliance and a 2-8 Hz first mode).
    """

    damper_stage1_stiffness_Nm_rad: float = _p(20.0, "N m/rad", "assumption: idle stage of "
                                               "a clutch-disc damper (~0.35 N m/deg)", lo=0.0,
                                               lo_open=True)
    damper_stage1_angle_rad: float = _p(0.035, "rad", "assumption: idle-stage travel, +-2 deg",
                                        lo=0.0)
    damper_stage2_stiffness_Nm_rad: float = _p(1150.0, "N m/rad", "assumption: drive stage, "
                                               "~20 N m/deg", lo=0.0, lo_open=True)
    damper_stop_angle_rad: float = _p(0.26, "rad", "assumption: the stop at +-15 deg, reached "
                                      "at ~260 N m, 1.04 x the engine's 250 N m", lo=0.0,
                                      lo_open=True)
    damper_stop_stiffness_Nm_rad: float = _p(20000.0, "N m/rad", "assumption: steel-on-steel "
                                             "stop, 17 x the drive stage", lo=0.0, lo_open=True)
    damper_damping_Nms_rad: float = _p(1.0, "N m s/rad", "assumption: the damper's friction "
                                       "hysteresis as an equivalent viscous term", lo=0.0,
                                       lo_open=True)
    halfshaft_stiffness_Nm_rad: float = _p(14000.0, "N m/rad", "assumption: both half-shafts "
                                           "with tyre torsion, at the wheels; gives the 3.5 Hz "
                                           "first mode in 1st", lo=0.0, lo_open=True)
    halfshaft_damping_Nms_rad: float = _p(80.0, "N m s/rad", "assumption: modal damping ratio "
                                          "~0.07 of the first mode in 1st", lo=0.0,
                                          lo_open=True)


@dataclass(frozen=True)
class ActuatorParams:
    """Throwout-bearing actuator, unit-gain first-order lag (paper §VIII; pp §2.4-2.5)."""

    time_constant_s: float = _p(0.1, "s", "paper §VIII", lo=0.0, lo_open=True)
    stroke_min_mm: float = _p(0.0, "mm", "pp §2.4 (A): fully open")
    stroke_max_mm: float = _p(8.0, "mm", "pp §2.4 (A): fully closed")
    # ---- vehicle fidelity only (the paper's actuator is an ideal first-order lag) ------
    dead_time_s: float = _p(0.01, "s", "assumption: TCU-to-valve/motor transport delay of one "
                            "control period; vehicle fidelity", lo=0.0, hi=0.15)
    play_mm: float = _p(0.05, "mm", "assumption: hysteresis (play) of the release linkage, "
                        "total width; vehicle fidelity", lo=0.0, hi=2.0)
    rate_limit_mm_s: float = _p(80.0, "mm/s", "assumption: the actuator crosses the 8 mm "
                                "stroke in no less than 0.1 s; vehicle fidelity",
                                lo=0.0, lo_open=True)


@dataclass(frozen=True)
class TCUParams:
    """The TCU's torque model: mu_0 and the cushion curve at its calibration temperature."""

    calibration_temperature_C: float = _p(80.0, "C", "paper §VIII: the TCU ignores temperature "
                                          "and uses the cold curve")


@dataclass(frozen=True)
class ScenarioParams:
    """Manoeuvre timing and set-point shapes (paper §IX; pp §4)."""

    control_period_s: float = _p(0.01, "s", "paper §VII, Ts", lo=0.0, lo_open=True)
    substeps: float = _p(4.0, "-", "2.5 ms integration steps; lock-up and gear-in are located "
                         "exactly inside a substep and the clamp load is taken at the "
                         "actuator's mid-substep position: 4 substeps put lock-up within "
                         "~1 ms and friction energy within 0.01 % of 200 substeps "
                         "(tests/test_plant.py)", lo=1.0, hi=1000.0)
    launch_lock_time_s: float = _p(2.70, "s", "pp §4 shape; t_lock CALIBRATED so the paper MPC "
                                   "(baselines/mpc.py) launches in the paper's 2.46 s at (80, 80)"
                                   " (pp §4: the times are set by the references); "
                                   "re-calibrated from 2.6 s for the physically sized drag "
                                   "(issue 10)", lo=0.0, lo_open=True)
    launch_lock_speed_rad_s: float = _p(200.0, "rad/s", "pp §4: w_lock", lo=0.0, lo_open=True)
    upshift_request_s: float = _p(6.0, "s", "paper §IX-A: gear-shift request at 6 s", lo=0.0)
    upshift_duration_s: float = _p(1.16, "s", "pp §4 shape; T_sh CALIBRATED (issue 10, "
                                   "re-calibrated from 1.25 s for the physically sized drag): "
                                   "the paper MPC upshifts in 1.23 s at (80, 80) (paper 1.16 s, "
                                   "inside the +-10 % target) and 4.9 % faster at (275, 213); "
                                   "at T_sh = 1.04 s it takes exactly 1.16 s, but the hot "
                                   "upshift is then 5.2 % faster, outside the paper's "
                                   "'insensitive' (+-5 %)", lo=0.0, lo_open=True)
    upshift_start_speed_rad_s: float = _p(350.0, "rad/s", "pp §4: w_e at 6 s of the launch",
                                          lo=0.0, lo_open=True)
    engagement_slip_rad_s: float = _p(1.0, "rad/s", "paper §VII: engaged when slip < 1 rad/s",
                                      lo=0.0, lo_open=True)
    engaged_hold_s: float = _p(0.5, "s", "assumption: the episode ends this long after the "
                               "final engagement, so post-lock jerk is judged", lo=0.0)


SECTIONS: dict[str, type] = {
    "vehicle": VehicleParams,
    "driveline": DrivelineParams,
    "engine": EngineParams,
    "geometry": ClutchGeometry,
    "friction": FrictionMap,
    "cushion": CushionSpring,
    "thermal": ThermalParams,
    "actuator": ActuatorParams,
    "tcu": TCUParams,
    "scenario": ScenarioParams,
    "compliance": ComplianceParams,
}


@dataclass(frozen=True)
class ClutchParams:
    """The whole parameter set; one frozen dataclass per component."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    driveline: DrivelineParams = field(default_factory=DrivelineParams)
    engine: EngineParams = field(default_factory=EngineParams)
    geometry: ClutchGeometry = field(default_factory=ClutchGeometry)
    friction: FrictionMap = field(default_factory=FrictionMap)
    cushion: CushionSpring = field(default_factory=CushionSpring)
    thermal: ThermalParams = field(default_factory=ThermalParams)
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
    tcu: TCUParams = field(default_factory=TCUParams)
    scenario: ScenarioParams = field(default_factory=ScenarioParams)
    compliance: ComplianceParams = field(default_factory=ComplianceParams)

    def __post_init__(self):
        validate(self)

    def replace(self, **sections: Any) -> ClutchParams:
        """Copy with some fields changed: ``p.replace(vehicle={"mass_kg": 1500})``."""
        changes = {}
        for name, value in sections.items():
            if name not in SECTIONS:
                raise ParameterError(f"unknown parameter section {name!r}; "
                                     f"expected one of {sorted(SECTIONS)}")
            current = getattr(self, name)
            if isinstance(value, dict):
                value = _section_from_dict(name, {**dataclasses.asdict(current), **value})
            changes[name] = value
        return dataclasses.replace(self, **changes)

    # ---- derived quantities used in several places -------------------------------------
    def gear_ratio(self, gear: int) -> float:
        """Total ratio r of eq. (6) for gear 1 or 2, gearbox times final drive."""
        if gear not in (1, 2):
            raise ParameterError(f"gear must be 1 or 2, got {gear!r}")
        return self.driveline.gear_ratios[gear - 1] * self.driveline.final_drive_ratio

    @property
    def kiss_point_mm(self) -> float:
        """Throwout-bearing position of the kiss point at the reference temperature, mm."""
        return self.cushion.clearance_ref_mm * self.cushion.lever_ratio

    # ---- files --------------------------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | os.PathLike) -> ClutchParams:
        """Load a parameter file; missing fields keep their defaults."""
        path = Path(path)
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except FileNotFoundError:
            raise ParameterError(f"parameter file not found: {path}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError(f"{path}: not valid TOML: {exc}") from None
        try:
            return cls.from_dict(data)
        except ParameterError as exc:
            raise ParameterError(f"{path}: {exc}") from None

    @classmethod
    def from_dict(cls, data: dict) -> ClutchParams:
        unknown = set(data) - set(SECTIONS)
        if unknown:
            raise ParameterError(f"unknown parameter section(s) {sorted(unknown)}; "
                                 f"expected {sorted(SECTIONS)}")
        sections = {}
        for name in SECTIONS:
            sec = data.get(name, {})
            if not isinstance(sec, dict):
                raise ParameterError(f"[{name}] must be a table, got {type(sec).__name__}")
            sections[name] = _section_from_dict(name, sec)
        return cls(**sections)

    def to_dict(self) -> dict:
        out = {}
        for name in SECTIONS:
            sec = dataclasses.asdict(getattr(self, name))
            out[name] = {k: list(v) if isinstance(v, tuple) else v for k, v in sec.items()}
        return out

    def to_toml(self, path: str | os.PathLike) -> None:
        """Write the full parameter set atomically: a uniquely named temp file in the same
        folder, renamed into place (removed if anything fails). A directory as ``path``
        raises ``IsADirectoryError``, an unwritable folder ``PermissionError`` (both
        ``OSError``, naming the path)."""
        import tempfile

        import tomli_w

        path = Path(path)
        if path.is_dir():
            raise IsADirectoryError(f"{path} is a directory; give a file name, e.g. "
                                    f"{path / 'params.toml'}")
        text = "# clutch-gym parameter file; units are in the field names or DESIGN.md\n"
        text += tomli_w.dumps(self.to_dict())
        folder = path.parent
        if not folder.is_dir():
            raise FileNotFoundError(f"{path}: {folder} is not an existing folder")
        try:
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
        except PermissionError:
            raise PermissionError(f"{path}: cannot write in folder {folder} (permission "
                                  f"denied)") from None
        umask = os.umask(0)
        os.umask(umask)
        try:
            os.fchmod(fd, 0o666 & ~umask)
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def load_params(params: ClutchParams | dict | str | os.PathLike | None) -> ClutchParams:
    """Accept a parameter object, a dict of sections as :meth:`ClutchParams.to_dict` gives
    (validated like a TOML file: missing fields keep their defaults, errors name the field),
    a TOML path or None (defaults)."""
    if params is None:
        return ClutchParams()
    if isinstance(params, ClutchParams):
        return params
    if isinstance(params, dict):
        try:
            return ClutchParams.from_dict(params)
        except ParameterError as exc:
            raise ParameterError(f"params dict: {exc}") from None
    if isinstance(params, (str, os.PathLike)):
        return ClutchParams.from_toml(params)
    raise ParameterError(f"params must be a ClutchParams, a dict (ClutchParams.to_dict()), "
                         f"a TOML path or None, got {type(params).__name__}")


def _section_from_dict(name: str, values: dict):
    cls = SECTIONS[name]
    known = {f.name: f for f in fields(cls)}
    unknown = set(values) - set(known)
    if unknown:
        raise ParameterError(f"unknown field(s) {sorted(unknown)} in [{name}]; "
                             f"known fields: {sorted(known)}")
    kwargs = {}
    for key, value in values.items():
        f = known[key]
        if isinstance(f.default, tuple):
            if not isinstance(value, (list, tuple)):
                raise ParameterError(f"{name}.{key} must be a list of numbers, got {value!r}")
            value = tuple(_as_float(name, key, v) for v in value)
        else:
            value = _as_float(name, key, value)
        kwargs[key] = value
    return cls(**kwargs)


def _as_float(section: str, key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{section}.{key} must be a number, got {value!r}")
    return float(value)


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------


def _check(cond: bool, msg: str):
    if not cond:
        raise ParameterError(msg)


def validate(p: ClutchParams) -> None:
    """Reject impossible values; the error names ``section.field`` and the bound."""
    for name in SECTIONS:
        sec = getattr(p, name)
        if not isinstance(sec, SECTIONS[name]):
            raise ParameterError(f"{name} must be a {SECTIONS[name].__name__}, "
                                 f"got {type(sec).__name__}")
        for f in fields(sec):
            value = getattr(sec, f.name)
            where = f"{name}.{f.name}"
            values = value if isinstance(value, tuple) else (value,)
            for v in values:
                _check(isinstance(v, (int, float)) and math.isfinite(v),
                       f"{where} must be a finite number, got {value!r}")
                lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
                if lo is not None:
                    if f.metadata.get("lo_open"):
                        _check(v > lo, f"{where} = {v} must be > {lo} {f.metadata['unit']}")
                    else:
                        _check(v >= lo, f"{where} = {v} must be >= {lo} {f.metadata['unit']}")
                if hi is not None:
                    _check(v <= hi, f"{where} = {v} must be <= {hi} {f.metadata['unit']}")
            if f.name.endswith("_C") and not isinstance(value, tuple):
                _check(value > ABSOLUTE_ZERO_C,
                       f"{where} = {value} C is below absolute zero ({ABSOLUTE_ZERO_C} C)")
            if f.metadata.get("knots"):
                _check(2 <= len(value) <= MAX_KNOTS,
                       f"{where} must have 2..{MAX_KNOTS} knots, got {len(value)}")

    d, e, g, fr, c, a = p.driveline, p.engine, p.geometry, p.friction, p.cushion, p.actuator
    _check(len(d.gear_ratios) == 2,
           f"driveline.gear_ratios must hold (1st, 2nd), got {len(d.gear_ratios)} values")
    _check(d.gear_ratios[0] > d.gear_ratios[1],
           f"driveline.gear_ratios: 1st ({d.gear_ratios[0]}) must be > 2nd ({d.gear_ratios[1]})")
    _check(e.torque_min_Nm < e.torque_max_Nm,
           f"engine.torque_min_Nm ({e.torque_min_Nm}) must be < engine.torque_max_Nm "
           f"({e.torque_max_Nm})")
    _check(e.stall_speed_rad_s < e.idle_speed_rad_s < e.max_speed_rad_s,
           f"engine speeds must satisfy stall_speed_rad_s ({e.stall_speed_rad_s}) < "
           f"idle_speed_rad_s ({e.idle_speed_rad_s}) < max_speed_rad_s ({e.max_speed_rad_s})")
    _check(len(e.full_load_speed_rad_s) == len(e.full_load_torque_Nm),
           "engine.full_load_speed_rad_s and engine.full_load_torque_Nm must have equal length")
    _check(all(b > a_ for a_, b in zip(e.full_load_speed_rad_s, e.full_load_speed_rad_s[1:],
                                       strict=False)),
           "engine.full_load_speed_rad_s must be strictly increasing")
    _check(g.inner_radius_m < g.outer_radius_m,
           f"geometry.inner_radius_m ({g.inner_radius_m}) must be < geometry.outer_radius_m "
           f"({g.outer_radius_m})")
    _check(fr.asymptote_min <= fr.asymptote_max,
           "friction.asymptote_min must be <= friction.asymptote_max")
    _check(len(fr.fade_temperature_C) == len(fr.fade_factor),
           "friction.fade_temperature_C and friction.fade_factor must have equal length")
    _check(all(b > a_ for a_, b in zip(fr.fade_temperature_C, fr.fade_temperature_C[1:],
                                       strict=False)),
           "friction.fade_temperature_C must be strictly increasing")
    _check(all(v > ABSOLUTE_ZERO_C for v in fr.fade_temperature_C),
           "friction.fade_temperature_C has a knot below absolute zero")
    _check(all(v >= 0.0 for v in fr.fade_factor), "friction.fade_factor must be >= 0")
    _check(a.stroke_min_mm < a.stroke_max_mm,
           f"actuator.stroke_min_mm ({a.stroke_min_mm}) must be < actuator.stroke_max_mm "
           f"({a.stroke_max_mm})")
    kiss = c.clearance_ref_mm * c.lever_ratio
    closed = (c.clearance_ref_mm + c.travel_mm) * c.lever_ratio
    _check(a.stroke_min_mm <= kiss <= a.stroke_max_mm,
           f"kiss point cushion.clearance_ref_mm * cushion.lever_ratio = {kiss:.3f} mm lies "
           f"outside the stroke [actuator.stroke_min_mm, actuator.stroke_max_mm] = "
           f"[{a.stroke_min_mm}, {a.stroke_max_mm}] mm")
    _check(closed <= a.stroke_max_mm + 1e-9,
           f"fully closed position (cushion.clearance_ref_mm + cushion.travel_mm) * "
           f"cushion.lever_ratio = {closed:.3f} mm exceeds actuator.stroke_max_mm "
           f"= {a.stroke_max_mm} mm")
    capacity = g.friction_surfaces * fr.nominal * g.mean_radius_m * c.max_force_N
    _check(capacity >= g.max_torque_Nm * (1 - 1e-3),
           f"nominal capacity friction_surfaces * friction.nominal * R_m * cushion.max_force_N "
           f"= {capacity:.1f} N m is below geometry.max_torque_Nm = {g.max_torque_Nm} N m: the "
           f"TCU could not realise the torque bound")
    _check_friction_floor(p)
    cp = p.compliance
    _check(cp.damper_stage1_angle_rad < cp.damper_stop_angle_rad,
           f"compliance.damper_stage1_angle_rad ({cp.damper_stage1_angle_rad}) must be < "
           f"compliance.damper_stop_angle_rad ({cp.damper_stop_angle_rad})")
    _check(p.scenario.substeps == int(p.scenario.substeps),
           f"scenario.substeps must be an integer, got {p.scenario.substeps}")


#: Smallest friction coefficient the map may reach anywhere in the operating range (about
#: 2 % of the nominal 0.3): a mu at or below zero would make the friction drive the slip
#: and create energy (issue 11)
MU_FLOOR = 0.005
#: Sliding speeds the plant can reach: mean radius x (engine overspeed limit + 10 %)
_SLIDING_SPEED_MARGIN = 1.1


def _check_friction_floor(p: ClutchParams) -> None:
    """mu >= MU_FLOOR for every sliding speed, pressure and temperature the plant reaches.

    The map is a product of factors (``FrictionMap``), each monotone or bounded, so its
    minimum is the product of their minima: scale x the smallest fade factor x
    asymptote_min x static_ratio (the rise at rest) x the slip gradient's factor at the
    fastest sliding speed (below 1 only for a negative gradient).
    """
    fr = p.friction
    v_max = p.geometry.mean_radius_m * p.engine.max_speed_rad_s * _SLIDING_SPEED_MARGIN
    gradient = min(1.0, 1.0 + fr.slip_gradient_s_per_m * v_max)
    mu_min = (fr.scale * min(fr.fade_factor) * fr.asymptote_min * fr.static_ratio
              * gradient)
    if gradient <= 0.0 or mu_min < MU_FLOOR:
        culprit = ("friction.slip_gradient_s_per_m" if gradient < 0.5 else
                   "friction.fade_factor / friction.asymptote_min / friction.static_ratio / "
                   "friction.scale")
        raise ParameterError(
            f"{culprit}: the friction map falls to mu = {mu_min:.4g} (< {MU_FLOOR}) in the "
            f"operating range (sliding speeds up to {v_max:.1f} m/s, every pressure and "
            f"temperature): scale {fr.scale} x smallest fade factor {min(fr.fade_factor)} x "
            f"asymptote_min {fr.asymptote_min} x static_ratio {fr.static_ratio} x slip-gradient "
            f"factor {gradient:.4g} (1 + {fr.slip_gradient_s_per_m} s/m x {v_max:.1f} m/s); "
            f"a slip gradient must be >= {min_slip_gradient(p):.4g} s/m here")


def min_slip_gradient(p: ClutchParams) -> float:
    """Most negative ``friction.slip_gradient_s_per_m`` that keeps mu >= MU_FLOOR [s/m]."""
    fr = p.friction
    v_max = p.geometry.mean_radius_m * p.engine.max_speed_rad_s * _SLIDING_SPEED_MARGIN
    base = fr.scale * min(fr.fade_factor) * fr.asymptote_min * fr.static_ratio
    if base <= MU_FLOOR:
        return 0.0
    return -(1.0 - MU_FLOOR / base) / v_max


# --------------------------------------------------------------------------------------
# Packing into the flat vector the compiled plant reads
# --------------------------------------------------------------------------------------


def _layout() -> dict[str, tuple[int, int]]:
    """name -> (start index, length) for every field, in declaration order."""
    items, index = {}, 0
    for sec_name, cls in SECTIONS.items():
        for f in fields(cls):
            length = MAX_KNOTS if f.metadata.get("knots") else (
                len(f.default) if isinstance(f.default, tuple) else 1)
            items[f"{sec_name}_{f.name}".upper()] = (index, length)
            index += length
    # knot counts of the padded tables
    for key in ("ENGINE_FULL_LOAD", "FRICTION_FADE"):
        items[f"{key}_KNOTS"] = (index, 1)
        index += 1
    # derived values computed once at pack time
    for key in ("GEOMETRY_MEAN_RADIUS_M", "GEOMETRY_FACE_AREA_M2"):
        items[key] = (index, 1)
        index += 1
    return items


LAYOUT = _layout()
PACKED_SIZE = max(start + n for start, n in LAYOUT.values())


def _pad(values: tuple) -> list:
    return list(values) + [values[-1]] * (MAX_KNOTS - len(values))


def pack(p: ClutchParams) -> np.ndarray:
    """Flatten a parameter set into the float64 vector of ``clutch_gym.layout``."""
    vec = np.zeros(PACKED_SIZE)
    for sec_name in SECTIONS:
        sec = getattr(p, sec_name)
        for f in fields(sec):
            start, length = LAYOUT[f"{sec_name}_{f.name}".upper()]
            value = getattr(sec, f.name)
            if f.metadata.get("knots"):
                vec[start:start + length] = _pad(value)
            elif isinstance(value, tuple):
                vec[start:start + length] = value
            else:
                vec[start] = value
    vec[LAYOUT["ENGINE_FULL_LOAD_KNOTS"][0]] = len(p.engine.full_load_speed_rad_s)
    vec[LAYOUT["FRICTION_FADE_KNOTS"][0]] = len(p.friction.fade_temperature_C)
    vec[LAYOUT["GEOMETRY_MEAN_RADIUS_M"][0]] = p.geometry.mean_radius_m
    vec[LAYOUT["GEOMETRY_FACE_AREA_M2"][0]] = p.geometry.face_area_m2
    return vec


def describe() -> str:
    """A table of every parameter with default, unit and source (for docs and the CLI)."""
    lines = ["| parameter | default | unit | source |", "|---|---|---|---|"]
    for sec_name, cls in SECTIONS.items():
        for f in fields(cls):
            lines.append(f"| {sec_name}.{f.name} | {f.default} | {f.metadata['unit']} | "
                         f"{f.metadata['source']} |")
    return "\n".join(lines)
