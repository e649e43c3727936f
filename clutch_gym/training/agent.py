"""A trained PPO policy on the controller protocol (``reset(seed)``, ``act(obs, info)``).

    agent = PPOAgent.load("shipped:ppo_launch_upshift")       # a policy installed with clutch-gym
    agent = PPOAgent.load("clutch_gym/policies/ppo_launch_upshift")   # a policy folder
    agent = PPOAgent.load("runs/ppo")                         # a training run (its policy/)
    agent = PPOAgent.load("runs/ppo/best")                    # its best evaluation
    agent = PPOAgent.load("other/model.zip", "other/vecnormalize.pkl", trust_pickle=True)

A policy folder (:mod:`clutch_gym.training.policy_io`) holds only data and is checked against its
SHA-256 manifest; an SB3 pickle is read only with ``trust_pickle=True``, because reading it
executes whatever code it carries. Observations are normalised with the training run's
VecNormalize statistics (frozen), and the deterministic action is returned.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from clutch_gym.training import policy_io


class PPOAgent:
    """Deterministic PPO policy with frozen observation normalisation."""

    action_mode = "torque"

    def __init__(self, model, obs_rms=None, clip_obs: float = 10.0, epsilon: float = 1e-8,
                 name: str = "ppo", observe_temperature: bool = False,
                 action_mode: str = "torque"):
        self.model = model          # anything with SB3's predict(obs, deterministic=True)
        self.obs_rms = obs_rms      # anything with .mean, .var (shape (n_obs,)), or None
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
             name: str | None = None, trust_pickle: bool = False) -> PPOAgent:
        """Load a policy folder (verified against its manifest), or -- only with
        ``trust_pickle=True`` -- an SB3 ``model.zip`` (+ ``vecnormalize.pkl``)."""
        path = policy_io.resolve(path)
        folder = policy_io.policy_folder(path)
        if (folder / policy_io.MANIFEST).is_file():
            return cls.from_policy(policy_io.load_policy(folder), name)
        if not trust_pickle:
            policy_io.load_policy(path)   # raises: not found / pickle only / not a policy
        model_path = path / "model.zip" if path.is_dir() else path
        if path.is_dir() and vecnormalize_path is None and (path / "vecnormalize.pkl").exists():
            vecnormalize_path = path / "vecnormalize.pkl"
        model, vn = policy_io.load_sb3_pickle(model_path, vecnormalize_path,
                                              trust_pickle=trust_pickle)
        env_kwargs = {}
        meta_path = model_path.parent / "metadata.json"
        if meta_path.is_file():
            import json

            env_kwargs = (json.loads(meta_path.read_text()).get("config") or {}).get(
                "env_kwargs") or {}
        return cls.from_objects(model, vn, **_env_keywords(env_kwargs, name))

    @classmethod
    def from_policy(cls, loaded: policy_io.LoadedPolicy, name: str | None = None) -> PPOAgent:
        """From :func:`clutch_gym.training.policy_io.load_policy`'s result."""
        kwargs = _env_keywords(loaded.spec.get("env_kwargs") or {}, name)
        norm = loaded.normalization
        if norm is None or not norm.norm_obs:
            return cls(loaded.policy, **kwargs)
        return cls(loaded.policy, _Moments(norm.obs_mean, norm.obs_var), norm.clip_obs,
                   norm.epsilon, **kwargs)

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


class SB3Agent(PPOAgent):
    """Any SB3 / sb3-contrib model (PPO, A2C, SAC, TD3, TQC, TRPO, RecurrentPPO) on the
    controller protocol, with frozen observation normalisation; a recurrent policy's LSTM
    state is carried from step to step and reset (``episode_start``) at each ``reset``.
    Built by :func:`clutch_gym.training.models.load_model_agent`."""

    def __init__(self, model, obs_rms=None, clip_obs: float = 10.0, epsilon: float = 1e-8,
                 name: str = "ppo", observe_temperature: bool = False,
                 action_mode: str = "torque", algo: str = "ppo", recurrent: bool = False,
                 files=None):
        super().__init__(model, obs_rms, clip_obs, epsilon, name, observe_temperature,
                         action_mode)
        self.algo = algo
        self.recurrent = recurrent
        self.files = files          # clutch_gym.training.models.ModelFiles, where it came from
        self.lstm_state = None
        self.episode_start = np.ones((1,), dtype=bool)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.lstm_state = None
        self.episode_start = np.ones((1,), dtype=bool)

    def act(self, observation: np.ndarray, info: dict | None = None) -> np.ndarray:
        if not self.recurrent:
            return super().act(observation, info)
        start = time.perf_counter()
        obs = np.asarray(observation, dtype=np.float64)
        if self.obs_rms is not None:
            obs = np.clip((obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon),
                          -self.clip_obs, self.clip_obs)
        action, self.lstm_state = self.model.predict(
            obs.astype(np.float32), state=self.lstm_state, episode_start=self.episode_start,
            deterministic=True)
        self.episode_start = np.zeros((1,), dtype=bool)
        action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        self.compute_times.append(time.perf_counter() - start)
        return action


class _Moments:
    """Frozen observation mean and variance (the part of RunningMeanStd the agent reads)."""

    def __init__(self, mean: np.ndarray, var: np.ndarray):
        self.mean, self.var = mean, var


def _env_keywords(env_kwargs: dict, name: str | None) -> dict:
    return {"name": name or "ppo",
            "observe_temperature": bool(env_kwargs.get("observe_temperature", False)),
            "action_mode": env_kwargs.get("action_mode", "torque")}
