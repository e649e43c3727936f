"""Native batched environment: N vehicles stepped in one compiled call.

``gymnasium.make_vec("clutch_gym:ClutchGym/LaunchUpshift-v0", num_envs=N,
vectorization_mode="vector_entry_point")`` returns a :class:`ClutchVectorEnv`. Spaces,
reward, termination and info are those of :mod:`clutch_gym.envs.clutch_env`; episodes are
truncated after ``max_episode_steps`` inside the vector env (as Gymnasium's own vector envs
do).

Info: the keys of the single env's info table (``INFO_KEYS``), at reset and at every step,
as arrays of shape (N,), each with Gymnasium's boolean mask ``_key`` (all True): exactly the
keys ``SyncVectorEnv`` / ``AsyncVectorEnv`` of the single env give. Seeding as theirs: row k
of ``reset(seed=s)`` draws its temperatures and vehicle from its own generator seeded s + k,
like a single env reset with seed s + k, and keeps drawing its later episodes from it
(sensor noise comes from one batched stream, so noisy observations differ from sync mode).

Autoreset follows ``autoreset_mode`` (also the attribute ``autoreset_mode``): ``NEXT_STEP``
(Gymnasium's default, as CartPole's vector env: the step after an episode ends returns the
first observation of the next one and its reset info, with reward 0, and ignores that row's
action) or ``SAME_STEP`` (the ended row is reset at once and the info shows the new
episode; its last observation is in ``info["final_obs"]`` and its last info in
``info["final_info"]`` (same keys, with ``_key`` masks true for the ended rows), masks
``_final_obs`` / ``_final_info``), which the SB3 adapter and TorchRL use. After each step
``final_metrics`` holds the NaN-convention metrics (:meth:`EnvCore.metrics_arrays`) of the
rows that ended in it (NaN elsewhere).

``reset(options=...)``: the single env's options (``temperatures``, ``mass_kg``,
``road_grade_rad``), applied to every row for the episodes that reset starts; later
autoresets go back to the constructor's settings.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils.seeding import np_random
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from clutch_gym.envs.core import EnvCore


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
        self._row_rngs: list | None = None
        #: metrics (NaN convention) of the rows that ended in the last step, else None
        self.final_metrics: dict | None = None

    @property
    def params(self):
        return self.core.params

    @property
    def autoreset_mode(self) -> AutoresetMode:
        return self.metadata["autoreset_mode"]

    def _info(self, rows: np.ndarray | None = None, mask: np.ndarray | None = None) -> dict:
        """The info of every row (or of ``rows``, into arrays of N with ``mask``) with
        Gymnasium's ``_key`` masks, as SyncVectorEnv assembles it from single envs."""
        values = self.core.info_arrays()
        info = {}
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
            for key, v in values.items():
                info[key] = v
                info[f"_{key}"] = mask
            return info
        for key, v in values.items():
            full = np.zeros(self.num_envs, dtype=v.dtype)
            full[mask] = v[mask]
            info[key] = full
            info[f"_{key}"] = mask
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        episode = self.core.parse_options(options)
        super().reset(seed=seed)
        if seed is not None or self._row_rngs is None:
            self._row_rngs = [np_random(None if seed is None else seed + k)[0]
                              for k in range(self.num_envs)]
        self.core.reset_indices(self._all_rows, self._row_rngs, episode)
        self._needs_reset[:] = False
        self._started = True
        self.final_metrics = None
        return self.core.observations(self.np_random), self._info()

    def _reset_rows(self, rows: np.ndarray) -> None:
        self.core.reset_indices(rows, [self._row_rngs[i] for i in rows])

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
            self._reset_rows(rows)
            core.reward[rows] = 0.0
            core.terminated[rows] = False
            core.truncated[rows] = False
        else:
            core.step(a)
        terminated = core.terminated.copy()
        truncated = core.truncated.copy()
        rewards = core.reward.copy()
        done = terminated | truncated
        self.final_metrics = core.metrics_arrays(done) if done.any() else None
        final = None
        if same_step and done.any():
            final_obs = core.observations(self.np_random)
            final = self._info(mask=done)
            self._reset_rows(np.flatnonzero(done))
        info = self._info()
        if final is not None:
            obs_array = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                obs_array[i] = final_obs[i]
            info["final_obs"] = obs_array
            info["_final_obs"] = done
            info["final_info"] = final
            info["_final_info"] = done
        obs = core.observations(self.np_random)
        self._needs_reset = done
        return obs, rewards, terminated, truncated, info
