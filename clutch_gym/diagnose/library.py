"""Candidate physics modules: each a physically parameterised change to the simulator.

A module names the physics it adds (``family`` is one of the fixed identifiers other tools
score against), declares where its signature should show (modes and operating region), and
maps its parameters onto the replay: onto the environments' own parameter row ``pv`` where the
plant represents the effect, otherwise onto the replay's correction vector ``cv``
(:mod:`clutch_gym.diagnose.replay`). ``to_params`` writes an accepted module into a
:class:`~clutch_gym.params.ClutchParams` the environments load; effects the plant does not
simulate (a drive shaft, dead times, sensor errors) are returned as notes instead.

=========================  ======================  =============================================
module                     family                  change (parameters, physical range)
=========================  ======================  =============================================
fade_hinge                 friction_fade           mu x (1 - s max(theta_cm - theta_on, 0)/100)
                                                   s in [0, 1] per 100 K, theta_on 80-350 C
fade_shift                 friction_fade           the fade table d K earlier: f(theta_cm + d),
                                                   d in [-60, 100] K
mu_slip_gradient           friction_slip_slope     mu x (1 + g v_s), g in [-0.01, 0.04] s/m
mu_slip_curve              friction_slip_slope     the Fig. 3 rise refitted: level 0.5-1.5,
                                                   ratio at rest 0.3-1, speed scale 0.2-10 m/s
kiss_point_offset          kiss_point_drift        kiss point + dx, dx in [-2, 2] mm
kiss_point_thermal         kiss_point_drift        kiss point + dx + d (theta_cs - theta_ref),
                                                   d in [-0.01, 0.01] mm/K
cushion_softening          cushion_stiffness       F x (1 - k max(theta_cs - theta_on, 0)),
                                                   k in [0, 2.5e-3] 1/K, theta_on 20-300 C
cushion_progressivity      cushion_stiffness       the curve's progressivity a x (1 + c (theta_cs
                                                   - theta_ref) / 100 K), c in [-1, 1]
drive_shaft                driveline_compliance    torsional shaft, k 2e3-2e5 N m/rad, c 0-3000
actuator_lag               actuator_dynamics       tau in [0.02, 0.5] s
actuator_lag_dead_time     actuator_dynamics       tau, dead time 0-0.2 s, play 0-1.5 mm
actuator_linkage           actuator_dynamics       behind a logged position: play 0-1 mm, then
                                                   a lag 0-0.3 s, to the clamp
engine_torque_gain_offset  engine_torque_error     T = g T_ecu + T0, g 0.6-1.4, T0 +-30 N m
engine_torque_delay        engine_torque_error     T = g T_ecu(t - d) + T0, d -0.05-0.2 s
                                                   (d < 0: the ECU value lags the torque)
engine_torque_lag          engine_torque_error     T = g lag(T_ecu, tau) + T0, tau 0-0.4 s
vehicle_mass               road_load_error         m x (1 + dm), dm in [-0.3, 1]
road_grade                 road_load_error         grade + a, a in [-0.15, 0.15] rad
clutch_speed_sensor_gain   sensor_error            omega_c read x (1 + e), e +-0.1
engine_speed_sensor_gain   sensor_error            omega_e read x (1 + e), e +-0.1
friction_level             friction_level          mu x s, s in [0.5, 1.5]   (distractor)
engine_inertia             inertia_error           J_e x s, s in [0.5, 2]    (distractor)
gearbox_damping            viscous_damping         b_g + db, db in [-0.03, 1] (distractor)
=========================  ======================  =============================================

Nested variants (the two kiss-point, actuator and engine-torque modules; friction level
inside the slip curve) share a ``group``, of which the greedy selection accepts one.
The three distractors are plausible but are not expected in a healthy vehicle's recordings;
how often they are chosen measures false selection (mismatch_tool.md §5.3).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from clutch_gym import layout as L
from clutch_gym.params import MAX_KNOTS, ClutchParams
from clutch_gym.physics.friction import shift_fade_table, shifted_fade_temperatures

from . import replay as R

#: The fixed family identifiers of the issue (other tools score diagnosis.json against them)
FAMILIES = ("friction_fade", "friction_slip_slope", "kiss_point_drift", "cushion_stiffness",
            "driveline_compliance", "actuator_dynamics", "engine_torque_error",
            "road_load_error", "sensor_error")


@dataclass(frozen=True)
class Parameter:
    """One fitted parameter: name, unit, physical range, starting values, log scaling."""

    name: str
    unit: str
    lo: float
    hi: float
    starts: tuple[float, ...]
    log: bool = False
    neutral: float = 0.0     # the value that leaves the simulator unchanged
    negligible: float = float("nan")   # |value - neutral| below this is of no practical
    #                                    consequence (NaN: no such judgement)
    #: where the neutral value is the parameter file's (a time constant the module replaces):
    #: its index in the packed parameter row (``neutral`` is then NaN); -1: ``neutral`` holds
    neutral_from: int = -1
    #: a wider negligible distance below the neutral value (NaN: ``negligible`` both ways)
    negligible_below: float = float("nan")

    def neutrals(self, pvs=()) -> list[float]:
        """The neutral value(s): ``neutral``, or each recording's file value (``pvs``: the
        recordings' packed base rows) for a parameter whose neutral is the file's."""
        if self.neutral_from < 0:
            return [self.neutral]
        return [float(pv[self.neutral_from]) for pv in pvs] or [float("nan")]

    def within_negligible(self, value: float, pvs=()) -> bool | None:
        """|value - neutral| < negligible (``negligible_below`` under the neutral value, where
        set) for every neutral value; None where there is no such judgement (no negligible
        distance, or no neutral value)."""
        neutrals = self.neutrals(pvs)
        if not np.isfinite(self.negligible) or not np.all(np.isfinite(neutrals)):
            return None
        below = self.negligible_below if np.isfinite(self.negligible_below) else self.negligible
        return all((value - n < self.negligible) if value >= n else (n - value < below)
                   for n in neutrals)


@dataclass(frozen=True)
class Module:
    """A candidate physics module (see the module docstring's table)."""

    name: str
    family: str
    description: str
    signature: str
    acts_in: tuple[str, ...]            # modes where it changes the outputs
    parameters: tuple[Parameter, ...]
    apply: Callable[[np.ndarray, np.ndarray, np.ndarray], None]
    to_params: Callable[[dict, ClutchParams, np.ndarray], list[str]]
    statement: Callable[[np.ndarray], str]
    needs: str = ""                     # "x_to_ref" / "x_to": needs the bearing command /
    #                                     the logged bearing position
    distractor: bool = False
    group: str = ""                     # nested variants share a group: one is accepted
    #: (domain, variable) pairs of the signature check (``signature.py``)
    signature_tests: tuple[tuple[str, str], ...] = ()

    @property
    def exclusive(self) -> str:
        return self.group or self.name

    @property
    def k(self) -> int:
        return len(self.parameters)

    def neutral(self) -> np.ndarray:
        return np.array([p.neutral for p in self.parameters])

    def negligible(self, values, pvs=()) -> bool:
        """True when every judged parameter is within its negligible distance of neutral
        (a fit that changes nothing a calibration engineer would act on). ``pvs``: the
        recordings' packed base rows, for parameters whose neutral value is the file's."""
        judged = [p.within_negligible(v, pvs) for p, v in zip(self.parameters, values,
                                                              strict=True)]
        judged = [j for j in judged if j is not None]
        return bool(judged) and all(judged)

    def reduces_to(self, simpler: Module, values) -> bool:
        """True when ``simpler`` is a nested variant (same group, a subset of the parameters)
        and every parameter this module has beyond it is negligible at ``values``: the fit
        then says no more than the simpler module does (an engine "delay" of a few ms, below
        a sample period, is a gain error)."""
        if not self.group or simpler.group != self.group or simpler is self:
            return False
        names = {p.name for p in simpler.parameters}
        if not names < {p.name for p in self.parameters}:
            return False
        extra = [(p, v) for p, v in zip(self.parameters, values, strict=True)
                 if p.name not in names]
        return all(p.within_negligible(v) is True for p, v in extra)


def _set(changes: dict, section: str, field: str, value) -> None:
    changes.setdefault(section, {})[field] = value


# ---- friction fade ------------------------------------------------------------------
def _fade_apply(pv, cv, v):
    cv[R.CV_FADE_SLOPE] = v[0]
    cv[R.CV_FADE_ONSET] = v[1]


def _fade_to_params(changes, base: ClutchParams, v):
    """Fold the hinge into the fade table: knots at the old ones, the onset and up to the
    table's capacity more in the widest gaps above it; factors are the product."""
    temps = list(changes.get("friction", {}).get("fade_temperature_C",
                                                 base.friction.fade_temperature_C))
    factors = list(changes.get("friction", {}).get("fade_factor", base.friction.fade_factor))
    knots = sorted(set(temps) | {float(v[1])})
    while len(knots) < MAX_KNOTS:
        gaps = [(b - a, a, b) for a, b in zip(knots, knots[1:], strict=False) if a >= v[1]]
        if not gaps:
            break
        width, a, b = max(gaps)
        knots.append(0.5 * (a + b))
        knots.sort()
    knots = knots[:MAX_KNOTS]
    old = np.interp(knots, temps, factors)
    extra = np.clip(1.0 - v[0] * np.maximum(np.asarray(knots) - v[1], 0.0) / 100.0, 0.0, 2.0)
    folded = old * extra
    # the table's own floor (0.10 in the default, pp §2.3) bounds the folded hinge too: a
    # linear hinge extrapolated to 600 C would reach mu = 0, which params.validate refuses
    floor = min(factors)
    below = [k for k, f in zip(knots, folded, strict=True) if f < floor]
    folded = np.maximum(folded, floor)
    _set(changes, "friction", "fade_temperature_C", [float(x) for x in knots])
    _set(changes, "friction", "fade_factor", [float(x) for x in folded])
    if below:
        return [f"fade hinge: the folded table is held at its floor {floor:g} from "
                f"{min(below):.0f} C up (the linear hinge would fall below it there)"]
    return []


def _fade_shift_apply(pv, cv, v):
    shift_fade_table(pv, v[0])


def _fade_shift_to_params(changes, base: ClutchParams, v):
    temps = changes.get("friction", {}).get("fade_temperature_C",
                                            base.friction.fade_temperature_C)
    _set(changes, "friction", "fade_temperature_C", list(shifted_fade_temperatures(temps, v[0])))
    return []


# ---- kiss point ---------------------------------------------------------------------
def _kiss_offset_apply(pv, cv, v):
    pv[L.CUSHION_CLEARANCE_REF_MM] += v[0] / pv[L.CUSHION_LEVER_RATIO]


def _kiss_thermal_apply(pv, cv, v):
    pv[L.CUSHION_CLEARANCE_REF_MM] += v[0] / pv[L.CUSHION_LEVER_RATIO]
    pv[L.CUSHION_EXPANSION_MM_PER_K] -= v[1] / pv[L.CUSHION_LEVER_RATIO]


def _kiss_to_params(changes, base, v):
    lever = base.cushion.lever_ratio
    clearance = base.cushion.clearance_ref_mm + v[0] / lever
    _set(changes, "cushion", "clearance_ref_mm", clearance)
    if len(v) > 1:
        _set(changes, "cushion", "expansion_mm_per_K",
             base.cushion.expansion_mm_per_K - v[1] / lever)
    notes = []
    closed = (clearance + base.cushion.travel_mm) * lever
    if closed > base.actuator.stroke_max_mm:
        # a later kiss point needs more stroke to close the clutch fully
        _set(changes, "actuator", "stroke_max_mm", closed)
        notes.append(f"actuator.stroke_max_mm raised to {closed:.2f} mm so the clutch still "
                     f"closes fully")
    return notes + ["the TCU's torque map moves with the kiss point in the environments (it "
                    "reads the same cushion parameters); the recordings' TCU did not know the "
                    "offset"]


# ---- remaining plant-parameter modules ----------------------------------------------
def _pv_add(index):
    def apply(pv, cv, v):
        pv[index] += v[0]
    return apply


def _pv_scale(*indices):
    def apply(pv, cv, v):
        for i in indices:
            pv[i] *= v[0]
    return apply


def _cv_set(*slots):
    def apply(pv, cv, v):
        for slot, value in zip(slots, v, strict=True):
            cv[slot] = value
    return apply


def _field_add(section, name):
    def to_params(changes, base, v):
        _set(changes, section, name, getattr(getattr(base, section), name) + float(v[0]))
        return []
    return to_params


def _field_scale(section, *names):
    def to_params(changes, base, v):
        for name in names:
            _set(changes, section, name, getattr(getattr(base, section), name) * float(v[0]))
        return []
    return to_params


def _softening_apply(pv, cv, v):
    pv[L.CUSHION_SOFTENING_PER_K] += v[0]
    pv[L.CUSHION_SOFTENING_ONSET_C] = v[1]


def _softening_to_params(changes, base, v):
    if base.cushion.softening_per_K != 0.0 and base.cushion.softening_onset_C != v[1]:
        return [f"the file's own softening ({base.cushion.softening_per_K} 1/K from "
                f"{base.cushion.softening_onset_C} C) was replaced by the fitted one"]
    _set(changes, "cushion", "softening_per_K", base.cushion.softening_per_K + float(v[0]))
    _set(changes, "cushion", "softening_onset_C", float(v[1]))
    return []


#: A change of the cushion curve's progressivity within this (per 100 K) is negligible: it
#: moves the clamp load at part travel no more than the kiss point's negligible 0.02 mm does
#: (on the file's curve, a = 2.5 over 0.8 mm of cushion travel: 0.02 mm at the bearing is
#: 0.005 mm at the pressure plate, 2.2 % of the load at half travel and 4 % at a fifth; a
#: relative change c of a moves it by 0.97 c and 1.45 c there, so c = 0.02-0.03 per 100 K).
#: At 0.01, the proving ground's replica-3 null pg00 had the progressivity stand in for
#: its cushions starting a few kelvin below the steady state the replay assumes (a kiss
#: offset of 0.006 mm, itself correctly minor): -0.015 per 100 K, a false alarm
PROGRESSIVITY_NEGLIGIBLE_PER_100K = 0.02


def _progressivity_apply(pv, cv, v):
    pv[L.CUSHION_PROGRESSIVITY_PER_K] += v[0] / 100.0


def _progressivity_to_params(changes, base, v):
    _set(changes, "cushion", "progressivity_per_K",
         base.cushion.progressivity_per_K + float(v[0]) / 100.0)
    return []


def _slip_curve_apply(pv, cv, v):
    pv[L.FRICTION_SCALE] *= v[0]
    pv[L.FRICTION_STATIC_RATIO] = v[1]
    pv[L.FRICTION_SLIDING_SPEED_SCALE_M_S] = v[2]


def _slip_curve_to_params(changes, base, v):
    _set(changes, "friction", "scale", base.friction.scale * float(v[0]))
    _set(changes, "friction", "static_ratio", float(v[1]))
    _set(changes, "friction", "sliding_speed_scale_m_s", float(v[2]))
    return []


#: A campaign-wide mass or grade error is negligible within these (thresholds.py, thirteenth
#: change). Both act by integration: the same engine torque accelerates a heavier car, or one
#: on a grade, more slowly, so a simulator run free is off by a clutch speed that grows
#: through the drive, while the windowed residual (re-anchored every window) and the per-run
#: nuisances hide it. In first gear (12.6:1, 0.3 m wheel) a launch takes the clutch to about
#: 300 rad/s; the free run's clutch speed is off by about dm x omega_c, RMS dm x 300/sqrt(3)
#: for a ramp, and by g da t x 42 rad/s per m/s for a grade da, RMS about 1200 da over 5 s.
#: The practical speed floor (thresholds.PRACTICAL_SPEED_RAD_S, 0.25 rad/s) is reached at
#: dm = 0.15 % and da = 2e-4 rad. Both lie below what a campaign's per-run tolerances let the
#: campaign-shift test resolve (half a prior sigma: 0.5 % of the mass for a +-2 % tolerance),
#: so a road-load error that passes is never minor. They were 2 % and 5e-3 rad, the size of
#: a run's tolerance, under which a 1.5 % heavier car on a 0.3 % grade (19x noise run free)
#: was listed as a minor finding
ROAD_LOAD_MASS_NEGLIGIBLE = 0.0015
ROAD_LOAD_GRADE_NEGLIGIBLE_RAD = 2e-4


def _mass_apply(pv, cv, v):
    pv[L.VEHICLE_MASS_KG] *= 1.0 + v[0]


def _mass_to_params(changes, base, v):
    _set(changes, "vehicle", "mass_kg", base.vehicle.mass_kg * (1.0 + float(v[0])))
    return []


#: An engine delay or lag within this is negligible: 5 ms, the distance every other timing
#: parameter is judged at (actuator dead time, linkage lag, actuator time constant). It was
#: 12 ms, a value without a stated reason, under which a 20 ms crank-torque lag fitted as
#: 11 ms was reported as nothing (thresholds.py, eleventh change)
ENGINE_TIMING_NEGLIGIBLE_S = 0.005
#: ... and a negative delay (the crank torque acting *before* the ECU's estimate of it) within
#: one 10 ms sample: that is the log's timing, not engine physics, and the input alignment
#: moves the log by whole samples only (a sub-sample offset, or the speed reading's own
#: half-period lag, is left over), so within a sample it is no finding (a -6 ms "delay" had
#: taken an open-clutch drag's place, thresholds.py, eleventh change)
ENGINE_EARLY_NEGLIGIBLE_S = 0.010
#: the gain and offset every engine-torque module shares (the nested variants of one group)
_ENGINE_GAIN = Parameter("gain", "-", 0.6, 1.4, (1.0,), neutral=1.0, negligible=0.01)
_ENGINE_OFFSET = Parameter("offset_Nm", "N m", -30.0, 30.0, (0.0,), neutral=0.0, negligible=1.0)


def _engine_apply(pv, cv, v):
    pv[L.ENGINE_DELIVERED_TORQUE_GAIN] *= v[0]
    pv[L.ENGINE_DELIVERED_TORQUE_OFFSET_NM] = v[0] * pv[L.ENGINE_DELIVERED_TORQUE_OFFSET_NM] + v[1]
    if len(v) > 2:
        cv[R.CV_ENGINE_DELAY] += v[2]   # on top of the recording's input alignment


def _engine_delay_statement(v) -> str:
    if v[2] < 0.0:
        # earlier than its report: the log's timing (library.ENGINE_EARLY_NEGLIGIBLE_S)
        timing = f"{-v[2] * 1e3:.0f} ms before its logged report (the log's timing)"
    else:
        timing = f"{v[2] * 1e3:.0f} ms after the ECU reports it"
    return (f"the engine torque arrives {timing}, at {_pct(v[0] - 1)} gain and "
            f"{v[1]:+.1f} N m offset")


def _engine_to_params(changes, base, v):
    e = base.engine
    _set(changes, "engine", "delivered_torque_gain", e.delivered_torque_gain * float(v[0]))
    _set(changes, "engine", "delivered_torque_offset_Nm",
         float(v[0]) * e.delivered_torque_offset_Nm + float(v[1]))
    if len(v) > 2:
        return [f"engine torque delay {v[2] * 1e3:.0f} ms between the ECU's report and the "
                f"crank: not in the parameter file (the vehicle-fidelity engine delays the "
                f"torque command, engine.torque_delay_s, and reports what it delivers)"]
    return []


def _engine_lag_apply(pv, cv, v):
    _engine_apply(pv, cv, v[:2])
    cv[R.CV_ENGINE_LAG] = v[2]


def _engine_lag_to_params(changes, base, v):
    notes = _engine_to_params(changes, base, v[:2])
    return notes + [f"engine torque lag {v[2] * 1e3:.0f} ms (first order) between the ECU's "
                    f"report and the crank: not in the parameter file (the vehicle-fidelity "
                    f"engine lags the torque command, engine.torque_lag_rise_s / _fall_s, and "
                    f"reports what it delivers)"]


#: The actuator's time constant replaces the parameter file's, so that is its neutral value.
#: Negligible: 5 ms, the dead time's and the linkage lag's distance. For commands slower than
#: the lag (the launch and shift ramps) a first-order lag is a delay of its time constant
#: (x ~ x_ref(t - tau)), so a 5 ms change moves the bearing as a 5 ms dead time does.
_ACTUATOR_TIME_CONSTANT = Parameter("time_constant_s", "s", 0.02, 0.5, (0.1,), neutral=np.nan,
                                    negligible=0.005,
                                    neutral_from=L.ACTUATOR_TIME_CONSTANT_S)


def _actuator_apply(pv, cv, v):
    pv[L.ACTUATOR_TIME_CONSTANT_S] = v[0]
    if len(v) > 1:
        cv[R.CV_ACT_DEAD_TIME] += v[1]  # on top of the recording's input alignment
        cv[R.CV_ACT_PLAY] = v[2]


def _actuator_to_params(changes, base, v):
    _set(changes, "actuator", "time_constant_s", float(v[0]))
    if len(v) > 1:
        _set(changes, "actuator", "dead_time_s", float(v[1]))
        _set(changes, "actuator", "play_mm", float(v[2]))
        return [f"actuator dead time {v[1] * 1e3:.0f} ms and play {v[2]:.2f} mm: in the file, "
                f"used by the environments at fidelity='vehicle' (the paper fidelity's "
                f"actuator is a pure first-order lag)"]
    return []


def _linkage_apply(pv, cv, v):
    cv[R.CV_LINK_TAU] = v[0]
    cv[R.CV_LINK_PLAY] = v[1]


def _linkage_to_params(changes, base, v):
    # the environments' actuator has one lag and one play from command to clamp; a linkage in
    # series adds its lag (sum of the time constants: the series' first moment) and its play
    a = base.actuator
    _set(changes, "actuator", "time_constant_s", float(a.time_constant_s + v[0]))
    _set(changes, "actuator", "play_mm", float(a.play_mm + v[1]))
    return [f"release linkage lag {v[0] * 1e3:.0f} ms and play {v[1]:.2f} mm behind the "
            f"position sensor: folded into the actuator's time constant and play (series "
            f"sum; the play is used at fidelity='vehicle')"]


def _not_in_plant(what):
    def to_params(changes, base, v):
        return [what(v)]
    return to_params


def _shaft_apply(pv, cv, v):
    # the vehicle-fidelity plant's compliant driveline: half-shafts k, c in series with the
    # file's damper, whose soft idle stage is taken out (it would add a lash-like zone at
    # torque reversals that a drive-shaft fit has not asked for)
    pv[L.COMPLIANCE_HALFSHAFT_STIFFNESS_NM_RAD] = v[0]
    pv[L.COMPLIANCE_HALFSHAFT_DAMPING_NMS_RAD] = v[1]
    pv[L.COMPLIANCE_DAMPER_STAGE1_ANGLE_RAD] = 0.0
    cv[R.CV_SHAFT_K] = v[0]
    cv[R.CV_SHAFT_C] = v[1]


def _shaft_to_params(changes, base, v):
    _set(changes, "compliance", "halfshaft_stiffness_Nm_rad", float(v[0]))
    _set(changes, "compliance", "halfshaft_damping_Nms_rad", float(v[1]))
    _set(changes, "compliance", "damper_stage1_angle_rad", 0.0)
    return [f"drive shaft {v[0]:.0f} N m/rad, {v[1]:.0f} N m s/rad: in the file's compliance "
            f"section (half-shafts, in series with the damper's drive stage; no idle stage), "
            f"used by the environments at fidelity='vehicle' (the paper fidelity's driveline "
            f"is rigid)"]


SLIP_MODES = ("slipping",)
ALL_MODES = ("open", "slipping", "locked", "shifting")


def _pct(x):
    return f"{100.0 * x:+.1f} %"


MODULES: tuple[Module, ...] = (
    Module("fade_hinge", "friction_fade",
           "the facings lose friction with temperature faster than the model's fade table",
           "slipping only; omega_e runs high (clutch torque too low) growing with facing "
           "temperature", SLIP_MODES,
           # a loss only: a negative slope (friction above the table's as the facings heat)
           # was, on every stored diagnosis of three generators, accepted only where the
           # truth was a kiss point moving with temperature (more torque when hot;
           # thresholds.py, nineteenth change); a fade milder than the table is fade_shift's
           (Parameter("slope_per_100K", "1/100 K", 0.0, 1.0, (0.2,), neutral=0.0,
                      negligible=0.02),
            Parameter("onset_C", "C", 80.0, 350.0, (120.0, 200.0, 280.0), neutral=250.0)),
           _fade_apply, _fade_to_params,
           lambda v: f"friction falls a further {100 * v[0]:.1f} % per 100 K above "
                     f"{v[1]:.0f} C facing temperature"),
    # the data sheet's fade curve, only reached at another temperature: a facing batch that
    # fades earlier, or facings running hotter than the temperature the table is read at (a
    # campaign-wide offset the per-run temperature nuisance, zero-mean, cannot take).
    # Negligible: the per-run nuisance's prior (sigma 7.7 K, nuisance.DEFAULT_THETA_CM0_C)
    # pins a common offset of ~10 runs to ~2.5 K; twice that is what run-to-run temperature
    # uncertainty alone leaves
    Module("fade_shift", "friction_fade",
           "the facings fade at a lower temperature than the model's fade table",
           "slipping only; omega_e runs high (clutch torque too low) where the table is "
           "steep, above its onset", SLIP_MODES,
           (Parameter("earlier_C", "K", -60.0, 100.0, (10.0, 40.0), neutral=0.0,
                      negligible=5.0),),
           _fade_shift_apply, _fade_shift_to_params,
           lambda v: f"the fade table is reached {abs(v[0]):.0f} K "
                     f"{'earlier' if v[0] >= 0 else 'later'} (every fade factor at a facing "
                     f"temperature {abs(v[0]):.0f} K {'lower' if v[0] >= 0 else 'higher'})"),
    Module("mu_slip_gradient", "friction_slip_slope",
           "the friction coefficient changes with sliding speed beyond the model's rise",
           "slipping only; bias in omega_e proportional to slip speed", SLIP_MODES,
           # lower bound: params.min_slip_gradient of the default car (-0.011 s/m), where
           # mu would fall below params.MU_FLOOR at the fastest sliding speed
           (Parameter("gradient_s_per_m", "s/m", -0.01, 0.04, (0.0,), neutral=0.0,
                      negligible=1e-3),),
           _pv_add(L.FRICTION_SLIP_GRADIENT_S_PER_M),
           _field_add("friction", "slip_gradient_s_per_m"),
           lambda v: f"mu changes by {_pct(v[0])} per m/s of sliding speed"
                     + (" (negative gradient: judder risk)" if v[0] < 0 else "")),
    Module("mu_slip_curve", "friction_slip_slope",
           "the friction coefficient rises with sliding speed differently from the model's "
           "curve (level at speed, ratio at rest, speed scale of the rise)",
           "slipping only; bias in omega_e that changes with slip speed, largest near "
           "lock-up", SLIP_MODES,
           (Parameter("level", "-", 0.5, 1.5, (1.0,), neutral=1.0, negligible=0.01),
            Parameter("static_ratio", "-", 0.3, 1.0, (0.85, 0.6), neutral=np.nan),
            Parameter("speed_scale_m_s", "m/s", 0.2, 10.0, (1.5,), log=True, neutral=np.nan)),
           _slip_curve_apply, _slip_curve_to_params,
           lambda v: f"mu at high sliding speed is {_pct(v[0] - 1)} of the model's, at rest "
                     f"{v[1]:.2f} of that, rising over {v[2]:.2f} m/s", group="friction_curve"),
    Module("kiss_point_offset", "kiss_point_drift",
           "the kiss point sits at a different bearing position than the vehicle file says",
           "slipping, early engagement; torque onset shifted in x_to", ("open", "slipping"),
           (Parameter("offset_mm", "mm", -2.0, 2.0, (0.0,), neutral=0.0, negligible=0.02),),
           _kiss_offset_apply, _kiss_to_params,
           lambda v: f"the kiss point is {v[0]:+.2f} mm of bearing travel from the model's",
           group="kiss_point"),
    Module("kiss_point_thermal", "kiss_point_drift",
           "the kiss point is offset and moves with cushion temperature (thermal expansion)",
           "slipping; torque onset shifted in x_to, by an amount growing with temperature",
           ("open", "slipping"),
           (Parameter("offset_mm", "mm", -2.0, 2.0, (0.0,), neutral=0.0, negligible=0.02),
            Parameter("drift_mm_per_K", "mm/K", -0.01, 0.01, (0.0,), neutral=0.0,
                      negligible=2e-4)),
           _kiss_thermal_apply, _kiss_to_params,
           lambda v: f"the kiss point is {v[0]:+.2f} mm off at the reference temperature and "
                     f"moves {100 * v[1]:+.2f} mm per 100 K of cushion temperature",
           group="kiss_point"),
    Module("cushion_softening", "cushion_stiffness",
           "the cushion spring's load changes with its temperature",
           "slipping; clamp load error growing with cushion temperature and deflection",
           SLIP_MODES,
           # a loss only, as the fade hinge's: a steel cushion spring does not stiffen as it
           # heats (the pack's expansion, which loads it more at a given bearing position,
           # is the kiss point's drift), and on every stored diagnosis a rising load was
           # accepted only where the truth was that drift (thresholds.py, nineteenth change)
           (Parameter("softening_per_K", "1/K", 0.0, 2.5e-3, (1.0e-3,), neutral=0.0,
                      negligible=1e-4),
            Parameter("onset_C", "C", 20.0, 300.0, (80.0, 160.0), neutral=80.0)),
           _softening_apply, _softening_to_params,
           lambda v: f"the cushion load falls {100 * 100 * v[0]:+.1f} % per 100 K of cushion "
                     f"temperature above {v[1]:.0f} C"),
    # a hot cushion's load curve may change shape rather than scale: its progressivity a
    # (F = F_max (e^{a d/d_max} - 1)/(e^a - 1)) changes, which leaves the kiss point and the
    # load at full travel where they are and moves the load in between, most at part travel;
    # a kiss-point drift on the same progressive curve also moves the load most there, but
    # moves the point where the load begins (the two differ near the kiss point)
    Module("cushion_progressivity", "cushion_stiffness",
           "the cushion spring's load curve changes shape with its temperature",
           "slipping; clamp load error at part travel growing with cushion temperature, none "
           "at the kiss point or fully closed",
           SLIP_MODES,
           (Parameter("change_per_100K", "-", -1.0, 1.0, (-0.1, 0.1), neutral=0.0,
                      negligible=PROGRESSIVITY_NEGLIGIBLE_PER_100K),),
           _progressivity_apply, _progressivity_to_params,
           lambda v: f"the cushion curve's progressivity changes {100 * v[0]:+.1f} % per 100 K "
                     f"of cushion temperature"),
    Module("drive_shaft", "driveline_compliance",
           "the drive shafts twist: a torsional spring-damper between gearbox and wheels",
           "locked (and slipping) in gear; decaying oscillation after lock-up and tip-in",
           ("locked", "slipping"),
           (Parameter("stiffness_Nm_rad", "N m/rad", 2.0e3, 2.0e5, (5.0e3, 2.0e4, 8.0e4),
                      log=True, neutral=0.0),
            Parameter("damping_Nms_rad", "N m s/rad", 1.0, 3000.0, (100.0,), neutral=0.0)),
           _shaft_apply, _shaft_to_params,
           lambda v: f"a drive-shaft compliance of {v[0]:.0f} N m/rad at the wheels (damping "
                     f"{v[1]:.0f} N m s/rad) rings after lock-up"),
    Module("actuator_lag", "actuator_dynamics",
           "the bearing actuator responds with another time constant",
           "while the command moves; x_to lags or leads the first-order model", ALL_MODES,
           (_ACTUATOR_TIME_CONSTANT,),
           _actuator_apply, _actuator_to_params,
           lambda v: f"the actuator's time constant is {v[0] * 1e3:.0f} ms", needs="x_to_ref",
           group="actuator"),
    Module("actuator_lag_dead_time", "actuator_dynamics",
           "the bearing actuator has a dead time and play besides its lag",
           "while the command moves; fixed delay, direction-dependent error", ALL_MODES,
           (_ACTUATOR_TIME_CONSTANT,
            Parameter("dead_time_s", "s", 0.0, 0.15, (0.02, 0.08), neutral=0.0,
                      negligible=0.005),
            Parameter("play_mm", "mm", 0.0, 1.5, (0.05,), neutral=0.0, negligible=0.02)),
           _actuator_apply, _actuator_to_params,
           lambda v: f"the actuator follows its command {v[1] * 1e3:.0f} ms late with "
                     f"{v[2]:.2f} mm play and a {v[0] * 1e3:.0f} ms lag", needs="x_to_ref",
           group="actuator"),
    Module("actuator_linkage", "actuator_dynamics",
           "the clamp follows the measured bearing position through a linkage with lag and play",
           "while the position moves; the torque lags the logged position, direction-dependent",
           ALL_MODES,
           (Parameter("time_constant_s", "s", 0.0, 0.3, (0.02, 0.08), neutral=0.0,
                      negligible=0.005),
            Parameter("play_mm", "mm", 0.0, 1.0, (0.05,), neutral=0.0, negligible=0.02)),
           _linkage_apply, _linkage_to_params,
           lambda v: f"the clamp follows the logged bearing position {v[0] * 1e3:.0f} ms late "
                     f"with {v[1]:.2f} mm play (a linkage behind the position sensor)",
           needs="x_to"),
    Module("engine_torque_gain_offset", "engine_torque_error",
           "the engine delivers a different torque than its ECU reports",
           "all modes, also with the clutch open; omega_e bias correlating with T_e",
           ALL_MODES,
           (_ENGINE_GAIN, _ENGINE_OFFSET),
           _engine_apply, _engine_to_params,
           lambda v: f"the engine delivers {_pct(v[0] - 1)} of the reported torque "
                     f"{v[1]:+.1f} N m", group="engine_torque"),
    Module("engine_torque_delay", "engine_torque_error",
           "the engine's torque lags the ECU's report and differs in gain and offset",
           "all modes; omega_e residual cross-correlates with T_e at a positive lag",
           ALL_MODES,
           (_ENGINE_GAIN, _ENGINE_OFFSET,
            Parameter("delay_s", "s", -0.05, 0.2, (0.0, 0.06), neutral=0.0,
                      negligible=ENGINE_TIMING_NEGLIGIBLE_S,
                      negligible_below=ENGINE_EARLY_NEGLIGIBLE_S)),
           _engine_apply, _engine_to_params,
           _engine_delay_statement,
           group="engine_torque"),
    Module("engine_torque_lag", "engine_torque_error",
           "the engine's torque follows the ECU's report through a first-order lag",
           "all modes; omega_e residual follows dT_e/dt, smoothed rather than shifted",
           ALL_MODES,
           (_ENGINE_GAIN, _ENGINE_OFFSET,
            Parameter("lag_s", "s", 0.0, 0.4, (0.03, 0.12), neutral=0.0,
                      negligible=ENGINE_TIMING_NEGLIGIBLE_S)),
           _engine_lag_apply, _engine_lag_to_params,
           lambda v: f"the engine torque follows the ECU's report with a {v[2] * 1e3:.0f} ms "
                     f"lag, at {_pct(v[0] - 1)} gain and {v[1]:+.1f} N m offset",
           group="engine_torque"),
    Module("vehicle_mass", "road_load_error",
           "the vehicle is heavier or lighter than its parameter file",
           "locked and slipping in gear; omega_c acceleration error scaling with acceleration",
           ("locked", "slipping"),
           (Parameter("mass_change", "-", -0.3, 1.0, (0.0,), neutral=0.0,
                      negligible=ROAD_LOAD_MASS_NEGLIGIBLE),),
           _mass_apply, _mass_to_params,
           lambda v: f"the vehicle mass is {_pct(v[0])} of the file's"),
    Module("road_grade", "road_load_error",
           "the road has a grade the recording's sidecar does not state",
           "locked and slipping in gear; constant omega_c acceleration bias",
           ("locked", "slipping"),
           (Parameter("grade_rad", "rad", -0.15, 0.15, (0.0,), neutral=0.0,
                      negligible=ROAD_LOAD_GRADE_NEGLIGIBLE_RAD),),
           _pv_add(L.VEHICLE_ROAD_GRADE_RAD), _field_add("vehicle", "road_grade_rad"),
           lambda v: f"the road grade is {100 * np.tan(v[0]):+.1f} %"),
    Module("clutch_speed_sensor_gain", "sensor_error",
           "the clutch-speed sensor reads proportionally high or low",
           "omega_c residual proportional to omega_c in every mode", ALL_MODES,
           (Parameter("gain_error", "-", -0.1, 0.1, (0.0,), neutral=0.0, negligible=0.003),),
           _cv_set(R.CV_WC_GAIN),
           _not_in_plant(lambda v: f"clutch-speed sensor gain {_pct(v[0])}: a sensor error, "
                                   f"correct the recordings, not the simulator"),
           lambda v: f"the clutch-speed sensor reads {_pct(v[0])}"),
    Module("engine_speed_sensor_gain", "sensor_error",
           "the engine-speed sensor reads proportionally high or low",
           "omega_e residual proportional to omega_e in every mode", ALL_MODES,
           (Parameter("gain_error", "-", -0.1, 0.1, (0.0,), neutral=0.0, negligible=0.003),),
           _cv_set(R.CV_WE_GAIN),
           _not_in_plant(lambda v: f"engine-speed sensor gain {_pct(v[0])}: a sensor error, "
                                   f"correct the recordings, not the simulator"),
           lambda v: f"the engine-speed sensor reads {_pct(v[0])}"),
    Module("friction_level", "friction_level",
           "the facings' friction level differs at every temperature (vehicle spread)",
           "slipping; omega_e bias independent of temperature", SLIP_MODES,
           (Parameter("scale", "-", 0.5, 1.5, (1.0,), neutral=1.0, negligible=0.01),),
           _pv_scale(L.FRICTION_SCALE), _field_scale("friction", "scale"),
           lambda v: f"friction is {_pct(v[0] - 1)} of the model's at every temperature",
           distractor=True, group="friction_curve"),
    Module("engine_inertia", "inertia_error",
           "engine and flywheel inertia differ from the file",
           "omega_e acceleration error scaling with engine acceleration", ALL_MODES,
           (Parameter("scale", "-", 0.5, 2.0, (1.0,), neutral=1.0, negligible=0.02),),
           _pv_scale(L.DRIVELINE_ENGINE_INERTIA_KG_M2, L.DRIVELINE_FLYWHEEL_INERTIA_KG_M2),
           _field_scale("driveline", "engine_inertia_kg_m2", "flywheel_inertia_kg_m2"),
           lambda v: f"engine + flywheel inertia is {_pct(v[0] - 1)} of the file's",
           distractor=True),
    Module("gearbox_damping", "viscous_damping",
           "the gearbox drags more (or less) than its viscous coefficient",
           "omega_c deceleration error proportional to speed", ALL_MODES,
           (Parameter("extra_Nms_rad", "N m s/rad", -0.03, 1.0, (0.0,), neutral=0.0,
                      negligible=0.01),),
           _pv_add(L.DRIVELINE_GEARBOX_DAMPING_NMS_RAD),
           _field_add("driveline", "gearbox_damping_Nms_rad"),
           lambda v: f"gearbox viscous drag is {v[0]:+.3f} N m s/rad more than the file's",
           distractor=True),
)

#: Where and how each module's physics must show (``signature.py``): the domain its physics
#: changes and the variable that change depends on
SIGNATURE_TESTS = {
    "fade_hinge": (("engine_torque", "theta_cm"),),
    "fade_shift": (("engine_torque", "theta_cm"),),
    "mu_slip_gradient": (("engine_torque", "slip_speed"),),
    "mu_slip_curve": (("engine_torque", "slip_speed"),),
    "kiss_point_offset": (("engine_torque", "x_to"),),
    "kiss_point_thermal": (("engine_torque", "x_to"), ("engine_torque", "theta_cm")),
    "cushion_softening": (("engine_torque", "theta_cm"), ("engine_torque", "x_to")),
    "cushion_progressivity": (("engine_torque", "theta_cm"), ("engine_torque", "x_to")),
    "drive_shaft": (("band", ""),),
    # a lag or dead time shows in the bearing position where it is logged, and always in the
    # clutch torque, whose error follows the command's rate (a lag at input steps)
    "actuator_lag": (("position", "x_ref_rate"), ("engine_torque", "x_ref_rate")),
    "actuator_lag_dead_time": (("position", "x_ref_rate"), ("engine_torque", "x_ref_rate")),
    "actuator_linkage": (("engine_torque", "x_to_rate"),),
    "engine_torque_gain_offset": (("engine_torque", "abs_te"),),
    "engine_torque_delay": (("engine_torque", "abs_te"), ("engine_torque", "te_rate")),
    "engine_torque_lag": (("engine_torque", "abs_te"), ("engine_torque", "te_rate")),
    # every run also carries its own mass and grade (nuisance.py): a campaign-wide error of
    # either shows as a common shift of the per-run estimates
    "vehicle_mass": (("drive_torque", "accel_c"), ("nuisance_mean", "mass_change")),
    "road_grade": (("drive_torque", "omega_c"), ("nuisance_mean", "grade_rad")),
    "clutch_speed_sensor_gain": (("drive_torque", "accel_c"),),
    "engine_speed_sensor_gain": (("engine_torque", "accel_e"),),
    "friction_level": (("engine_torque", "clutch_torque"),),
    "engine_inertia": (("engine_torque", "accel_e"),),
    "gearbox_damping": (("drive_torque", "omega_c"),),
}
MODULES = tuple(dataclasses.replace(m, signature_tests=SIGNATURE_TESTS[m.name])
                for m in MODULES)

BY_NAME = {m.name: m for m in MODULES}


# ---- proposed corrections: physics outside the named families -----------------------------
def _drag_apply(pv, cv, v):
    cv[R.CV_DRAG] = v[0]
    cv[R.CV_DRAG_SLOPE] = v[1]


def _droop_apply(pv, cv, v):
    from .characterise import DROOP_HIGH_LOAD_FRACTION

    cv[R.CV_DROOP] = v[0]
    cv[R.CV_DROOP_ONSET] = v[1]
    # from where the droop test's high-load class starts (the upper half of the engine map)
    cv[R.CV_DROOP_FROM_LOAD] = DROOP_HIGH_LOAD_FRACTION


def proposed_ripple(order: float, angle: str) -> Module:
    """The proposed correction of a ``clutch_order_ripple`` (facing runout, disc wobble):
    the clutch torque x (1 + a cos(k angle + phase + offset)) at the candidate's order k of
    the disc's (``"clutch"``) or the slip (``"slip"``) angle; each recording's own phase is
    in its correction vector (``characterise.order_phases``), a and the offset are fitted."""
    def apply(pv, cv, v):
        cv[R.CV_RIPPLE_AMP] = v[0]
        cv[R.CV_RIPPLE_OFFSET] = v[1]
        cv[R.CV_RIPPLE_ORDER] = order
        cv[R.CV_RIPPLE_ANGLE] = 0.0 if angle == "clutch" else 1.0

    where = "the disc's angle" if angle == "clutch" else "the slip angle"
    return Module(
        "clutch_order_ripple", "proposed",
        f"the clutch torque modulated at order {order:g} of {where} (runout, wobble)",
        "slipping: a speed ripple at that order", ("slipping",),
        (Parameter("amplitude", "-", 0.0, 0.3, (0.02, 0.08), neutral=0.0),
         Parameter("phase_offset_rad", "rad", -2 * np.pi, 2 * np.pi,
                   (-np.pi / 2, 0.0, np.pi / 2, np.pi), neutral=np.nan)),
        apply, _not_in_plant(lambda v: "clutch torque ripple: not in the parameter file"),
        lambda v: (f"the clutch torque varies by +-{100 * v[0]:.1f} % at order {order:g} of "
                   f"{where}"))


#: Generic corrections for what ``characterise`` names outside the library, keyed by its
#: candidate kind. When such a kind is strong the pipeline fits its correction on top of the
#: final model and reports it under ``proposed`` with its held-out gain: a model of the
#: missing physics and how much it improves the fit, never accepted, never written to
#: ``fitted_params.toml`` (its family ``"proposed"`` is none of :data:`FAMILIES`).
PROPOSED = {
    "open_clutch_drag": Module(
        "open_clutch_drag", "proposed",
        "a drag across the open clutch (a disc not fully released, viscous drag in the gap)",
        "clutch open, engine running: the engine loses torque in the direction of slip",
        ("open", "shifting"),
        (Parameter("drag_Nm", "N m", 0.0, 20.0, (1.0, 4.0), neutral=0.0),
         Parameter("drag_slope_Nm_per_100_rad_s", "N m", -5.0, 20.0, (0.0,), neutral=0.0)),
        _drag_apply, _not_in_plant(lambda v: "open-clutch drag: not in the parameter file"),
        lambda v: (f"with the clutch open the engine passes {v[0]:.2f} N m "
                   f"{v[1]:+.2f} N m per 100 rad/s of slip to the clutch shaft")),
    "engine_speed_torque_droop": Module(
        "full_load_droop", "proposed",
        "the engine's delivered torque falls short of the logged one above a speed at high load",
        "locked or slipping at high load: the engine short of torque growing with its speed",
        ALL_MODES,
        (Parameter("droop_Nm_per_100_rad_s", "N m", -50.0, 150.0, (10.0, 40.0), neutral=0.0),
         Parameter("onset_rad_s", "rad/s", 100.0, 600.0, (200.0, 300.0), neutral=np.nan)),
        _droop_apply,
        _not_in_plant(lambda v: "full-load droop: not in the parameter file (its full-load "
                                "curve, engine.full_load_torque_Nm, caps the torque, it does "
                                "not scale a logged one)"),
        lambda v: (f"at full load the engine delivers {v[0]:.1f} N m per 100 rad/s above "
                   f"{v[1]:.0f} rad/s less than it reports (nothing below half load)")),
}


def apply_modules(pv: np.ndarray, fitted: list[tuple[Module, np.ndarray]],
                  cv: np.ndarray | None = None):
    """(pv', cv') for the base row ``pv`` (and base corrections ``cv``, default
    :data:`~clutch_gym.diagnose.replay.NEUTRAL`) with every (module, values) applied."""
    pv = pv.copy()
    cv = (R.NEUTRAL if cv is None else cv).copy()
    for module, values in fitted:
        module.apply(pv, cv, np.asarray(values, float))
    return pv, cv


def fitted_params(base: ClutchParams, fitted: list[tuple[Module, np.ndarray]]):
    """The parameter set with every accepted module folded in, and the notes on what could not
    be (effects the environments' plant does not simulate)."""
    changes: dict = {}
    notes: list[str] = []
    for module, values in fitted:
        notes += module.to_params(changes, base, np.asarray(values, float))
    return base.replace(**changes) if changes else base, notes
