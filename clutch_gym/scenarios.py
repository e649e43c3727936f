"""Manoeuvres, their set-point trajectories and the per-episode randomisation.

Three manoeuvres (paper §IX):

* ``launch``: engine at idle, vehicle at rest in 1st, clutch at the TCU's kiss point; the task
  is to close the clutch to lock-up.
* ``upshift``: 1st gear engaged at ``scenario.upshift_start_speed_rad_s``; 1st -> 2nd requested
  after ``UPSHIFT_LEAD_S``: open the clutch, the gearbox synchronises once it is open, close
  again to lock-up in 2nd.
* ``launch_upshift``: the paper's manoeuvre, launch then the upshift requested at
  ``scenario.upshift_request_s`` (6 s).

Temperatures are either fixed, one of the paper's four pairs by name or any (theta_cm,
theta_cs) tuple, or drawn per episode: theta_cm and the ambient theta_a uniformly from their
ranges, and theta_cs the steady state of eq. (1) for that pair, so every sample is physically
consistent. The ambient of a fixed pair is the one that makes the pair a steady state of
eq. (1) (:func:`clutch_gym.physics.thermal.implied_ambient_C`), so it stays as imposed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from clutch_gym import layout as L
from clutch_gym._jit import njit

#: The paper's temperature pairs (theta_cm, theta_cs) in C, §V and §IX.
PAPER_TEMPERATURES: dict[str, tuple[float, float]] = {
    "80_80": (80.0, 80.0),
    "144_110": (144.0, 110.0),
    "275_213": (275.0, 213.0),
    "350_250": (350.0, 250.0),
}

MANOEUVRES = ("launch", "upshift", "launch_upshift")
#: Engaged time in 1st before the upshift request of the ``upshift`` manoeuvre, s.
UPSHIFT_LEAD_S = 0.2


@dataclass(frozen=True)
class TemperatureRange:
    """Per-episode temperature sampling: theta_cm ~ U(theta_cm_C), theta_a ~ U(theta_a_C).

    theta_cs is the eq. (1) steady state of the sampled pair. The defaults cover the paper's
    pairs: theta_cm 80-350 C, and ambients 0-80 C (the pairs imply 0, 25, 58 and 80 C).
    """

    theta_cm_C: tuple[float, float] = (80.0, 350.0)
    theta_a_C: tuple[float, float] = (0.0, 80.0)

    def __post_init__(self):
        for name in ("theta_cm_C", "theta_a_C"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise ValueError(f"TemperatureRange.{name} must be a finite (low, high) with "
                                 f"low <= high, got {(lo, hi)}")
            if lo <= -273.15:
                raise ValueError(f"TemperatureRange.{name} low = {lo} C is below absolute zero")


@dataclass(frozen=True)
class VehicleRandomization:
    """Optional per-episode spread of vehicle parameters; ``None`` keeps the parameter file's.

    Each field is a (low, high) range drawn uniformly once per episode (per row of the vector
    env, from that row's generator, in the order of the fields below):

    * mass_kg: vehicle mass range; road_grade_rad: grade range (positive uphill);
      friction_scale: multiplier on mu (vehicle-to-vehicle facing spread);
    * actuator_dead_time_s: ``actuator.dead_time_s`` (TCU-to-actuator transport delay, s);
    * engine_torque_lag_rise_s: ``engine.torque_lag_rise_s`` (manifold lag of a torque
      increase, s); these two act at vehicle fidelity only (the paper plant has neither);
    * sensor_noise_rad_s: the std of the Gaussian speed-sensor noise of the episode, rad/s
      (replaces the speed part of the env's ``sensor_noise``, which must then be 0).

    The robustness matrix (``clutch_gym.eval.robustness``) varies the same quantities.
    """

    mass_kg: tuple[float, float] | None = None
    road_grade_rad: tuple[float, float] | None = None
    friction_scale: tuple[float, float] | None = None
    actuator_dead_time_s: tuple[float, float] | None = None
    engine_torque_lag_rise_s: tuple[float, float] | None = None
    sensor_noise_rad_s: tuple[float, float] | None = None

    def __post_init__(self):
        from clutch_gym.params import ActuatorParams, EngineParams, ParameterError

        def bound(cls, name):
            meta = cls.__dataclass_fields__[name].metadata
            return meta["lo"], meta["hi"], meta["lo_open"], meta["unit"]

        bounds = {"mass_kg": (0.0, math.inf, True, "kg"),
                  "road_grade_rad": (-0.3, 0.3, False, "rad"),
                  "friction_scale": (0.0, math.inf, True, "-"),
                  "actuator_dead_time_s": bound(ActuatorParams, "dead_time_s"),
                  "engine_torque_lag_rise_s": bound(EngineParams, "torque_lag_rise_s"),
                  "sensor_noise_rad_s": (0.0, math.inf, False, "rad/s")}
        for name, (lo_ok, hi_ok, lo_open, unit) in bounds.items():
            span = getattr(self, name)
            if span is None:
                continue
            where = f"VehicleRandomization.{name} = {span!r}"
            try:
                lo, hi = (float(v) for v in span)
            except (TypeError, ValueError):
                raise ParameterError(f"{where} must be a (low, high) pair of numbers [{unit}]"
                                     ) from None
            lo_ok = -math.inf if lo_ok is None else lo_ok
            hi_ok = math.inf if hi_ok is None else hi_ok
            if not (math.isfinite(lo) and math.isfinite(hi)) or not (lo <= hi) or (
                    lo < lo_ok or hi > hi_ok or (lo_open and lo <= lo_ok)):
                inside = f"({lo_ok}, {hi_ok})" if lo_open else f"[{lo_ok}, {hi_ok}]"
                raise ParameterError(f"{where} must be finite (low, high) with low <= high "
                                     f"inside {inside} {unit}")

    #: fields drawn into packed parameter columns, in draw order (layout names)
    _COLUMNS = {"mass_kg": "VEHICLE_MASS_KG", "road_grade_rad": "VEHICLE_ROAD_GRADE_RAD",
                "friction_scale": "FRICTION_SCALE",
                "actuator_dead_time_s": "ACTUATOR_DEAD_TIME_S",
                "engine_torque_lag_rise_s": "ENGINE_TORQUE_LAG_RISE_S"}

    def apply(self, param_rows: np.ndarray, rng: np.random.Generator,
              noise_rows: np.ndarray | None = None) -> None:
        """Draw new values into the packed parameter rows, in place, and (if
        ``sensor_noise_rad_s`` is set) the speed-noise std of each row into ``noise_rows``
        (shape (n,), in place). Fields left None draw nothing, so the generator's stream is
        that of a randomisation without them."""
        n = param_rows.shape[0]
        for name, column in self._COLUMNS.items():
            span = getattr(self, name)
            if span is not None:
                param_rows[:, getattr(L, column)] = rng.uniform(span[0], span[1], n)
        span = self.sensor_noise_rad_s
        if span is not None:
            if noise_rows is None:
                raise ValueError("VehicleRandomization.apply: sensor_noise_rad_s is set, so "
                                 "noise_rows (one std per row) must be given")
            noise_rows[:] = rng.uniform(span[0], span[1], n)


def resolve_temperatures(temperatures) -> tuple[float, float] | TemperatureRange:
    """Normalise the ``temperatures`` argument of the environments.

    Accepts a paper pair name (``"275_213"``), a (theta_cm, theta_cs) tuple in C, a
    :class:`TemperatureRange`, a dict of its fields, or ``"random"`` for the default range.
    """
    if temperatures is None or (isinstance(temperatures, str) and temperatures == "random"):
        return TemperatureRange()
    if isinstance(temperatures, TemperatureRange):
        return temperatures
    if isinstance(temperatures, dict):
        try:
            return TemperatureRange(**{k: tuple(v) for k, v in temperatures.items()})
        except TypeError as exc:
            raise ValueError(f"temperatures dict: {exc}; fields are theta_cm_C, theta_a_C") \
                from None
    if isinstance(temperatures, str):
        if temperatures not in PAPER_TEMPERATURES:
            raise ValueError(f"temperatures = {temperatures!r} is not a paper pair; use one of "
                             f"{sorted(PAPER_TEMPERATURES)}, a (theta_cm, theta_cs) tuple, "
                             f"'random' or a TemperatureRange")
        return PAPER_TEMPERATURES[temperatures]
    try:
        theta_cm, theta_cs = (float(v) for v in temperatures)
    except (TypeError, ValueError):
        raise ValueError(f"temperatures must be a paper pair name, a (theta_cm, theta_cs) tuple "
                         f"or a TemperatureRange, got {temperatures!r}") from None
    for name, v in (("theta_cm", theta_cm), ("theta_cs", theta_cs)):
        if not math.isfinite(v) or v <= -273.15:
            raise ValueError(f"temperatures: {name} = {v} C is not a physical temperature")
    return theta_cm, theta_cs


def check_temperatures(spec, params) -> None:
    """Refuse temperatures the parameters cannot describe (issue 11).

    Every temperature the episode can start from (facing, cushion and the ambient a fixed
    pair implies through eq. 1) must be above absolute zero and inside the range the
    friction fade table covers (``friction.fade_temperature_C``: outside it the map is
    extrapolated flat, which no source supports). The message names the value and the bound.
    """
    from clutch_gym.params import ABSOLUTE_ZERO_C

    temps = params.friction.fade_temperature_C
    lo, hi = temps[0], temps[-1]
    th = params.thermal
    u, h = th.conductance_facing_cushion_W_K, th.conductance_cushion_air_W_K
    if isinstance(spec, TemperatureRange):
        checks = [("TemperatureRange.theta_cm_C", v) for v in spec.theta_cm_C]
        checks += [("TemperatureRange.theta_a_C", v) for v in spec.theta_a_C]
    else:
        theta_cm, theta_cs = spec
        ambient = ((u + h) * theta_cs - u * theta_cm) / h
        checks = [("theta_cm", theta_cm), ("theta_cs", theta_cs),
                  (f"the ambient the pair ({theta_cm:g}, {theta_cs:g}) implies by eq. (1)",
                   ambient)]
    for name, value in checks:
        if not value > ABSOLUTE_ZERO_C:
            raise ValueError(f"temperatures: {name} = {value:.1f} C is below absolute zero")
        if not lo <= value <= hi:
            raise ValueError(f"temperatures: {name} = {value:.1f} C lies outside the range "
                             f"the parameters describe, friction.fade_temperature_C "
                             f"[{lo:g}, {hi:g}] C")


def sample_temperatures(spec, n: int, rng: np.random.Generator, pv: np.ndarray):
    """(theta_cm, theta_cs, theta_a) arrays of length n for a resolved temperature spec."""
    from clutch_gym.physics.thermal import cushion_steady_state_C, implied_ambient_C

    if isinstance(spec, TemperatureRange):
        theta_cm = rng.uniform(*spec.theta_cm_C, n)
        theta_a = rng.uniform(*spec.theta_a_C, n)
        theta_cs = cushion_steady_state_C(theta_cm, theta_a, pv)
    else:
        theta_cm = np.full(n, spec[0])
        theta_cs = np.full(n, spec[1])
        theta_a = implied_ambient_C(theta_cm, theta_cs, pv)
    return theta_cm, theta_cs, theta_a


def upshift_request_time(manoeuvre: str, scenario) -> float:
    """When the 1st -> 2nd request comes, s (inf for the launch alone)."""
    if manoeuvre == "launch":
        return math.inf
    if manoeuvre == "upshift":
        return UPSHIFT_LEAD_S
    if manoeuvre == "launch_upshift":
        return scenario.upshift_request_s
    raise ValueError(f"manoeuvre must be one of {MANOEUVRES}, got {manoeuvre!r}")


@njit
def setpoints(t, ramp_origin, request_time, omega_e_request, omega_w_request, overshoot, pv):
    """Engine and clutch speed set-points (omega_e^sp, omega_c^sp) [rad/s] at time t [s].

    Before the upshift request (physics_params.md §4), with s = min((t - t0)/t_lock, 1):
        omega_e^sp = w_idle + (w_lock - w_idle) (t - t0) / t_lock
        omega_c^sp = omega_e^sp - w_idle (1 - s)^2 + overshoot s^2
    so the slip closes with zero slope (no lurch) at t_lock and both ramps continue together.
    ``ramp_origin`` t0 shifts the ramp so a manoeuvre that starts engaged sits on it.

    After the request at t_r, with s = min((t - t_r)/T_sh, 1) and the wheel speed held:
        omega_c^sp = r_2 omega_w(t_r)
        omega_e^sp = omega_c^sp + (omega_e(t_r) - omega_c^sp)(1 - s)^2 - overshoot s^2.

    ``overshoot`` (rad/s) lets a controller with an input-magnitude penalty aim past the
    meeting point; the environment's own set-points use 0.
    """
    w_idle = pv[L.ENGINE_IDLE_SPEED_RAD_S]
    t_lock = pv[L.SCENARIO_LAUNCH_LOCK_TIME_S]
    slope = (pv[L.SCENARIO_LAUNCH_LOCK_SPEED_RAD_S] - w_idle) / t_lock
    if t < request_time:
        tau = t - ramp_origin
        s = min(max(tau / t_lock, 0.0), 1.0)
        we_sp = w_idle + slope * tau
        wc_sp = we_sp - w_idle * (1.0 - s) ** 2 + overshoot * s * s
        return we_sp, wc_sp
    s = min(max((t - request_time) / pv[L.SCENARIO_UPSHIFT_DURATION_S], 0.0), 1.0)
    ratio_2 = pv[L.DRIVELINE_GEAR_RATIOS + 1] * pv[L.DRIVELINE_FINAL_DRIVE_RATIO]
    wc_sp = ratio_2 * omega_w_request
    we_sp = wc_sp + (omega_e_request - wc_sp) * (1.0 - s) ** 2 - overshoot * s * s
    return we_sp, wc_sp


def ramp_origin(manoeuvre: str, pv: np.ndarray) -> float:
    """t0 of :func:`setpoints`: 0 for a launch; for ``upshift`` the ramp passes the start
    speed at t = 0."""
    if manoeuvre != "upshift":
        return 0.0
    w_idle = pv[L.ENGINE_IDLE_SPEED_RAD_S]
    slope = (pv[L.SCENARIO_LAUNCH_LOCK_SPEED_RAD_S] - w_idle) / pv[L.SCENARIO_LAUNCH_LOCK_TIME_S]
    return -(pv[L.SCENARIO_UPSHIFT_START_SPEED_RAD_S] - w_idle) / slope
