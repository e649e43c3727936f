"""A trained PPO policy on the controller protocol (``reset(seed)``, ``act(obs, info)``).

    agent = PPOAgent.load("policies/ppo_launch_upshift")        # folder with model.zip
    agent = PPOAgent.load("runs/ppo/best_model.zip", "runs/ppo/best_vecnormalize.pkl")

Observations are normalised with the training run's VecNormalize statistics (frozen), and
the deterministic action is returned.
"""

from __future__ import annotations

import json
import pickle
import time
from pathlib import Path

import numpy as np


class PPOAgent:
    """Deterministic PPO policy with frozen observation normalisation."""

    action_mode = "torque"

    def __init__(self, model, obs_rms=None, clip_obs: float = 10.0, epsilon: float = 1e-8,
                 name: str = "ppo", observe_temperature: bool = False,
                 action_mode: str = "torque"):
        self.model = model
        self.obs_rms = obs_rms
        self.clip_obs = clip_obs
        self.epsilon = epsilon
        self.name = name
        self.observe_temperature = observe_temperature
        self.action_mode = action_mode
        self.compute_times: list[float] = []

    @classmethod
    def from_objects(cls, model, vecnormalize=None, **kwargs) -> PPOAgent:
        """From a live model and its (training) VecNormalize wrapper."""
        if vecnormalize is None or not getattr(vecnormalize, "norm_obs", False):
            return cls(model, **kwargs)
        return cls(model, vecnormalize.obs_rms, vecnormalize.clip_obs, vecnormalize.epsilon,
                   **kwargs)

    @classmethod
    def load(cls, path: str | Path, vecnormalize_path: str | Path | None = None,
             name: str | None = None) -> PPOAgent:
        """Load ``path`` (a model .zip, or a folder holding model.zip, vecnormalize.pkl and
        optionally metadata.json)."""
        from stable_baselines3 import PPO

        path = Path(path)
        meta = {}
        if path.is_dir():
            folder = path
            if vecnormalize_path is None and (folder / "vecnormalize.pkl").exists():
                vecnormalize_path = folder / "vecnormalize.pkl"
            if (folder / "metadata.json").exists():
                meta = json.loads((folder / "metadata.json").read_text())
            path = folder / "model.zip"
        if not path.exists():
            raise FileNotFoundError(f"PPO model not found: {path}")
        model = PPO.load(str(path), device="cpu")
        env_kwargs = (meta.get("config") or {}).get("env_kwargs") or {}
        kwargs = {"name": name or "ppo",
                  "observe_temperature": bool(env_kwargs.get("observe_temperature", False)),
                  "action_mode": env_kwargs.get("action_mode", "torque")}
        if vecnormalize_path is None:
            return cls(model, **kwargs)
        with open(vecnormalize_path, "rb") as fh:
            vn = pickle.load(fh)
        return cls.from_objects(model, vn, **kwargs)

    def reset(self, seed: int | None = None) -> None:
        self.compute_times = []

    def act(self, observation: np.ndarray, info: dict | None = None) -> np.ndarray:
        start = time.perf_counter()
        obs = np.asarray(observation, dtype=np.float64)
        if self.obs_rms is not None:
            obs = np.clip((obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon),
                          -self.clip_obs, self.clip_obs)
        action, _ = self.model.predict(obs.astype(np.float32), deterministic=True)
        action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        self.compute_times.append(time.perf_counter() - start)
        return action
