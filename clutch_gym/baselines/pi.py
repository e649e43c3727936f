"""A PI slip controller with feed-forward: the simple, non-MPC baseline.

It reads only the observation (speeds, set-points, phase, gear) and commands the env in
``action_mode="torque"``, so it sees the same TCU inversion and actuator as the paper's MPC.

* Engine torque: feed-forward of the torque the set-point needs (the clutch torque the TCU
  map gives at the measured x_to + J_e dw_e^sp/dt + b_e w_e) plus PI on the engine-speed error.
* Clutch torque while slipping: feed-forward of the torque that accelerates the vehicle along
  w_c^sp plus PI on the slip error (slip - slip set-point).
* Engaged: the clutch request is held at its maximum so the clutch stays locked, engine PI
  tracks w_e^sp.
* Upshift opening / synchronising: clutch request 0, engine torque cut toward the new speed.

Inertias and the road load come from the plant's own physics functions (no copied numbers).
"""

from __future__ import annotations

import time

import numpy as np

from clutch_gym import layout as L
from clutch_gym.envs.core import CLOSING, ENGAGED, LAUNCH, OBS_NAMES, OPENING, SYNC
from clutch_gym.params import ClutchParams, load_params, pack
from clutch_gym.physics.driveline import (
    clutch_side_inertia,
    engine_inertia,
    road_load_torque,
    total_ratio,
)
from clutch_gym.tcu import nominal_torque

_I = {name: k for k, name in enumerate(OBS_NAMES)}


#: the hand-set gains (engine-speed loop [N m per rad/s, N m per rad], slip loop [the same]):
#: ``PISlipController``'s defaults, and the centre of ``eval.sim2real.design_pi``'s search
DEFAULT_GAINS = {"engine_gain": 2.0, "engine_integral": 4.0, "slip_gain": 1.5,
                 "slip_integral": 3.0}


class PISlipController:
    """PI slip controller with feed-forward; ``act(obs, info) -> action`` in [-1, 1]^2."""

    name = "pi"
    action_mode = "torque"
    observe_temperature = False

    def __init__(self, params: ClutchParams | str | None = None,
                 engine_gain: float = DEFAULT_GAINS["engine_gain"],
                 engine_integral: float = DEFAULT_GAINS["engine_integral"],
                 slip_gain: float = DEFAULT_GAINS["slip_gain"],
                 slip_integral: float = DEFAULT_GAINS["slip_integral"]):
        self.params = load_params(params)
        self.pv = pack(self.params)
        self.engine_gain = engine_gain
        self.engine_integral = engine_integral
        self.slip_gain = slip_gain
        self.slip_integral = slip_integral
        self.dt = self.params.scenario.control_period_s
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self._engine_int = 0.0
        self._slip_int = 0.0
        self._prev_sp: tuple[float, float] | None = None
        self.compute_times: list[float] = []

    def act(self, observation: np.ndarray, info: dict | None = None) -> np.ndarray:
        start = time.perf_counter()
        pv, dt = self.pv, self.dt
        o = observation
        we, wc = float(o[_I["omega_e_rad_s"]]), float(o[_I["omega_c_rad_s"]])
        we_sp, wc_sp = float(o[_I["omega_e_sp_rad_s"]]), float(o[_I["omega_c_sp_rad_s"]])
        phase, gear = int(round(o[_I["phase"]])), int(round(o[_I["gear"]]))
        if self._prev_sp is None:
            dwe_sp = dwc_sp = 0.0
        else:
            dwe_sp = (we_sp - self._prev_sp[0]) / dt
            dwc_sp = (wc_sp - self._prev_sp[1]) / dt
        self._prev_sp = (we_sp, wc_sp)
        t_fc_max = self.params.geometry.max_torque_Nm
        j_e = float(engine_inertia(pv))
        if phase in (LAUNCH, CLOSING):
            ratio = float(total_ratio(gear, pv))
            j_c = float(clutch_side_inertia(ratio, pv))
            omega_w = wc / ratio
            t_ff = j_c * dwc_sp + pv[L.DRIVELINE_GEARBOX_DAMPING_NMS_RAD] * wc + float(
                road_load_torque(omega_w, pv)) / ratio
            slip_err = (we - wc) - (we_sp - wc_sp)
            self._slip_int += slip_err * dt
            t_fc = t_ff + self.slip_gain * slip_err + self.slip_integral * self._slip_int
        elif phase == ENGAGED:
            t_fc = t_fc_max
            self._slip_int = 0.0
        else:  # OPENING, SYNC
            t_fc = 0.0
            self._slip_int = 0.0
        t_fc = float(np.clip(t_fc, 0.0, t_fc_max))
        err = we_sp - we
        self._engine_int += err * dt
        # the clutch torque the engine feels now: the TCU's (temperature-blind) map at the
        # measured throwout position, not the request the actuator is still moving toward
        load = float(nominal_torque(float(o[_I["x_to_mm"]]), pv))
        if phase == ENGAGED:
            ratio = float(total_ratio(gear, pv))
            j_tot = j_e + float(clutch_side_inertia(ratio, pv))
            load = (j_tot - j_e) * dwe_sp + float(road_load_torque(we / ratio, pv)) / ratio
        if phase in (OPENING, SYNC):
            load = 0.0
        t_e = (load + j_e * dwe_sp + pv[L.DRIVELINE_ENGINE_DAMPING_NMS_RAD] * we
               + self.engine_gain * err + self.engine_integral * self._engine_int)
        t_lo, t_hi = self.params.engine.torque_min_Nm, self.params.engine.torque_max_Nm
        a_engine = 2.0 * (np.clip(t_e, t_lo, t_hi) - t_lo) / (t_hi - t_lo) - 1.0
        a_clutch = 2.0 * t_fc / t_fc_max - 1.0
        self.compute_times.append(time.perf_counter() - start)
        return np.array([a_engine, a_clutch], dtype=np.float32)
