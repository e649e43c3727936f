"""Run a controller through an environment and keep the trajectory."""

from __future__ import annotations

import numpy as np

from clutch_gym import plant as P
from clutch_gym.envs.core import M_OMEGA_C_SP, M_OMEGA_E_SP

#: Columns of the trajectory array returned by :func:`run_episode`.
TRAJECTORY_COLUMNS = ("time", "omega_e", "omega_c", "omega_e_sp", "omega_c_sp", "x_to",
                      "x_to_ref", "T_e", "T_fc", "gear", "vehicle_speed", "accel")


def _row(core) -> tuple:
    s, m = core.states[0], core.env[0]
    return (s[P.TIME], s[P.OMEGA_E], s[P.OMEGA_C], m[M_OMEGA_E_SP], m[M_OMEGA_C_SP], s[P.X_TO],
            s[P.X_TO_REF], s[P.T_E], s[P.T_FC], s[P.GEAR],
            s[P.OMEGA_W] * core.params.vehicle.wheel_radius_m, s[P.ACCEL])


def run_episode(env, controller, seed: int | None = 0):
    """Roll ``controller`` (``reset(seed)``, ``act(obs, info)``) through a single ``env``.

    Returns (trajectory (T+1, len(TRAJECTORY_COLUMNS)), final info, total reward).
    """
    core = env.unwrapped.core
    obs, info = env.reset(seed=seed)
    controller.reset(seed)
    rows = [_row(core)]
    total = 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(controller.act(obs, info))
        total += reward
        rows.append(_row(core))
        if terminated or truncated:
            break
    return np.array(rows), info, total
