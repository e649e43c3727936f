"""The controller protocol every agent implements (MPC, PI, PPO, ...).

The benchmark treats every controller alike:

    controller.reset(seed)                      # at the start of each episode
    action = controller.act(observation, info)  # each step; action in [-1, 1]^2
    controller.compute_times                    # seconds per act() call of this episode

``action_mode`` says which env action mode the controller's actions are for ("torque": the
env's temperature-blind TCU inverts the clutch torque request; "position": the controller
commands x_to_ref itself). ``observe_temperature`` says whether it needs the two temperature
elements in the observation.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Controller(Protocol):
    """reset(seed) / act(observation, info) -> action, with per-step compute times."""

    name: str
    action_mode: str
    observe_temperature: bool
    compute_times: list[float]

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, observation: np.ndarray, info: dict) -> np.ndarray: ...


def compute_time_stats_us(controller: Controller) -> dict:
    """Median, p99 and max compute time per act() call of the episode, microseconds."""
    t = np.asarray(controller.compute_times) * 1e6
    if t.size == 0:
        return {"median_us": float("nan"), "p99_us": float("nan"), "max_us": float("nan")}
    return {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
            "max_us": float(t.max())}
