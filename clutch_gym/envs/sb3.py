"""stable-baselines3 ``VecEnv`` adapter over the native batched environment.

SB3 cannot consume a Gymnasium ``VectorEnv`` (SB3 issues #1608, #1745). This adapter steps
:class:`~clutch_gym.envs.vector_env.ClutchVectorEnv` in SAME_STEP autoreset mode and speaks
SB3's protocol: ``dones`` = terminated or truncated, ``infos`` a list of dicts with
``terminal_observation`` and ``TimeLimit.truncated`` where an episode ended, plus
``episode`` = {"r": return, "l": length, "t": wall time} so SB3's logger reports episode
returns without a Monitor wrapper, ``is_success`` (SB3's success-rate logging), and
``metrics`` (the episode's metrics, NaN for a time not reached, as ``episode_metrics()``);
every step ``cost`` (the rest of the step info is in the vector env's info).

>>> from clutch_gym.envs.sb3 import ClutchSB3VecEnv
>>> venv = ClutchSB3VecEnv(num_envs=64, manoeuvre="launch")   # then PPO("MlpPolicy", venv)
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from clutch_gym.envs.vector_env import ClutchVectorEnv


class ClutchSB3VecEnv(VecEnv):
    """SB3 ``VecEnv`` of N clutch environments; keyword arguments as ClutchVectorEnv."""

    def __init__(self, num_envs: int = 8, **kwargs):
        kwargs["autoreset_mode"] = AutoresetMode.SAME_STEP
        self.venv = ClutchVectorEnv(num_envs=num_envs, **kwargs)
        self.render_mode = None
        super().__init__(num_envs, self.venv.single_observation_space,
                         self.venv.single_action_space)
        self._actions: np.ndarray | None = None
        self._returns = np.zeros(num_envs)
        self._lengths = np.zeros(num_envs, dtype=np.int64)
        self._t0 = time.time()

    def reset(self):
        seed = self._seeds[0]
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        self._returns[:] = 0.0
        self._lengths[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions, dtype=np.float64)
        expected = (self.num_envs, *self.action_space.shape)
        if a.shape != expected:  # never reshaped: (2, 4) or (8,) would scramble the rows
            raise ValueError(f"ClutchSB3VecEnv.step_async: actions must have shape {expected} "
                             f"(num_envs, engine/clutch), got {a.shape}")
        self._actions = a

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        self._returns += rewards
        self._lengths += 1
        costs = info["cost"]
        infos: list[dict[str, Any]] = [{"cost": costs[i]} for i in range(self.num_envs)]
        final_metrics = self.venv.final_metrics
        for i in np.flatnonzero(dones):
            metrics = {k: v[i] for k, v in final_metrics.items()}
            infos[i].update({
                "terminal_observation": info["final_obs"][i],
                "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                "episode": {"r": float(self._returns[i]), "l": int(self._lengths[i]),
                            "t": round(time.time() - self._t0, 6)},
                "metrics": metrics,
                "is_success": bool(metrics["success"]),
            })
            self._returns[i] = 0.0
            self._lengths[i] = 0
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    # ---- attribute access: every row is the same environment type -----------------------
    def _indices(self, indices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        value = getattr(self, attr_name) if attr_name == "render_mode" else getattr(
            self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"ClutchSB3VecEnv rows share one batched environment; "
                             f"cannot set {attr_name!r} per row")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]
