"""Automated dry-clutch launch and 1st -> 2nd upshift with thermal effects.

## Description

A passenger car with an automated dry clutch (paper: Pisaturo, Senatore et al., "Influence
of the temperature on the dry-clutch engagement control in gear-shift manoeuvres"). The agent
commands the engine torque and the clutch; the clutch torque request goes through the TCU's
temperature-blind inversion and a first-order actuator, while the plant's clutch fades above
~250 C and kisses earlier when the cushion spring is hot. Temperatures are randomised per
episode (or fixed to one of the paper's pairs), so a policy must engage well without knowing
the clutch it drives.

| id                           | manoeuvre                                   | max steps |
|------------------------------|---------------------------------------------|-----------|
| `ClutchGym/Launch-v0`        | launch from idle in 1st to lock-up          | 500 (5 s) |
| `ClutchGym/Upshift-v0`       | engaged in 1st at 350 rad/s; upshift at 0.2 s | 300 (3 s) |
| `ClutchGym/LaunchUpshift-v0` | the paper's: launch, upshift request at 6 s | 1000 (10 s) |

## Fidelity

``fidelity="paper"`` (default) is the paper's plant: a rigid 2-DOF driveline (paper eq. 5-8),
an ideal engine (rate limited, eq. 13) and a first-order actuator; it reproduces the paper.
``fidelity="vehicle"`` drives a car instead, in the same compiled batched step
(:mod:`clutch_gym.plant`, parameters with unit and source in :mod:`clutch_gym.params`):

* torsional compliance (``compliance.*``): the clutch-disc damper (idle and drive stage,
  stop) in series with the half-shafts; first shuffle mode 3.5 Hz in 1st, 5.2 Hz in 2nd;
* engine dynamics (``engine.torque_delay_s``, ``torque_lag_rise_s``, ``torque_lag_fall_s``,
  ``idle_governor_*``): 30 ms transport delay, manifold lag of 100 ms rising and 30 ms
  falling, an idle governor (PI, up to 40 N m);
* actuator (``actuator.dead_time_s``, ``play_mm``, ``rate_limit_mm_s``): 10 ms dead time,
  0.05 mm play and an 80 mm/s rate limit before the first-order lag;
* synchroniser (``driveline.sync_torque_rise_s``, ``sync_engage_time_s``): after the fork's
  travel the cone torque builds with the fork force (50 ms, blocking phase); after
  synchronism the sleeve indexes through the blocker ring and the dog teeth mesh 15 ms
  later, whatever speed difference is left going into the compliance (clunk);
* facing heat (``thermal.facing_heat_share``): the facings heat by their share of the slip
  power (the rest goes to flywheel and pressure plate); ``thermal_dynamics`` is on by default;
* breakaway (``friction.breakaway_ratio``, both fidelities, 1 by default): static mu above
  kinetic at the stick test.

The model-based baselines keep the paper's 2-state model at either fidelity.

## Action Space

`Box(-1, 1, (2,), float32)`; values outside [-1, 1] raise ``ValueError`` (never clipped).

| index | meaning | mapping |
|-------|---------|---------|
| 0 | engine torque command | [-50, 250] N m (paper eq. 11); rate limited (eq. 13) |
| 1 | clutch, ``action_mode="torque"`` | torque request [0, 315] N m (eq. 12) -> TCU -> x_to_ref |
| 1 | clutch, ``action_mode="position"`` | x_to_ref over the stroke [0, 8] mm |

The engine torque moves at most 100 N m per step and stays inside the engine's full-load /
drag envelope at its current speed. In torque mode the request is inverted by the TCU with
mu_0 and the cold cushion curve, blind to temperature, like the paper's MPC output.

## Observation Space

`Box(float32)` of 14 elements, 16 with ``observe_temperature=True``. Its bounds are derived
from the parameters (:func:`clutch_gym.envs.core.observation_bounds`: the engine's
runaway speed, the grade, the stroke, the engine envelope, the fade table's temperatures,
...) and hold over an episode of the registered length; the vector env computes them the
same way for its ``max_episode_steps``.

| index | observation | unit |
|-------|-------------|------|
| 0 | engine speed omega_e | rad/s |
| 1 | clutch / primary-shaft speed omega_c | rad/s |
| 2 | slip omega_e - omega_c | rad/s |
| 3 | engine speed set-point omega_e^sp | rad/s |
| 4 | clutch speed set-point omega_c^sp | rad/s |
| 5 | vehicle speed | m/s |
| 6 | throwout-bearing position x_to (0 open) | mm |
| 7 | actuator reference x_to_ref | mm |
| 8 | delivered engine torque T_e | N m |
| 9, 10 | previous action (engine, clutch) | - |
| 11 | engaged gear (0 neutral, 1, 2) | - |
| 12 | phase: 0 launch slip, 1 engaged, 2 opening, 3 synchronising, 4 closing in 2nd | - |
| 13 | time in phase | s |
| 14 | facing temperature theta_cm (only with observe_temperature) | C |
| 15 | cushion-spring temperature theta_cs (only with observe_temperature) | C |

``sensor_noise`` adds Gaussian noise to the speeds (a number: std in rad/s) or, as a dict
``{"omega_rad_s", "x_to_mm", "theta_C"}``, to each group;
``vehicle_randomization={"sensor_noise_rad_s": (low, high)}`` draws the speeds' std per
episode instead.

## Rewards

Per step of dt = 0.01 s, with the weights of :class:`RewardWeights`:

| term | value |
|------|-------|
| time | -time_per_s * dt in every phase but "engaged" (launch, opening, synchronising, closing) |
| jerk | -jerk * j^2 * dt, j the vehicle jerk (change of acceleration per step), m/s^3 |
| lurch | -lurch * (d slip/dt)^2 at each lock-up, rad/s^2 (Dolcini's no-lurch condition) |
| friction energy | -friction_energy_per_kJ * energy dissipated in the clutch this step, kJ |
| constraints | -constraint_per_s * (number of violated constraints except stall) * dt |
| slip progress | +slip_progress_per_rad_s * (|slip| before - |slip| after the step) |
| tracking | -tracking_per_100rad_s * (set-point errors of both speeds) / 100 * dt |
| shift progress | +shift_progress * change of the shift stage (0 old, 1 neutral, 2 new gear) |

The slip- and shift-progress terms are potential-based shaping (they telescope over an
episode) toward engagement and through the gear change; the tracking term is the MPC's
objective. All three are off by default.
| stall | -stall once, when omega_e < 80 rad/s (terminates) |

## Starting State

Launch: engine at idle (100 rad/s), vehicle at rest in 1st, clutch at the TCU's kiss point.
Upshift: 1st gear locked at 350 rad/s, clutch closed. Temperatures (``temperatures``): a paper
pair by name (``"80_80"``, ``"144_110"``, ``"275_213"``, ``"350_250"``), a (theta_cm, theta_cs)
tuple, or a :class:`~clutch_gym.scenarios.TemperatureRange` (default: theta_cm 80-350 C,
ambient 0-80 C, theta_cs the steady state of eq. 1). Optional ``vehicle_randomization``
(:class:`~clutch_gym.scenarios.VehicleRandomization`, a (low, high) range per field, each
drawn uniformly per episode from the episode's generator, in this order; None keeps the
parameter file's value and draws nothing):

| field | what it sets | unit |
|-------|--------------|------|
| `mass_kg` | ``vehicle.mass_kg`` | kg |
| `road_grade_rad` | ``vehicle.road_grade_rad`` (positive uphill) | rad |
| `friction_scale` | ``friction.scale``, multiplier on mu | - |
| `actuator_dead_time_s` | ``actuator.dead_time_s`` (vehicle fidelity) | s |
| `engine_torque_lag_rise_s` | ``engine.torque_lag_rise_s`` (vehicle fidelity) | s |
| `sensor_noise_rad_s` | std of the speed-sensor noise (``sensor_noise``'s speed part: 0) | rad/s |

These are the robustness matrix's factors (``clutch-gym benchmark --matrix``); a range
outside the parameter's bounds raises ``ParameterError`` naming the field.

## Episode End

* **Termination**: the engine stalls (omega_e < 80 rad/s), or the manoeuvre's final gear has
  stayed engaged (|slip| < 1 rad/s) for ``scenario.engaged_hold_s`` (0.5 s).
* **Truncation**: ``max_episode_steps`` of the registration (table above).
* ``step()`` before the first ``reset()``, or after the episode terminated, raises
  ``gymnasium.error.ResetNeeded`` (as Gymnasium's OrderEnforcing wrapper does before the
  first reset); the vector env resets ended rows itself.

## Info

One flat schema (``clutch_gym.envs.core.INFO_SCHEMA``): the same keys at ``reset`` and at
every ``step``, numpy scalars of fixed dtypes (the vector envs: arrays of shape (N,), plus
Gymnasium's ``_key`` masks), never None and never NaN, so Minari's ``DataCollector(
record_infos=True)``, TorchRL's info readers and Tianshou's buffers (its trainer rejects
NaN and None) take it as it is. The metric keys hold the episode so far; at the last step
they are the episode's metrics.

| key | dtype | unit | meaning (at reset) |
|-----|-------|------|--------------------|
| `time_s` | float64 | s | plant time (0) |
| `phase` | int64 | - | phase as observation 12 |
| `cost` | float64 | - | number of violated constraints this step (0) |
| `T_fc_Nm` | float64 | N m | transmitted clutch torque |
| `theta_cm_C`, `theta_cs_C`, `theta_a_C` | float64 | C | facing, cushion, ambient now (the draw) |
| `constraint_stall`, `constraint_overspeed` | float64 | rad/s | below 80 / above 600 rad/s (0) |
| `constraint_clutch_speed` | float64 | rad/s | clutch speed below 0 (0) |
| `constraint_engine_torque` | float64 | N m | command the engine could not deliver (0) |
| `constraint_clutch_torque` | float64 | N m | clutch torque above 315 N m (0) |
| `engagement_time_s`, `upshift_time_s`, `shift_time_s` | float64 | s | **+inf until reached** |
| `jerk_rms_m_s3`, `jerk_peak_m_s3` | float64 | m/s^3 | vehicle jerk so far (0) |
| `lurch_rad_s2` | float64 | rad/s^2 | largest lurch so far; **0 before the first lock-up** |
| `friction_energy_J` | float64 | J | dissipated by clutch slip so far |
| `stalled`, `success` | bool | - | the engine stalled / the episode succeeded (False) |
| `max_theta_cm_C`, `max_theta_cs_C` | float64 | C | highest temperatures so far |
| `min_omega_e_rad_s`, `max_omega_e_rad_s` | float64 | rad/s | engine speed range so far |
| `constraint_violation_steps` | int64 | - | steps with cost > 0 so far |
| `episode_time_s` | float64 | s | episode time so far |
| `shuffle_m_s2` | float64 | m/s^2 | shuffle so far (0) |
| `vdv_m_s1_75` | float64 | m/s^1.75 | vibration dose so far (0) |

``env.unwrapped.episode_metrics()`` gives the same metrics (names ``METRIC_NAMES``) for
analysis, with NaN instead (a time not reached, lurch without a lock-up); the repo's tools
(``clutch_gym.eval.rollout.run_episode``: ``info["metrics"]``, the benchmark, training's
evaluation) use that form. There is no ``info["metrics"]`` from the env itself any more.

``reset(options=...)``: ``temperatures`` (any form the constructor takes), ``mass_kg`` and
``road_grade_rad`` (validated like the parameter; the grade must lie in the range the
observation bounds cover, ``params.vehicle.road_grade_rad`` or
``vehicle_randomization.road_grade_rad``, and with ``thermal_dynamics`` the mass no higher
than the heaviest covered) apply to the episode that reset starts; an unknown key raises
``ValueError`` naming it and the known ones.

Metric definitions:

* engagement_time_s: launch, from t = 0 to the first abs(slip) < 1 rad/s in 1st;
* upshift_time_s: from the gear-out to abs(slip) < 1 rad/s in 2nd (the paper's convention);
  shift_time_s: the same from the gear-shift request;
* jerk_rms_m_s3, jerk_peak_m_s3: RMS and peak of j = (a_k - a_{k-1}) / dt, a_k the vehicle's
  acceleration at the wheel contact averaged over period k (after the compliance at vehicle
  fidelity);
* shuffle_m_s2: peak-to-peak of a band-passed to 2-10 Hz (the first driveline mode) within
  1 s after each lock-up in gear, the largest of the episode (:mod:`clutch_gym.comfort`);
* vdv_m_s1_75: vibration dose value (integral of a_w^4 dt)^(1/4), a_w = a weighted with
  ISO 2631-1 W_d;
* lurch_rad_s2: the largest abs(d slip / dt) just before a lock-up;
* friction_energy_J: energy dissipated by clutch slip;
* success: every manoeuvre of the episode engaged (a launch that never locked is no
  success) and the final gear held engaged for ``scenario.engaged_hold_s``.

## Arguments

``params`` (ClutchParams, TOML path, or a dict as ``ClutchParams.to_dict()`` gives,
validated like a file; ``env.spec`` stores it as that dict, so ``EnvSpec.to_json`` works),
``temperatures``, ``action_mode``,
``observe_temperature``, ``sensor_noise``, ``thermal_dynamics`` (facing temperature heated by
slip power instead of imposed; default: on at vehicle fidelity, off at paper fidelity),
``fidelity`` (``"paper"`` or ``"vehicle"``), ``vehicle_randomization``, ``reward_weights``,
``render_mode`` (``"rgb_array"``: a plot of the episode so far).
"""

from __future__ import annotations

import dataclasses
import os

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import registry
from gymnasium.error import ResetNeeded

from clutch_gym import plant as P
from clutch_gym.envs.core import (  # noqa: F401
    CONSTRAINT_NAMES,
    INFO_KEYS,
    INFO_SCHEMA,
    RESET_OPTIONS,
    EnvCore,
    RewardWeights,
)
from clutch_gym.params import ClutchParams


class ClutchEnv(gym.Env):
    """One vehicle; see the module docstring for spaces, reward and episode end."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    _spec = None

    def __init__(self, manoeuvre: str = "launch_upshift", params=None, temperatures="random",
                 action_mode: str = "torque", observe_temperature: bool = False,
                 sensor_noise=0.0, thermal_dynamics: bool | None = None,
                 vehicle_randomization=None, reward_weights=None,
                 render_mode: str | None = None, fidelity: str = "paper"):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or "
                             f"None, got {render_mode!r}")
        self.core = EnvCore(1, manoeuvre, params, temperatures, action_mode,
                            observe_temperature, sensor_noise, thermal_dynamics,
                            vehicle_randomization, reward_weights, fidelity=fidelity)
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = spaces.Box(self.core.obs_low, self.core.obs_high,
                                            dtype=np.float32)
        self._index = np.zeros(1, dtype=np.int64)
        self._history: list | None = None
        self._limit: int | None = None
        #: why step() needs a reset first: None once reset, else the reason
        self._reset_needed: str | None = "step() called before the first reset()"

    @property
    def params(self):
        return self.core.params

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        episode = self.core.parse_options(options)   # before anything changes
        super().reset(seed=seed)
        self.core.reset_indices(self._index, self.np_random, episode)
        self._reset_needed = None
        obs = self.core.observations(self.np_random)[0]
        if self.render_mode == "rgb_array":
            self._history = []
            self._record()
        return obs, self.core.info_row(0)

    def step(self, action):
        core = self.core
        if self._reset_needed is not None:
            raise ResetNeeded(f"ClutchEnv: {self._reset_needed}; call reset() first (the "
                              f"plant state is not a valid start of an episode)")
        a = np.asarray(action, dtype=np.float64).reshape(1, -1)
        if a.shape != (1, 2) or not (-1.0 <= a[0, 0] <= 1.0 and -1.0 <= a[0, 1] <= 1.0):
            _raise_bad_action(a)
        core.step(a)
        obs = core.observations(self.np_random)[0]
        terminated = bool(core.terminated[0])
        truncated = bool(core.truncated[0])
        if terminated or truncated:
            self._reset_needed = (f"step() called after the episode ended ("
                                  f"{'terminated' if terminated else 'truncated'} at t = "
                                  f"{core.states[0, P.TIME]:.2f} s)")
        if self._history is not None:
            self._record()
        return obs, float(core.reward[0]), terminated, truncated, core.info_row(0)

    def _registered_limit(self) -> int | None:
        """max_episode_steps of this env's registration (``gymnasium.make`` gives the inner
        env a spec without it; the TimeLimit wrapper truncates at that step)."""
        if self._limit is None:
            spec = registry.get(self.spec.id) if self.spec is not None else None
            self._limit = (spec.max_episode_steps or -1) if spec is not None else -1
        return self._limit

    def episode_metrics(self) -> dict:
        """Metrics of the episode so far, numpy scalars; NaN for a time not reached and for
        lurch before the first lock-up (the info's metric keys hold +inf and 0 there)."""
        return self.core.metrics(0)

    # ---- spec: JSON-serialisable kwargs (EnvSpec.to_json, Minari's recover_environment) --
    @property
    def spec(self):
        return self._spec

    @spec.setter
    def spec(self, value):
        if value is not None and value.kwargs:
            value = dataclasses.replace(value, kwargs=json_kwargs(value.kwargs))
        self._spec = value

    # ---- rendering ------------------------------------------------------------------------
    def _record(self):
        self._history.append(self.core.trajectory_row(0))

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if getattr(self, "_renderer", None) is None:   # one figure, drawn incrementally
            from clutch_gym.envs.render import EpisodeRenderer

            self._renderer = EpisodeRenderer(self.core)
        if self._history is None:
            self._history = []
        return self._renderer.render(self._history, self.core.states[0])


def json_kwargs(kwargs: dict) -> dict:
    """``kwargs`` with the objects the environments accept replaced by the plain data they
    also accept (a ClutchParams by its ``to_dict()``, a path by a string, a dataclass such as
    TemperatureRange, VehicleRandomization or RewardWeights by its fields), so that
    ``EnvSpec.to_json`` works and ``gymnasium.make(EnvSpec.from_json(...))`` makes the same
    environment."""
    out = dict(kwargs)
    for key, value in kwargs.items():
        if isinstance(value, ClutchParams):
            out[key] = value.to_dict()
        elif isinstance(value, os.PathLike):
            out[key] = os.fspath(value)
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            out[key] = {f: list(v) if isinstance(v, tuple) else v
                        for f, v in dataclasses.asdict(value).items()}
        elif isinstance(value, tuple):
            out[key] = list(value)
    return out


def _raise_bad_action(a: np.ndarray):
    if a.size != 2:
        raise ValueError(f"action must have 2 elements (engine, clutch), got shape "
                         f"{a.shape[1:] if a.shape[0] == 1 else a.shape}")
    for k, name in enumerate(("engine torque", "clutch")):
        v = a.reshape(-1)[k]
        if not -1.0 <= v <= 1.0:
            raise ValueError(f"action[{k}] ({name}) = {v} is outside [-1, 1] or not a number")
