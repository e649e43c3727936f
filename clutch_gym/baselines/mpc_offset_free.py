"""Offset-free and adaptive variants of the paper's switched MPC (issue 13).

The paper's MPC (:class:`~clutch_gym.baselines.mpc.SwitchedMPC`) feeds the measured speeds straight
into its QPs, so 0.5 rad/s of speed noise goes into the torques, and it has no integral action, so a
clutch weaker than the TCU believes leaves a slip offset it never closes (its launch fails at (350,
250) C). Production TCUs filter their speed signals and adapt their clutch model online; the two
controllers here do that, on the same QPs (``CondensedMPC``, OSQP), the same tuning (Tables I-III)
but the locked driveline's (:data:`OFFSET_FREE_TUNING`, below), switching, references and
bounds.

``OffsetFreeMPC`` (``mpc_offset_free``)
    A Kalman filter (:class:`~clutch_gym.baselines.estimation.DisturbanceKalmanFilter`) on the MPC's
    own ZOH driveline, augmented with input-disturbance torques d = (d_e, d_fc) [N m], estimates the
    speeds and d from the noisy speeds. The MPC starts its prediction from the filtered speeds and
    predicts with u + d (``CondensedMPC.solve(..., input_offset=d)``); W_u then weighs the torques
    the plant actually gets, so with the clutch weaker than the TCU's map the controller asks for
    more torque until the slip follows its reference, instead of trading the slip offset against the
    request. The env's temperature-blind TCU still inverts the request (``action_mode="torque"``).

``AdaptiveMPC`` (``mpc_adaptive``)
    The same, plus an extended RLS (:class:`~clutch_gym.baselines.estimation.ClutchMapEstimator`)
    on the clutch-torque map's friction scale s and kiss-point advance dx, fed by the engine-shaft
    torque balance (engine speed samples, the engine's torque estimate, the bearing position;
    no temperature). The controller inverts the corrected map itself
    (``action_mode="position"``) and bounds its clutch-torque request by the corrected map's
    capacity, so d_fc is left with what the map does not explain.

Neither reads a temperature: ``observe_temperature`` is False for both.

**The locked driveline** (what differs from the paper beyond the filter). Table II gives the
engaged controller MPC2 no input and no input-rate weight and a 0.1 s horizon: a dead-beat
engine-speed loop. Against the paper's rigid driveline and ideal engine that is fine. Against
a car (the vehicle-fidelity plant: damper and half-shafts, shuffle at 3.5 Hz in 1st; an
engine with a 30 ms transport delay and a 100 ms manifold lag, as every production engine
has) it overshoots every lock-up and settles into a limit cycle of the whole car: engine
speed errors of 50-100 rad/s about its set-point, jerk RMS up to 130 m/s^3 at every
temperature, for the paper's, the offset-free and the adaptive MPC alike; the rigid-driveline
filter then also passed the shuffle through its load estimate d_w into the engine torque,
which kept the shuffle ringing. Three changes, each a production TCU's practice, none read from a
temperature:

* MPC2 weighs the engine torque's moves (W_du = :data:`ENGAGED_TORQUE_RATE_WEIGHT` per N m
  and step) and looks :data:`ENGAGED_PREDICTION_HORIZON` steps (1 s) ahead with
  :data:`ENGAGED_CONTROL_HORIZON` moves (:data:`OFFSET_FREE_TUNING`): with a rate weight
  and the paper's 0.1 s horizon it cannot see its torque move the car's inertia and acts
  as an integral controller on a double integrator (a slow +-15 rad/s oscillation); over
  1 s it sees the speed respond and damps it;
* MPC2 predicts from the filtered momentum speed of the driven side, which the rigid model
  describes exactly at either fidelity and which does not carry the shuffle
  (:meth:`OffsetFreeMPC._initial_state`), not from the engine speed, which does;
* the load error d_w drifts at most 1 N m (at the wheels) per step, not 5: a grade, a mass
  or a rolling-resistance error is constant over a run, and a faster d_w follows the
  shuffle's 3.5 Hz torque instead (``disturbance_process_Nm``).

Measured on the vehicle plant with 0.5 rad/s noise at 80, 275 and 350 C (nominal; engine lag
40 and 320 ms; actuator dead time 40 ms; mass +-20 %; none of it the benchmark's grid),
largest engine-speed error locked in 1st: 50-97 rad/s before, 2-29 with the three (jerk RMS
up to 133 -> at most 14 m/s^3; the dead time is the worst case, its lock-up lurch the
largest). Leaving one out: without the rate weight errors reach 70 rad/s, with the paper's
0.1 s horizon 46, with d_w drifting 5 N m per step 59 (at the dead time). W_du over {0.3, 1,
3, 10} and d_w's step over {1, 0.25} N m all give 26-29 rad/s at most: 3 and 1 are inside
that plateau, not at its edge. On the paper plant the changes filter the noise the dead-beat
loop passed on (``benchmarks/bench_baselines.py``: jerk RMS with 0.5 rad/s noise 18.4 -> 4.5
m/s^3) and move no engagement. ``mpc_paper`` and ``mpc_thermal`` keep Table II. The price:
the 1 s horizon makes MPC2's QP larger (median act() 112 -> 276 us, p99 < 0.6 ms).

Noise covariances (``speed_noise_rad_s`` = 0.5 rad/s): the env adds independent N(0, sigma)
noise to omega_e and omega_c (``clutch_gym.envs.core.EnvCore.observations``), and the
benchmark draws sigma per seed from ``clutch_gym.eval.benchmark.NOISE_RANGE_RAD_S`` =
(0, 0.5) rad/s; the filter is tuned for the largest (with less noise it is only a little
slower than it could be).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from clutch_gym import layout as L
from clutch_gym.baselines.estimation import (
    ClutchMapEstimator,
    DisturbanceKalmanFilter,
    engine_side_clutch_torque,
    load_disturbance_model,
)
from clutch_gym.baselines.mpc import (
    _I,
    PAPER_TUNING,
    REFERENCE_OVERSHOOT_RAD_S,
    CondensedMPC,
    SwitchedMPC,
)
from clutch_gym.params import ClutchParams, load_params, pack
from clutch_gym.physics.driveline import (
    clutch_side_inertia,
    discrete_model,
    primary_side_inertia,
    total_ratio,
)
from clutch_gym.physics.engine import delivered_torque
from clutch_gym.tcu import nominal_torque

#: Largest speed-sensor noise std [rad/s] the benchmark draws (eval.benchmark.NOISE_RANGE_RAD_S)
BENCHMARK_SPEED_NOISE_RAD_S = 0.5

#: MPC2's weight on the engine torque's moves [1 / (N m) per step], its prediction and
#: control horizons [steps] (module docstring)
ENGAGED_TORQUE_RATE_WEIGHT = 3.0
ENGAGED_PREDICTION_HORIZON = 100
ENGAGED_CONTROL_HORIZON = 2

#: Tables I-III with MPC2's engine-torque rate weight and 1 s horizon (module docstring)
OFFSET_FREE_TUNING = {
    **PAPER_TUNING,
    "MPC2": dataclasses.replace(
        PAPER_TUNING["MPC2"],
        input_rate_weight=(ENGAGED_TORQUE_RATE_WEIGHT,
                           PAPER_TUNING["MPC2"].input_rate_weight[1]),
        prediction_horizon=ENGAGED_PREDICTION_HORIZON,
        control_horizon=ENGAGED_CONTROL_HORIZON),
}


class OffsetFreeMPC(SwitchedMPC):
    """The paper's switched MPC with a disturbance Kalman filter (offset-free, speed-filtered).

    Parameters beyond :class:`SwitchedMPC`'s (``params``, ``overshoot``, ``eps``; ``tuning``
    goes over :data:`OFFSET_FREE_TUNING` instead of Tables I-III):
    ``speed_noise_rad_s``: std of each speed sensor the filter assumes (R);
    ``speed_process_rad_s``: std per step of what the rigid model misses on the speeds;
    ``neutral_speed_process_rad_s``: the same on omega_c with the gearbox in neutral (the
    synchroniser drives the primary shaft, which no model here describes);
    ``disturbance_process_Nm`` (d_fc [N m at the clutch], d_w [N m at the wheels]):
    random-walk std per step of the disturbances; ``disturbance_prior_Nm``: their prior std
    (and after a model switch).
    """

    def __init__(self, params: ClutchParams | str | None = None,
                 overshoot: float = REFERENCE_OVERSHOOT_RAD_S,
                 tuning: dict | None = None, eps: float = 1e-5,
                 speed_noise_rad_s: float = BENCHMARK_SPEED_NOISE_RAD_S,
                 speed_process_rad_s: float = 0.02, neutral_speed_process_rad_s: float = 10.0,
                 disturbance_process_Nm=(2.0, 1.0), disturbance_prior_Nm=(50.0, 150.0)):
        p = load_params(params)
        pv = pack(p)
        dt = p.scenario.control_period_s
        # one model per configuration the MPCs predict with: (gear, engaged)
        models = {(g, eng): load_disturbance_model(pv, g, eng, dt) for g in (1, 2)
                  for eng in (False, True)}
        self.kf = DisturbanceKalmanFilter(models, speed_noise_rad_s, speed_process_rad_s,
                                          disturbance_process_Nm, disturbance_prior_Nm)
        self._neutral_scale = neutral_speed_process_rad_s / speed_process_rad_s
        self._sigma2 = float(speed_noise_rad_s) ** 2
        # the clutch-side momentum speed (see _measurement): disc share alpha of the rigid
        # clutch-side inertia, per gear, and the ratio the env scales the wheel sensor by
        self._ratio = {g: float(total_ratio(g, pv)) for g in (1, 2)}
        self._alpha = {g: float(primary_side_inertia(pv) / clutch_side_inertia(r, pv))
                       for g, r in self._ratio.items()}
        super().__init__(p, thermal_tcu=False, overshoot=overshoot,
                         tuning={**OFFSET_FREE_TUNING, **(tuning or {})}, eps=eps)
        self.name = "mpc_offset_free"
        self.action_mode = "torque"
        self.observe_temperature = False

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.kf.reset()
        #: (model key, x_to [mm], |slip| [rad/s], T_w [N m], process-noise scale) at the last
        #: step, predicted once the torques over it are known (the next observation)
        self._pending = None
        #: (omega_e, omega_c, d_fc, d_w) filtered at each step (rad/s, rad/s, N m, N m)
        self.estimates: list[np.ndarray] = []

    # ---- what the filter measures -----------------------------------------------------
    def _measurement(self, o, gear):
        """(y (2,), R (2, 2)): the engine speed and the clutch side's momentum speed.

        In gear the rigid model's omega_c is the speed of the whole driven side lumped at
        the primary shaft (J_c + J_a1 + (J_a2 + J_w) / r^2, eq. 6-7). On a compliant
        driveline the disc turns at omega_c and the wheels at omega_w, the damper and the
        half-shafts between them; their momentum referred to the primary shaft,

            J_cs w = (J_c + J_a1) omega_c + (J_a2 + J_w) omega_w / r,

        changes only by T_fc - b_g omega_c - T_w / r: the shaft torque is internal to it, so
        the rigid model describes w exactly at either fidelity (on the rigid plant w =
        omega_c). It is what the filter measures instead of omega_c, which carries the
        shuffle: the light disc (alpha = 2 % of J_cs in 1st) swings against the spring. In
        neutral the wheels are not connected; omega_c as measured.

        Noise: independent sensor noise on omega_e, omega_c and the vehicle speed, the last
        scaled by R_w / r_1 (``EnvCore.observations``), so at the wheels referred by r it
        is sigma r / r_1.
        """
        we = float(o[_I["omega_e_rad_s"]])
        wc = float(o[_I["omega_c_rad_s"]])
        var = self._sigma2
        if gear in (1, 2):
            r, alpha = self._ratio[gear], self._alpha[gear]
            ww = float(o[_I["vehicle_speed_m_s"]]) / self.params.vehicle.wheel_radius_m
            w = alpha * wc + (1.0 - alpha) * r * ww
            var_c = var * (alpha ** 2 + ((1.0 - alpha) * r / self._ratio[1]) ** 2)
        else:
            w, var_c = wc, var
        return np.array([we, w]), np.diag([var, var_c])

    # ---- hooks of SwitchedMPC ------------------------------------------------------------
    def _speeds(self, o, phase, gear):
        self._obs = o
        if self._pending is not None:
            # the last step's time update, now with the torque the engine delivered over it
            # (o[T_e], the ECU's estimate after its delay and lag, at the crank through the
            # plant's own delivered_torque): the request is not what the engine gave
            key, x_prev, slip_prev, t_w, scale = self._pending
            t_e = float(delivered_torque(float(o[_I["T_e_Nm"]]), self.pv))
            # and the clutch torque the map gives at the bearing's measured position over
            # the step: the actuator's lag, dead time, play and rate limit are then in
            # the model's input, not in d_fc (see the module docstring)
            x_mid = 0.5 * (x_prev + float(o[_I["x_to_mm"]]))
            slip_mid = 0.5 * (slip_prev + abs(float(o[_I["slip_rad_s"]])))
            self.kf.predict(key, np.array([t_e, self._map_torque(x_mid, slip_mid)]), t_w,
                            scale)
        y, r = self._measurement(o, gear)
        z = self.kf.update(y, r)
        self.estimates.append(z.copy())
        we, wc = float(z[0]), float(z[1])
        if gear > 0:  # in gear the wheels turn at w / r: use the filtered speed
            omega_w = wc / self._ratio[gear]
        else:
            omega_w = float(o[_I["vehicle_speed_m_s"]]) / self.params.vehicle.wheel_radius_m
        return we, wc, omega_w

    def _map_torque(self, x_to_mm: float, slip_rad_s: float) -> float:
        """The clutch torque [N m] the controller's clutch map gives at bearing position
        x_to [mm]: the TCU's own (``tcu.nominal_torque``, what the env inverts the request
        through), so d_fc is the TCU's map error."""
        return float(nominal_torque(x_to_mm, self.pv))

    def _offsets(self, mpc: CondensedMPC, t_w: float):
        """(input offset (n_u,), load [N m]) the MPC predicts with: the request plus the
        estimated clutch-torque error d_fc (none on T_e: the filter measures it), the road
        load plus the estimated load error d_w."""
        d_fc, d_w = (float(v) for v in self.kf.disturbance)
        offset = np.array([0.0, d_fc])[:mpc.n_u]
        return offset, t_w + d_w

    def _initial_state(self, mpc: CondensedMPC, x0):
        """The speeds ``mpc`` predicts from: x0, the filtered ones; for MPC2 (engaged) the
        filtered momentum speed w of the driven side (:meth:`_measurement`) for both. Locked,
        the rigid model's one speed is the whole car's; on a compliant driveline the engine
        also swings against the damper and the half-shafts (the shuffle, 3.5 Hz in 1st), and
        fed back through an engine with a transport delay that swing grows (the module
        docstring); w does not carry it."""
        if mpc.name == "MPC2":
            w = float(self.kf.speeds[1])
            return np.array([w, w])
        return x0

    def _solve(self, mpc: CondensedMPC, x0, u_prev, reference, t_w):
        offset, load = self._offsets(mpc, t_w)
        return mpc.solve(self._initial_state(mpc, x0), u_prev, reference, load,
                         input_offset=offset)

    def _applied(self, u, name, gear, t_w):
        # the filter predicts with the model of the plant's configuration: the engaged model
        # while MPC2 holds the gear, else the slipping one of the gear in (2nd in neutral,
        # where omega_c gets the neutral process noise instead)
        if name == "MPC2":
            key, scale = (gear, True), (1.0, 1.0)
        elif gear in (1, 2):
            key, scale = (gear, False), (1.0, 1.0)
        else:
            key, scale = (2, False), (1.0, self._neutral_scale)
        o = self._obs
        self._pending = (key, float(o[_I["x_to_mm"]]), abs(float(o[_I["slip_rad_s"]])),
                         float(t_w), scale)


#: Fraction of the capacity bound from which the adaptive MPC closes the clutch fully
_AT_CAPACITY = 0.99


class AdaptiveMPC(OffsetFreeMPC):
    """:class:`OffsetFreeMPC` plus online estimation of the clutch map (kiss point, mu scale).

    Extra parameters: ``min_slip_rad_s``: the estimator learns only from steps slipping at
    least this much (then the clutch transmits its capacity, eq. 4); ``forgetting``: its
    lambda; ``torque_noise_Nm``: std of one engine-side torque measurement, None: from
    ``speed_noise_rad_s`` (two engine-speed samples through the ZOH engine row).
    """

    def __init__(self, params: ClutchParams | str | None = None, min_slip_rad_s: float = 5.0,
                 forgetting: float = 0.995, torque_noise_Nm: float | None = None, **kwargs):
        super().__init__(params, **kwargs)
        self.name = "mpc_adaptive"
        self.action_mode = "position"
        self.observe_temperature = False
        dt = self.dt
        # the engine row of the ZOH model is the same in every gear
        self._a_eng, self._b_eng, _ = discrete_model(self.pv, 1, engaged=False, dt=dt)
        sigma_v = float(np.sqrt(self.kf.r[0, 0]))
        if torque_noise_Nm is None:
            # T_fc = (w1 - a00 w0 - b00 T_e) / b01: two independent speed errors
            torque_noise_Nm = sigma_v * float(np.hypot(1.0, self._a_eng[0, 0])) / abs(
                self._b_eng[0, 1])
        self.map = ClutchMapEstimator(self.pv, torque_noise_Nm=max(torque_noise_Nm, 1.0),
                                      forgetting=forgetting)
        self.min_slip = float(min_slip_rad_s)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        if hasattr(self, "map"):  # the base constructor resets before the map exists
            self.map.reset()
        self._last: tuple[float, float, float] | None = None  # (omega_e, x_to, slip) measured
        self._cap = np.inf  # this step's clutch-torque bound [N m] (the map's capacity)
        #: (s, dx) after each step
        self.map_history: list[tuple[float, float]] = []

    def _speeds(self, o, phase, gear):
        we_m = float(o[_I["omega_e_rad_s"]])
        slip_m = float(o[_I["slip_rad_s"]])
        x_to = float(o[_I["x_to_mm"]])
        if self._last is not None:
            we0, x0, slip0 = self._last
            if min(slip0, slip_m) > self.min_slip:  # slipping over the whole step
                # o[T_e] is the engine torque delivered over the step that led here
                t_e = float(delivered_torque(float(o[_I["T_e_Nm"]]), self.pv))
                t_fc = engine_side_clutch_torque(we0, we_m, t_e, self._a_eng, self._b_eng)
                self.map.update(0.5 * (x0 + x_to), 0.5 * (slip0 + slip_m), t_fc)
        self._last = (we_m, x_to, slip_m)
        self.map_history.append((float(self.map.theta[0]), float(self.map.theta[1])))
        return super()._speeds(o, phase, gear)

    def _map_torque(self, x_to_mm: float, slip_rad_s: float) -> float:
        """The corrected map's torque [N m]: the controller inverts it itself, so d_fc is
        what the corrected map leaves."""
        return self.map.torque(x_to_mm, slip_rad_s)

    def _slip(self) -> float:
        return float(self.kf.speeds[0] - self.kf.speeds[1])

    def _solve(self, mpc: CondensedMPC, x0, u_prev, reference, t_w):
        offset, load = self._offsets(mpc, t_w)
        if mpc.n_u == 2:  # the clutch cannot carry more than its (estimated) capacity
            cap = min(self.u_max[1], self.map.capacity(max(abs(self._slip()), self.min_slip)))
            self._cap = cap
            u_max = np.array([self.u_max[0], cap])
            return mpc.solve(x0, u_prev, reference, load, input_offset=offset, u_max=u_max)
        return mpc.solve(self._initial_state(mpc, x0), u_prev, reference, load,
                         input_offset=offset)

    def _clutch_action(self, t_fc, o, we, wc):
        pv = self.pv
        lo, hi = pv[L.ACTUATOR_STROKE_MIN_MM], pv[L.ACTUATOR_STROKE_MAX_MM]
        if self._engaged_gear:  # MPC2 holds the clutch shut, whatever the map says
            x_ref = hi
        elif t_fc >= _AT_CAPACITY * self._cap:
            # a request at the capacity bound means "fully closed": near the closed end
            # the map is flat in x_to (the cushion is compressed), so inverting a torque a
            # solver tolerance below the capacity leaves the bearing up to a millimetre
            # short and the clutch below the torque the bound allows
            x_ref = hi
        else:
            x_ref = self.map.position_for_torque(t_fc, abs(we - wc))
        return 2.0 * (x_ref - lo) / (hi - lo) - 1.0


__all__ = ["AdaptiveMPC", "BENCHMARK_SPEED_NOISE_RAD_S", "OffsetFreeMPC"]
