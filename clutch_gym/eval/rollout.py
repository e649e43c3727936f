"""Run a controller through an environment and keep the trajectory."""

from __future__ import annotations

import numpy as np

from clutch_gym.envs.core import CONSTRAINT_NAMES, TRAJECTORY_COLUMNS

CONSTRAINT_KEYS = tuple(f"constraint_{name}" for name in CONSTRAINT_NAMES)

__all__ = ["TRAJECTORY_COLUMNS", "metrics_with_none", "run_episode"]


def metrics_with_none(metrics: dict) -> dict:
    """``metrics`` with None for NaN ("not reached"): what JSON (null) and the benchmark CSV
    (an empty cell) hold, since NaN is not valid JSON."""
    return {k: None if isinstance(v, float) and v != v else v for k, v in metrics.items()}


def run_episode(env, controller, seed: int | None = 0, record: bool = True):
    """Roll ``controller`` (``reset(seed)``, ``act(obs, info)``) through a single ``env``.

    Returns (trajectory (T+1, len(TRAJECTORY_COLUMNS)) or None, final info, total reward);
    the final info also holds ``violation_magnitude``, the summed constraint magnitudes, and
    ``metrics``: the episode's metrics (``env.unwrapped.episode_metrics()``) as Python
    scalars, NaN for a time not reached and for lurch without a lock-up.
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
        magnitude += sum(float(info[k]) for k in CONSTRAINT_KEYS)
        if rows is not None:
            rows.append(core.trajectory_row(0))
        if terminated or truncated:
            break
    info["violation_magnitude"] = magnitude
    info["metrics"] = {k: v.item() for k, v in env.unwrapped.episode_metrics().items()}
    return (np.array(rows) if rows is not None else None), info, total
