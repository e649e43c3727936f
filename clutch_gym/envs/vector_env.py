"""Native batched environment: N vehicles stepped in one compiled call.

``gymnasium.make_vec("clutch_gym:ClutchGym/LaunchUpshift-v0", num_envs=N,
vectorization_mode="vector_entry_point")`` returns a :class:`ClutchVectorEnv`. Spaces,
reward, termination and info are those of :mod:`clutch_gym.envs.clutch_env`; episodes are
truncated after ``max_episode_steps`` inside the vector env (as Gymnasium's own vector envs
do). Info holds arrays: ``cost`` (N,), ``constraints`` {name: (N,)}, ``phase`` (N,), and on
steps where some episode ended ``metrics`` {name: (N,)} with the boolean mask ``_metrics``.

Autoreset follows ``autoreset_mode``: ``NEXT_STEP`` (Gymnasium's default, as CartPole's
vector env: the step after an episode ends returns the first observation of the next one,
with reward 0, and ignores that row's action) or ``SAME_STEP`` (the ended row is reset at
once; its last observation is in ``info["final_obs"]`` and its metrics in
``info["final_info"]``, masks ``_final_obs`` / ``_final_info``), which the SB3 adapter uses.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from clutch_gym.envs.core import M_PHASE, EnvCore


class ClutchVectorEnv(VectorEnv):
    """N clutch environments in one batched, compiled step."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, manoeuvre: str = "launch_upshift", params=None,
                 temperatures="random", action_mode: str = "torque",
                 observe_temperature: bool = False, sensor_noise=0.0,
                 thermal_dynamics: bool | None = None, vehicle_randomization=None,
                 reward_weights=None, max_episode_steps: int = 1000,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None, fidelity: str = "paper"):
        if render_mode is not None:
            raise ValueError("ClutchVectorEnv does not render; use the single env's "
                             "render_mode='rgb_array'")
        mode = AutoresetMode(autoreset_mode)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {mode}")
        if int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.core = EnvCore(num_envs, manoeuvre, params, temperatures, action_mode,
                            observe_temperature, sensor_noise, thermal_dynamics,
                            vehicle_randomization, reward_weights, max_episode_steps,
                            fidelity=fidelity)
        self.num_envs = self.core.n
        self.max_episode_steps = int(max_episode_steps)
        self.render_mode = None
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = spaces.Box(self.core.obs_low, self.core.obs_high,
                                                   dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._all_rows = np.arange(self.num_envs)
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)
        self._started = False

    @property
    def params(self):
        return self.core.params

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.core.reset_indices(self._all_rows, self.np_random)
        self._needs_reset[:] = False
        self._started = True
        return self.core.observations(self.np_random), {}

    def step(self, actions):
        core = self.core
        if not self._started:
            raise ResetNeeded("ClutchVectorEnv: step() called before the first reset(); call "
                              "reset() first (later episodes reset automatically)")
        a = core.check_actions(actions)
        same_step = self.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
        if not same_step and self._needs_reset.any():
            active = ~self._needs_reset
            core.step(a, active)
            rows = np.flatnonzero(self._needs_reset)
            core.reset_indices(rows, self.np_random)
            core.reward[rows] = 0.0
            core.terminated[rows] = False
            core.truncated[rows] = False
            core.cost[rows] = 0.0
            core.constraints[rows] = 0.0
        else:
            core.step(a)
        terminated = core.terminated.copy()
        truncated = core.truncated.copy()
        rewards = core.reward.copy()
        done = terminated | truncated
        info = {"cost": core.cost.copy(), "constraints": core.constraint_info(),
                "phase": core.env[:, M_PHASE].astype(np.int64)}
        if done.any():
            info["metrics"] = core.metrics_arrays(done)
            info["_metrics"] = done
        if same_step and done.any():
            final_obs = core.observations(self.np_random)
            rows = np.flatnonzero(done)
            core.reset_indices(rows, self.np_random)
            info["final_obs"] = final_obs
            info["_final_obs"] = done
            info["final_info"] = {"metrics": info["metrics"], "_metrics": done}
            info["_final_info"] = done
        obs = core.observations(self.np_random)
        self._needs_reset = done
        return obs, rewards, terminated, truncated, info
