"""A "real car" for the sim-to-real loop: the proving ground's truth plant driven in closed
loop by an external controller (``clutch_gym.baselines.protocol``) every 10 ms.

The controllers were designed on the simulator; the car is the diagnosis tool's independent
generator (:mod:`clutch_gym.diagnose.proving_ground`: RK4 at 1 ms, Karnopp stick/slip, its
own synchroniser, tooth-wheel sensors), with a concealed campaign of effects
(:data:`DEFAULT_EFFECTS`) the controllers do not know of: the friction fade 30 C earlier
than the nominal table, a 25 ms actuator dead time, the crank delivering 2 % more than the
ECU reports, and softer half-shafts (8190 instead of the simulator's 14000 N m/rad: the
truth's drive-shaft body of ``halfshaft_joint_friction`` at size 0.8 without its CV-joint
friction; that effect itself can be concealed instead, ``{"name":
"halfshaft_joint_friction", "params": {"size": 0.8}}``).

=================  ============================================================================
part               what the controller meets
=================  ============================================================================
truth              ``proving_ground.truth.step`` at 1 ms, inputs held over each step, the
                   10 ms thermal step (``thermal_tick``); effects through its effect vector
                   (``proving_ground.effects``) and its parameter row (a shifted fade table)
actuator           the bearing command reaches the actuator ``dead_time_s`` late (a 1 ms
                   command history here: the truth has no dead-time effect of its own)
engine             the proving ground's ECU (``driver._ecu``) with the pedal floored: the
                   controller's torque request is its torque intervention, floored by the
                   idle governor, inside the nominal envelope and rate limit; the crank gets
                   ECU gain x delivered torque (the ECU bias); no transport delay or
                   manifold lag (the vehicle simulator has 30 ms and 100 / 30 ms; the
                   oracle's file states 0)
speeds             60-2 flywheel wheel and 30-tooth primary-shaft wheel
                   (``proving_ground.sensors``: edge averages over 10 ms, noise, 0.125 rad/s
                   quantum); vehicle speed from a 48-tooth wheel-speed (ABS) wheel, same chain
bearing position   the actuator's position sensor (noise, 0.01 mm), upstream of the linkage
engine torque      the ECU's estimate of the last task (one CAN sample late)
temperatures       the TCU's estimate (first-order lag, ~1 s sample and hold, noise), as in
                   the proving ground's logger
observation        built by the environment's own compiled functions
                   (``clutch_gym.envs.core._observe`` / ``_phase`` / ``_check_request`` /
                   ``env_reset_one``) from a state row holding the *measured* values: the
                   layout, set-points (``scenarios.setpoints``), phases and previous actions
                   are the env's; the action maps back through :func:`commands`, the env's
                   mapping with the env's temperature-blind TCU inverse (``tcu``)
metrics            from the truth (not the sensors), with the env's definitions: the env's
                   phase rule on the true speeds, jerk of the true vehicle speed per control
                   period, stall below the stall speed, tracking error against the env's
                   set-points
recording          ``proving_ground.campaign._recording_columns`` / ``_sidecar``: the logger's
                   stamps with jitter, delayed torque channel, resolutions; the documented
                   format (``clutch_gym.recordings``), with the TCU's torque request
                   (``T_e_req_Nm``, logged as sent) beside the ECU's torque
=================  ============================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from clutch_gym import layout as L
from clutch_gym import plant as P
from clutch_gym.diagnose.proving_ground import campaign as CP
from clutch_gym.diagnose.proving_ground import driver as DR
from clutch_gym.diagnose.proving_ground import effects as FX
from clutch_gym.diagnose.proving_ground import loop as LP
from clutch_gym.diagnose.proving_ground import sensors as S
from clutch_gym.diagnose.proving_ground import truth as T
from clutch_gym.diagnose.proving_ground.truth import njit
from clutch_gym.envs import core as C
from clutch_gym.params import ClutchParams, load_params, pack
from clutch_gym.physics.cushion import kiss_point_mm
from clutch_gym.physics.engine import delivered_torque
from clutch_gym.physics.friction import shift_fade_table, shifted_fade_temperatures
from clutch_gym.physics.thermal import implied_ambient_C
from clutch_gym.scenarios import ramp_origin, upshift_request_time
from clutch_gym.tcu import nominal_torque

TICK_STEPS = 10                 # 1 ms truth steps per 10 ms control period
WHEEL_TEETH = 48                # wheel-speed (ABS) sensor
HIST = 256                      # 1 ms command history (dead times up to 0.25 s)
MANOEUVRE = "launch_upshift"

_ENGINE = ClutchParams().engine
#: What every car here has and the vehicle simulator's defaults do not (not a concealed
#: effect: the oracle's file states it). The car's recordings log the TCU's torque request
#: beside the ECU's torque, so the diagnosis identifies it
#: (:mod:`clutch_gym.diagnose.engine_response`) and the corrected file carries what it found
ENGINE_DIFFERENCE = (
    f"the car's engine answers a torque request at once (its ECU's rate limit only); the "
    f"vehicle simulator's has a {1e3 * _ENGINE.torque_delay_s:.0f} ms transport delay and a "
    f"{1e3 * _ENGINE.torque_lag_rise_s:.0f} / {1e3 * _ENGINE.torque_lag_fall_s:.0f} ms "
    f"manifold lag")
#: What no diagnosis of the car's recordings can find (sentences; none since the recordings
#: log the torque request, which made the engine's timing identifiable)
UNDIAGNOSABLE: tuple[str, ...] = ()

#: The concealed campaign of the sim-to-real loop: realistic sizes (issue 13).
DEFAULT_EFFECTS: tuple[dict, ...] = (
    {"name": "fade_onset_earlier", "family": "friction_fade",
     "form": "the nominal fade table 30 C earlier (friction.fade_temperature_C - 30 C)",
     "params": {"shift_C": 30.0}},
    {"name": "actuator_dead_time", "family": "actuator_dynamics",
     "form": "the bearing command reaches the actuator 25 ms late",
     "params": {"dead_time_s": 0.025}},
    {"name": "ecu_torque_bias", "family": "engine_torque_error",
     "form": "the crank delivers 1.02 x the ECU's torque",
     "params": {"gain": 1.02}},
    {"name": "softer_halfshaft", "family": "driveline_compliance",
     "form": "the half-shafts as one torsional shaft at the wheels, 8190 N m/rad (the "
             "simulator's 14000 less 41 %; locked-1st mode 2.8 Hz), 52 N m s/rad",
     "params": {"k_Nm_rad": 8190.0, "damping_Nms_rad": 52.0}},
)


# --------------------------------------------------------------------------------------
# The compiled 10 ms advance
# --------------------------------------------------------------------------------------


@njit
def advance_period(y, d, pvw, ev, dy, k1, k2, k3, k4, ytmp, xhist, hist_n, dead_steps,
                   x_cmd, t0, e_times, e_pos, e_meta, c_times, c_pos, c_meta, w_times, w_pos,
                   w_meta, w_angle):
    """Advance the truth one control period (TICK_STEPS 1 ms steps) from time t0 with the
    bearing command ``x_cmd`` (delayed ``dead_steps`` ms through the history ``xhist``) and
    the crank torque target / target gear already in ``d``; tooth edges registered; the
    period's thermal step at its end. Returns False if a state went non-finite."""
    h = T.STEP_S
    for j in range(TICK_STEPS):
        n = int(hist_n[0])
        xhist[n % HIST] = x_cmd
        hist_n[0] = n + 1
        d[T.D_XREF] = xhist[(n - dead_steps) % HIST]
        t = t0 + j * h
        th_c0 = y[T.Y_THC]
        ww0 = y[T.Y_WW]
        T.step(y, d, pvw, ev, dy, k1, k2, k3, k4, ytmp)
        S.wheel_advance(e_times, e_pos, e_meta, y[T.Y_THE], t, h)
        S.wheel_advance(c_times, c_pos, c_meta, c_meta[S.M_S] + abs(y[T.Y_THC] - th_c0), t, h)
        w_angle[0] += 0.5 * abs(ww0 + y[T.Y_WW]) * h
        S.wheel_advance(w_times, w_pos, w_meta, w_angle[0], t, h)
        if not (math.isfinite(y[T.Y_WE]) and math.isfinite(y[T.Y_WC])):
            return False
    T.thermal_tick(y, d, pvw, ev, TICK_STEPS * h)
    return True


# --------------------------------------------------------------------------------------
# The env's action semantics
# --------------------------------------------------------------------------------------


def commands(action, pv_env: np.ndarray, pv_tcu: np.ndarray, position_mode: bool):
    """(engine torque request [N m], bearing command [mm], clutch torque request [N m] or NaN)
    for an action in [-1, 1]^2: the env's own mapping
    (:func:`clutch_gym.envs.core.action_commands`), with the car's TCU calibration
    ``pv_tcu``."""
    t_e, x_ref, t_fc = C.action_commands(float(action[0]), float(action[1]), pv_env, pv_tcu,
                                         bool(position_mode))
    return float(t_e), float(x_ref), float(t_fc)


# --------------------------------------------------------------------------------------
# Effects
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CarEffects:
    """What the real car hides: the truth's effect vector pieces and the adapter's own."""

    fade_shift_C: float = 0.0
    dead_time_s: float = 0.0
    ecu_gain: float = 1.0
    shaft: tuple = ()                   # (k [N m/rad], c [N m s/rad]) of a softer shaft
    proving_ground: tuple = ()          # (name, size) pairs of proving_ground.effects

    @classmethod
    def from_list(cls, effects) -> CarEffects:
        kw: dict = {"proving_ground": []}
        for e in effects:
            name, prm = e["name"], e.get("params", {})
            if name == "fade_onset_earlier":
                kw["fade_shift_C"] = float(prm["shift_C"])
            elif name == "actuator_dead_time":
                kw["dead_time_s"] = float(prm["dead_time_s"])
            elif name == "ecu_torque_bias":
                kw["ecu_gain"] = float(prm["gain"])
            elif name == "softer_halfshaft":
                kw["shaft"] = (float(prm["k_Nm_rad"]), float(prm["damping_Nms_rad"]))
            elif name in FX.EFFECTS:
                kw["proving_ground"].append((name, float(prm.get("size", 0.6))))
            else:
                raise ValueError(f"unknown real-car effect {name!r}; known: "
                                 f"fade_onset_earlier, actuator_dead_time, ecu_torque_bias, "
                                 f"softer_halfshaft, {', '.join(FX.EFFECTS)}")
        if not 0.0 <= kw.get("dead_time_s", 0.0) <= (HIST - TICK_STEPS - 1) * T.STEP_S:
            raise ValueError(f"actuator dead time {kw['dead_time_s']} s outside [0, "
                             f"{(HIST - TICK_STEPS - 1) * T.STEP_S:g}] s")
        kw["proving_ground"] = tuple(kw["proving_ground"])
        return cls(**kw)

    def vector(self, ripple_phase: float = 0.0) -> np.ndarray:
        ev = FX.effect_vector(FX.resolve(self.proving_ground), self.ecu_gain, ripple_phase)
        if self.shaft:
            # the truth's drive-shaft body (halfshaft_joint_friction's, without its joint
            # friction): a linear spring and damper at the wheels
            ev[T.E_SHAFT_K], ev[T.E_SHAFT_C] = self.shaft
        return ev

    def truth_row(self, pv: np.ndarray, ev: np.ndarray) -> np.ndarray:
        """The truth's parameter row: the run's nominal row, payload effects, fade shift."""
        pvw = T.working_params(pv, ev)
        if self.fade_shift_C:
            shift_fade_table(pvw, self.fade_shift_C)
        return pvw

    def oracle_params(self, base: ClutchParams) -> tuple[ClutchParams, list[str]]:
        """The simulator's parameter file ``base`` with the concealed campaign written where
        the file has a field for it: the most a diagnosis could hand the re-design (the
        sim-to-real loop's "oracle" stage). Returns the parameters and what the file cannot
        state (sentences); the fields written are the ones the diagnosis' own modules write
        (``fade_shift``, the input alignment's dead time, ``engine_torque_gain_offset``,
        ``drive_shaft``)."""
        friction, actuator, engine, compliance = {}, {}, {}, {}
        # the car's engine is the proving ground's ECU (driver._ecu): the torque request
        # reaches the crank inside its envelope and rate limit at once, with none of the
        # vehicle simulator's transport delay and manifold lag; the file can say so. Not a
        # concealed effect (every car here has it); the diagnosis identifies it from the
        # logged torque request (diagnose.engine_response)
        engine.update(torque_delay_s=0.0, torque_lag_rise_s=0.0, torque_lag_fall_s=0.0)
        if self.fade_shift_C:
            friction["fade_temperature_C"] = shifted_fade_temperatures(
                base.friction.fade_temperature_C, self.fade_shift_C)
        if self.dead_time_s:
            # the adapter's dead time is the car's whole command-to-bearing delay (the
            # truth's actuator has none of its own), as the file's dead_time_s is
            actuator["dead_time_s"] = self.dead_time_s
        if self.ecu_gain != 1.0:
            engine["delivered_torque_gain"] = self.ecu_gain
        not_stated = ["the truth plant's own structure: Karnopp stick/slip, its synchroniser "
                      "and thermal network, the tooth-wheel sensor chain; each run's mass "
                      "and grade (per-run tolerances, not campaign physics)"]
        if self.shaft:
            compliance.update(halfshaft_stiffness_Nm_rad=self.shaft[0],
                              halfshaft_damping_Nms_rad=self.shaft[1],
                              damper_stage1_angle_rad=0.0)
            not_stated.append("the car has no clutch damper (its disc is rigid on the primary "
                              "shaft); the file's drive-stage damper stays in series with the "
                              "half-shafts")
        for name, size in self.proving_ground:
            not_stated.append(f"{name} (size {size:g}): {FX.EFFECTS[name].form}, a "
                              f"proving-ground effect in a form the file has no field for")
        changes = {k: v for k, v in (("friction", friction), ("actuator", actuator),
                                     ("engine", engine), ("compliance", compliance)) if v}
        return base.replace(**changes), not_stated

    def details(self) -> list[dict]:
        """Every effect with its physical parameters (for sim2real.json)."""
        out = []
        if self.fade_shift_C:
            out.append({"name": "fade_onset_earlier", "family": "friction_fade",
                        "in_library": True,
                        "params": {"shift_C": self.fade_shift_C}})
        if self.dead_time_s:
            out.append({"name": "actuator_dead_time", "family": "actuator_dynamics",
                        "in_library": True, "params": {"dead_time_s": self.dead_time_s}})
        if self.ecu_gain != 1.0:
            out.append({"name": "ecu_torque_bias", "family": "engine_torque_error",
                        "in_library": True, "params": {"gain": self.ecu_gain}})
        if self.shaft:
            out.append({"name": "softer_halfshaft", "family": "driveline_compliance",
                        "in_library": True, "params": {"k_Nm_rad": self.shaft[0],
                                                       "damping_Nms_rad": self.shaft[1]}})
        for name, size in self.proving_ground:
            spec = FX.EFFECTS[name]
            out.append({"name": name, "family": spec.family, "in_library": spec.in_library,
                        "size": size, "params": spec.parameters(size), "form": spec.form})
        return out


# --------------------------------------------------------------------------------------
# One drive
# --------------------------------------------------------------------------------------


@dataclass
class Drive:
    """A closed-loop drive of the real car: metrics, truth trajectory, recording."""

    name: str
    metrics: dict
    trajectory: np.ndarray      # (ticks + 1, len(TRAJECTORY)) truth + set-points
    observations: np.ndarray    # (ticks, n_obs) what the controller saw
    actions: np.ndarray         # (ticks, 2)
    columns: dict               # recording columns (documented format)
    sidecar: dict
    run: dict = field(default_factory=dict)    # temperatures, mass, grade, seed


#: Columns of Drive.trajectory
TRAJECTORY = ("time", "omega_e", "omega_c", "omega_e_sp", "omega_c_sp", "omega_w", "gear",
              "x_to", "x_to_ref", "T_e", "theta_cm")


def tracking_rmse(we, wc, we_sp, wc_sp, keep=None) -> float:
    """RMS over the samples (those where ``keep`` is True, default all) and both speeds of
    the set-point error, rad/s."""
    we, wc, we_sp, wc_sp = (np.asarray(v, dtype=float) for v in (we, wc, we_sp, wc_sp))
    if keep is not None:
        keep = np.asarray(keep, dtype=bool)
        we, wc, we_sp, wc_sp = we[keep], wc[keep], we_sp[keep], wc_sp[keep]
    e = np.concatenate([we - we_sp, wc - wc_sp])
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def outside_gear_change(time_s, gear, request_time_s: float) -> np.ndarray:
    """True for the samples outside the gear change: before the upshift request, and from the
    first sample in 2nd gear after it. In between the clutch is open and the gearbox sets the
    speeds: the clutch-speed set-point steps to 2nd gear's at the request while the shaft
    turns with 1st until gear-out, an error no clutch controller can act on (on the real car
    it is most of ``tracking_rmse_rad_s``: about 70 rad/s RMS for 0.45 s)."""
    time_s, gear = np.asarray(time_s, dtype=float), np.asarray(gear)
    after = time_s >= request_time_s
    in_second = after & (np.round(gear) == 2)
    start = int(np.argmax(in_second)) if in_second.any() else len(time_s)
    keep = ~after
    keep[start:] = True
    return keep


def tracking_metrics(time_s, we, wc, we_sp, wc_sp, gear, request_time_s: float) -> dict:
    """``tracking_rmse_rad_s`` over the whole drive and
    ``tracking_rmse_outside_gear_change_rad_s`` (:func:`outside_gear_change`), rad/s."""
    keep = outside_gear_change(time_s, gear, request_time_s)
    return {"tracking_rmse_rad_s": tracking_rmse(we, wc, we_sp, wc_sp),
            "tracking_rmse_outside_gear_change_rad_s": tracking_rmse(we, wc, we_sp, wc_sp,
                                                                     keep=keep)}


class RealCar:
    """The proving-ground truth with concealed ``effects`` (list of dicts as in
    :data:`DEFAULT_EFFECTS`), its campaign noise drawn from ``seed``."""

    def __init__(self, effects=DEFAULT_EFFECTS, seed: int = 0,
                 params: ClutchParams | None = None):
        self.effects = CarEffects.from_list(effects)
        self.params = load_params(params)       # the car's nominal data sheet (vehicle.toml)
        self.pv0 = pack(self.params)
        self.seed = int(seed)
        self.camp = CP._campaign(self.seed, True)
        self.camp["ecu_bias"] = self.effects.ecu_gain - 1.0
        self.dead_steps = int(round(self.effects.dead_time_s / T.STEP_S))

    def drive(self, controller, theta_cm: float, theta_cs: float, mass_kg: float | None = None,
              road_grade_rad: float = 0.0, tcu_params: ClutchParams | None = None,
              seed: int = 0, name: str = "drive", max_steps: int | None = None) -> Drive:
        """Drive the launch + upshift with ``controller`` (``reset`` / ``act``) from the
        temperature pair (theta_cm, theta_cs) [C]; the car's true mass and grade.
        ``tcu_params``: the parameters whose temperature-blind TCU map inverts the torque
        requests (the controller's design model; default the car's data sheet)."""
        import clutch_gym

        p = self.params
        pv_env = self.pv0
        pv_tcu = self.pv0 if tcu_params is None else pack(load_params(tcu_params))
        position_mode = getattr(controller, "action_mode", "torque") == "position"
        n_obs = C.N_OBS_BASE + (2 if getattr(controller, "observe_temperature", False) else 0)
        if max_steps is None:
            max_steps = clutch_gym.ENV_IDS["ClutchGym/LaunchUpshift-v0"][1]
        rng = np.random.default_rng([self.seed, 77, int(seed)])
        sigma = self.camp["speed_noise_rad_s"]
        theta_a = float(implied_ambient_C(theta_cm, theta_cs, pv_env))
        pv = pv_env.copy()
        pv[L.VEHICLE_MASS_KG] = p.vehicle.mass_kg if mass_kg is None else float(mass_kg)
        pv[L.VEHICLE_ROAD_GRADE_RAD] = float(road_grade_rad)
        ev = self.effects.vector(float(rng.uniform(0.0, 2.0 * math.pi)))
        pvw = self.effects.truth_row(pv, ev)
        dt = p.scenario.control_period_s

        # ---- the env's bookkeeping row and first observation (measured state row)
        sm = np.zeros(P.N_STATE)
        m = np.zeros(C.N_ENV)
        obs = np.zeros(len(C.OBS_NAMES))
        idle = p.engine.idle_speed_rad_s
        request_time = upshift_request_time(MANOEUVRE, p.scenario)
        C.env_reset_one(sm, pv_env, m, obs, False, idle, theta_cm, theta_cs, theta_a,
                        request_time, ramp_origin(MANOEUVRE, pv_env), 2, position_mode,
                        P.VEHICLE)
        # the truth's own bookkeeping row: the env's episode metrics on the true state
        st = sm.copy()
        mt = m.copy()
        # ---- the truth at the env's launch start: idle, at rest in 1st, bearing at the
        # TCU's (cold) kiss point, engine torque balancing its damping
        x0 = float(kiss_point_mm(pv_tcu[L.TCU_CALIBRATION_TEMPERATURE_C], pv_tcu))
        t_ecu = float(pv_env[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * idle)
        y = np.zeros(T.N_Y)
        d = np.zeros(T.N_D)
        work = [np.zeros(T.N_Y) for _ in range(6)]
        y[T.Y_WE] = idle
        y[T.Y_THE] = rng.uniform(0.0, 2.0 * math.pi)
        y[T.Y_THC] = rng.uniform(0.0, 2.0 * math.pi)
        d[T.D_GEAR] = 1.0
        d[T.D_TARGET] = 1.0
        d[T.D_DIR] = 1.0
        d[T.D_XA] = x0
        d[T.D_XREF] = x0
        d[T.D_THCM] = theta_cm
        d[T.D_THCS] = theta_cs
        d[T.D_THA] = theta_a
        d[T.D_THK] = theta_cm
        d[T.D_A0] = pvw[L.CUSHION_PROGRESSIVITY]
        for k in (T.D_FIRST_STICK_T, T.D_GEAR_OUT_T, T.D_GEAR_IN_T, T.D_FORCE_OUT_T,
                  T.D_FORCE_IN_T):
            d[k] = np.nan
        d[T.D_PREV_SLIP] = y[T.Y_WE]
        T.update_held(d, pvw, ev, 0.0)
        d[T.D_TCRANK] = d[T.D_TTARGET] = ev[T.E_ECU_GAIN] * ev[T.E_ENG_GAIN] * float(
            delivered_torque(t_ecu, pvw))
        d[T.D_TFC] = d[T.D_TCRANK]
        d[T.D_PEDAL] = 1.0
        xhist = np.full(HIST, x0)
        hist_n = np.zeros(1)
        # ---- sensors
        wheels = []
        for teeth, missing, s0, w0 in ((S.ENGINE_TEETH, S.ENGINE_MISSING, y[T.Y_THE], idle),
                                       (S.CLUTCH_TEETH, 0, y[T.Y_THC], 0.0),
                                       (WHEEL_TEETH, 0, rng.uniform(0, 2 * math.pi), 0.0)):
            buf = (np.zeros(S.NB), np.zeros(S.NB), np.zeros(5))
            S.wheel_init(*buf, teeth, missing, s0, w0, 0.0)
            wheels.append(buf)
        w_angle = np.array([wheels[2][2][S.M_S]])
        gain_e = 1.0 + ev[T.E_SENS_E]
        # ---- the ECU (driver._ecu with the pedal floored) and the TCU's thermal estimate
        ts = np.zeros(DR.N_T)
        ts[DR.T_TECU] = t_ecu
        ts[DR.T_GOV_I] = t_ecu
        tau_th = self.camp["temperature_lag_s"]
        period_th = self.camp["temperature_update_s"]
        a_filt = 1.0 - math.exp(-dt / tau_th)
        f_cm = theta_cm + float(np.clip(rng.normal(0.0, 3.0), -6.0, 6.0))
        f_cs = theta_cs + float(np.clip(rng.normal(0.0, 3.0), -6.0, 6.0))
        est0 = round(f_cm, 1)
        held = [round(f_cm, 1), round(f_cs, 1)]
        next_update = float(rng.uniform(0.0, period_th))

        controller.reset(seed)
        rows, traj, observations, actions, requests = [], [], [], [], []
        t_ecu_seen = t_ecu           # the ECU torque the TCU got over CAN (last task's)
        r_w = p.vehicle.wheel_radius_m
        stall = p.engine.stall_speed_rad_s
        prev_ww = 0.0
        stalled = success = False
        t_fc_ref = 0.0
        we_m = wc_m = ww_m = 0.0
        for k in range(max_steps + 1):
            t = k * dt
            # ---- sensors at the task instant
            we_m = S.reading(gain_e * S.wheel_read(*wheels[0], t), sigma * rng.standard_normal())
            wc_m = S.reading(S.wheel_read(*wheels[1], t), sigma * rng.standard_normal())
            ww_m = S.reading(S.wheel_read(*wheels[2], t), sigma * rng.standard_normal())
            x_meas = float(S.position_reading(np.array([d[T.D_XA]]), rng)[0])
            if k > 0:
                f_cm += (d[T.D_THCM] - f_cm) * a_filt
                f_cs += (d[T.D_THCS] - f_cs) * a_filt
            if t >= next_update - 1e-9:
                held = [round(f_cm + S.TEMPERATURE_NOISE_C * rng.standard_normal(), 1),
                        round(f_cs + S.TEMPERATURE_NOISE_C * rng.standard_normal(), 1)]
                next_update += period_th
            # ---- the env's observation from the measured state row
            sm[P.OMEGA_E], sm[P.OMEGA_C], sm[P.OMEGA_W] = we_m, wc_m, ww_m
            sm[P.X_TO] = x_meas
            sm[P.T_E] = t_ecu_seen
            sm[P.GEAR] = d[T.D_GEAR]
            sm[P.TIME] = t
            sm[P.THETA_CM], sm[P.THETA_CS] = held
            C._check_request(sm, m)
            phase = C._phase(sm, pv_env)
            if phase != int(m[C.M_PHASE]):
                m[C.M_PHASE] = phase
                m[C.M_PHASE_START] = t
            C._observe(sm, pv_env, m, obs)
            # ---- the truth's metrics (the env's definitions on the true speeds)
            we, wc, ww = y[T.Y_WE], y[T.Y_WC], y[T.Y_WW]
            gear = int(d[T.D_GEAR])
            traj.append((t, we, wc, m[C.M_OMEGA_E_SP], m[C.M_OMEGA_C_SP], ww, gear, d[T.D_XA],
                         d[T.D_XREF], t_ecu, d[T.D_THCM]))
            if k > 0:
                st[P.OMEGA_E], st[P.OMEGA_C], st[P.OMEGA_W] = we, wc, ww
                st[P.GEAR], st[P.TARGET_GEAR] = gear, d[T.D_TARGET]
                st[P.TIME] = t
                st[P.ACCEL] = r_w * (ww - prev_ww) / dt      # the plant's definition
                st[P.GEAR_OUT_TIME] = d[T.D_GEAR_OUT_T]
                success = bool(C.track_episode(st, pv_env, mt)[1])
                stalled = we < stall
            prev_ww = ww
            if stalled or success or k == max_steps:
                break
            # ---- the controller's task
            o = obs[:n_obs].astype(np.float32)
            info = {"time_s": t, "phase": int(m[C.M_PHASE])}
            a = np.asarray(controller.act(o, info), dtype=np.float64).reshape(2)
            if not np.all(np.abs(a) <= 1.0):
                raise ValueError(f"{getattr(controller, 'name', 'controller')}: action {a} "
                                 f"outside [-1, 1]^2 at t = {t:.2f} s")
            observations.append(o)
            actions.append(a)
            m[C.M_PREV_ACTION_ENGINE], m[C.M_PREV_ACTION_CLUTCH] = a
            t_req, x_cmd, t_fc_ref = commands(a, pv_env, pv_tcu, position_mode)
            if math.isnan(t_fc_ref):
                t_fc_ref = float(nominal_torque(x_cmd, pv_tcu))
            requests.append(t_req)
            t_ecu = float(DR._ecu(ts, 1.0, we_m, t_req, pv_env))
            d[T.D_TTARGET] = ev[T.E_ECU_GAIN] * ev[T.E_ENG_GAIN] * float(
                delivered_torque(t_ecu, pvw))
            d[T.D_TARGET] = sm[P.TARGET_GEAR]
            # ---- a logger row at the task instant (commands now in force)
            r = np.zeros(LP.N_R)
            r[LP.R_T] = t
            r[LP.R_WE_M], r[LP.R_WC_M] = we_m, wc_m
            r[LP.R_WE], r[LP.R_WC], r[LP.R_WW] = we, wc, ww
            r[LP.R_XA] = d[T.D_XA]
            r[LP.R_XREF] = x_cmd
            r[LP.R_GEAR] = gear
            r[LP.R_TECU] = t_ecu
            r[LP.R_TFCREF] = t_fc_ref
            r[LP.R_THCM_EST], r[LP.R_THCS_EST] = held
            r[LP.R_THCM], r[LP.R_THCS] = d[T.D_THCM], d[T.D_THCS]
            r[LP.R_STUCK] = d[T.D_STUCK]
            rows.append(r)
            t_ecu_seen = t_ecu
            ok = advance_period(y, d, pvw, ev, *work, xhist, hist_n, self.dead_steps, x_cmd,
                                t, *wheels[0], *wheels[1], *wheels[2], w_angle)
            if not ok:
                raise FloatingPointError(f"{name}: the truth went non-finite at t = {t:.3f} s")
        traj = np.array(traj)
        launch_t, upshift_t = mt[C.M_LAUNCH_ENGAGED_TIME], mt[C.M_UPSHIFT_TIME]
        jerk_time = mt[C.M_JERK_TIME]
        metrics = {
            "launch_engaged": not math.isnan(launch_t),
            "launch_time_s": None if math.isnan(launch_t) else float(launch_t),
            "upshift_time_s": None if math.isnan(upshift_t) else float(upshift_t),
            "jerk_rms_m_s3": (math.sqrt(mt[C.M_JERK_SQ_INTEGRAL] / jerk_time) if jerk_time > 0
                              else 0.0),
            "stalled": bool(stalled),
            "success": bool(success),
            **tracking_metrics(*traj[1:, :5].T, traj[1:, TRAJECTORY.index("gear")],
                               request_time),
            "episode_time_s": float(traj[-1, 0]),
            "max_theta_cm_C": float(np.max(traj[:, 10])),
        }
        rows = np.array(rows)
        camp = dict(self.camp, ambient_C=round(theta_a, 1))
        man = {"log_seed": [self.seed, 78, int(seed)], "t_ecu0": float(rows[0, LP.R_TECU]),
               "manoeuvre": MANOEUVRE, "theta_cm_estimate0_C": est0}
        columns = CP._recording_columns(man, rows, camp, dt, True, True)
        # the TCU's torque request, logged as it is sent (the logger sits on the TCU's bus;
        # the ECU's torque comes back torque_delay_samples later), at the CAN torque quantum
        columns["T_e_req_Nm"] = S.resolution(np.array(requests), S.TORQUE_QUANTUM_NM)
        sidecar = CP._sidecar(man, camp, True)
        sidecar["known"] = {"mass_kg": p.vehicle.mass_kg, "road_grade_rad": 0.0}
        return Drive(name=name, metrics=metrics, trajectory=traj,
                     observations=np.array(observations), actions=np.array(actions),
                     columns=columns, sidecar=sidecar,
                     run={"theta_cm": theta_cm, "theta_cs": theta_cs, "theta_a": theta_a,
                          "mass_kg": float(pv[L.VEHICLE_MASS_KG]),
                          "road_grade_rad": float(road_grade_rad), "seed": int(seed)})


def write_drive(drive: Drive, folder, vehicle_toml, fmt: str = "csv"):
    """Write ``drive`` as ``folder/<name>.<fmt>`` + sidecar (``vehicle_toml`` its params)."""
    from pathlib import Path

    from clutch_gym.recordings import Recording, write_recording

    folder = Path(folder)
    side = {k: v for k, v in drive.sidecar.items() if k != "params"}
    rec = Recording(name=drive.name, path=None, sidecar=side, params_path=Path(vehicle_toml),
                    **drive.columns)
    path = folder / f"{drive.name}.{fmt}"
    write_recording(rec, path, fmt=fmt)
    return path
