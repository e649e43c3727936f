"""Run a controller through an environment and keep the trajectory."""

from __future__ import annotations

import numpy as np

from clutch_gym.envs.core import TRAJECTORY_COLUMNS

__all__ = ["TRAJECTORY_COLUMNS", "run_episode"]


def run_episode(env, controller, seed: int | None = 0, record: bool = True):
    """Roll ``controller`` (``reset(seed)``, ``act(obs, info)``) through a single ``env``.

    Returns (trajectory (T+1, len(TRAJECTORY_COLUMNS)) or None, final info, total reward);
    the final info also holds ``violation_magnitude``, the summed constraint magnitudes.
    """
    core = env.unwrapped.core
    obs, info = env.reset(seed=seed)
    controller.reset(seed)
    rows = [core.trajectory_row(0)] if record else None
    total = 0.0
    magnitude = 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(controller.act(obs, info))
        total += reward
        magnitude += sum(info["constraints"].values())
        if rows is not None:
            rows.append(core.trajectory_row(0))
        if terminated or truncated:
            break
    info["violation_magnitude"] = magnitude
    return (np.array(rows) if rows is not None else None), info, total
