"""Tests of the native batched environment ClutchVectorEnv."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import clutch_gym  # noqa: F401  (registers the ids)
from clutch_gym.envs.clutch_env import ClutchEnv
from clutch_gym.envs.core import CONSTRAINT_NAMES, METRIC_NAMES
from clutch_gym.envs.vector_env import ClutchVectorEnv

IDS = {"ClutchGym/Launch-v0": 500, "ClutchGym/Upshift-v0": 300,
       "ClutchGym/LaunchUpshift-v0": 1000}
STALL = np.array([-1.0, 1.0])
GENTLE = np.array([-0.6, -1.0])  # neither stalls nor engages
IDLE = 100.0
T_IN_PHASE = 13


def make_vec(env_id, n, **kwargs):
    return gymnasium.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                              **kwargs)


@pytest.mark.parametrize("env_id", list(IDS))
def test_make_vec_returns_native_vector_env(env_id):
    venv = make_vec(env_id, 8)
    assert isinstance(venv, ClutchVectorEnv)
    assert venv.num_envs == 8
    assert venv.max_episode_steps == IDS[env_id]  # the registration's limit is passed on
    obs, info = venv.reset(seed=0)
    assert obs.shape == (8, 14) and obs.dtype == np.float32
    assert venv.observation_space.shape == (8, 14)
    assert venv.observation_space.contains(obs)
    assert venv.single_observation_space.shape == (14,)
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs, rewards, terminated, truncated, info = venv.step(
            rng.uniform(-1, 1, (8, 2)).astype(np.float32))
        assert venv.observation_space.contains(obs)
        assert rewards.shape == terminated.shape == truncated.shape == (8,)
        assert info["cost"].shape == (8,)
        assert all(info[f"constraint_{n}"].shape == (8,) for n in CONSTRAINT_NAMES)


def test_same_seed_same_batches():
    actions = np.random.default_rng(3).uniform(-1, 1, (200, 8, 2))
    runs = []
    for _ in range(2):
        venv = make_vec("ClutchGym/LaunchUpshift-v0", 8, temperatures="random")
        obs, _ = venv.reset(seed=77)
        out = [[obs], [], [], []]
        for a in actions:
            obs, r, te, tr, _ = venv.step(a)
            for lst, v in zip(out, (obs, r, te, tr), strict=True):
                lst.append(v)
        runs.append([np.array(x) for x in out])
    for x, y in zip(*runs, strict=True):
        np.testing.assert_array_equal(x, y)
    # the rows are not copies of one another (temperatures differ per row)
    assert len(np.unique(runs[0][0][50][:, 0])) > 1


def test_rows_equal_single_env_episodes():
    n = 3
    rng = np.random.default_rng(8)
    actions = np.stack([rng.uniform(-0.5, 1.0, (500, n)), rng.uniform(-1.0, 1.0, (500, n))],
                       axis=-1).astype(np.float32)
    # the vector env with all threads, until the first episode end of any row
    venv = ClutchVectorEnv(num_envs=n, manoeuvre="launch", temperatures="144_110")
    obs, _ = venv.reset(seed=0)
    v_obs, v_rew, v_end = [obs], [], []
    for k in range(500):
        obs, r, te, tr, _ = venv.step(actions[k])
        v_obs.append(obs)
        v_rew.append(r)
        v_end.append(np.stack([te, tr], axis=1))
        if (te | tr).any():
            break
    v_obs, v_rew, v_end = np.array(v_obs), np.array(v_rew), np.array(v_end)
    steps = len(v_rew)
    assert steps > 20
    assert not np.allclose(v_obs[-1, 0], v_obs[-1, 1])  # different actions, different rows
    # each row against its own single env
    for i in range(n):
        env = ClutchEnv(manoeuvre="launch", temperatures="144_110")
        obs, _ = env.reset(seed=i)
        np.testing.assert_allclose(v_obs[0, i], obs, atol=1e-5)
        for k in range(steps):
            obs, r, te, tr, _ = env.step(actions[k, i])
            np.testing.assert_allclose(v_obs[k + 1, i], obs, atol=1e-5,
                                       err_msg=f"row {i} step {k}")
            assert abs(v_rew[k, i] - r) <= 1e-9, (i, k, v_rew[k, i], r)
            assert (bool(v_end[k, i, 0]), bool(v_end[k, i, 1])) == (te, tr), (i, k)


def _run_until_row0_ends(venv, absent_key):
    """Step the stall-and-gentle policy until row 0 terminates; ``absent_key`` must not be
    in info before that. Returns the step result of the ending step."""
    venv.reset(seed=0)
    actions = _stall_and_gentle(3)
    for _ in range(200):
        result = venv.step(actions)
        if result[2][0]:
            return result
        assert absent_key not in result[4]
    pytest.fail("the stall policy did not terminate row 0")


def _stall_and_gentle(n):
    a = np.tile(GENTLE, (n, 1))
    a[0] = STALL
    return a


def test_next_step_autoreset():
    venv = ClutchVectorEnv(num_envs=3, manoeuvre="launch", temperatures="144_110")
    assert venv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    actions = _stall_and_gentle(3)
    obs, rewards, terminated, truncated, info = _run_until_row0_ends(venv, "final_info")
    assert obs[0, 0] < 80.0
    assert not terminated[1:].any() and not truncated.any()
    assert set(METRIC_NAMES) <= set(info)   # every step: the episodes so far
    np.testing.assert_array_equal(info["stalled"], [True, False, False])
    np.testing.assert_array_equal(venv.final_metrics["stalled"], [True, False, False])
    assert np.isnan(venv.final_metrics["episode_time_s"][1:]).all()  # rows still running
    t_row1 = obs[1, T_IN_PHASE]

    # next step: row 0 restarts (its action ignored), the others keep going
    obs, rewards, terminated, truncated, info = venv.step(actions)
    assert rewards[0] == 0.0
    assert not terminated[0] and not truncated[0]
    assert obs[0, T_IN_PHASE] < 0.02
    assert obs[0, 0] == pytest.approx(IDLE, abs=1.0)
    assert obs[1, T_IN_PHASE] == pytest.approx(t_row1 + 0.01, abs=1e-4)
    assert rewards[1] != 0.0
    assert not info["stalled"][0] and info["time_s"][0] == 0.0   # the new episode's reset info
    # and the step after that is a normal step of the new episode
    obs, rewards, terminated, truncated, info = venv.step(actions)
    assert rewards[0] != 0.0
    assert obs[0, T_IN_PHASE] == pytest.approx(0.01, abs=1e-4)


def test_same_step_autoreset():
    venv = ClutchVectorEnv(num_envs=3, manoeuvre="launch", temperatures="144_110",
                           autoreset_mode=AutoresetMode.SAME_STEP)
    actions = _stall_and_gentle(3)
    obs, rewards, terminated, truncated, info = _run_until_row0_ends(venv, "final_obs")
    assert rewards[0] <= -20.0
    assert "final_obs" in info
    np.testing.assert_array_equal(info["_final_obs"], [True, False, False])
    assert info["final_obs"][0][0] < 80.0  # the stalled engine
    assert obs[0, 0] == pytest.approx(IDLE, abs=1.0)  # already a fresh episode
    assert obs[0, T_IN_PHASE] < 0.02
    assert not info["stalled"][0]    # the info is the new episode's
    assert info["final_info"]["stalled"][0] and info["final_info"]["_stalled"][0]
    assert not info["final_info"]["_stalled"][1:].any()
    # the next step is the first step of the new episode
    obs, rewards, terminated, truncated, info = venv.step(actions)
    assert rewards[0] != 0.0 and not terminated[0]
    assert obs[0, T_IN_PHASE] == pytest.approx(0.01, abs=1e-4)


def test_truncation_inside_vector_env():
    venv = ClutchVectorEnv(num_envs=2, manoeuvre="launch", temperatures="144_110",
                           max_episode_steps=50)
    venv.reset(seed=0)
    actions = np.tile(GENTLE, (2, 1))
    for k in range(1, 51):
        obs, rewards, terminated, truncated, info = venv.step(actions)
        assert not terminated.any()
        if k < 50:
            assert not truncated.any(), k
    assert truncated.all()
    np.testing.assert_allclose(info["episode_time_s"], 0.5)
    np.testing.assert_allclose(venv.final_metrics["episode_time_s"], 0.5)
    obs, rewards, terminated, truncated, info = venv.step(actions)  # NEXT_STEP reset
    assert not truncated.any()
    np.testing.assert_array_equal(rewards, 0.0)
    assert np.all(obs[:, T_IN_PHASE] < 0.02)


def test_bad_actions_raise():
    venv = ClutchVectorEnv(num_envs=3, manoeuvre="launch")
    venv.reset(seed=0)
    a = np.zeros((3, 2))
    a[2, 1] = 1.5
    with pytest.raises(ValueError, match=r"\[2\]\[1\]"):
        venv.step(a)
    a[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"\[2\]\[1\]"):
        venv.step(a)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((2, 2)))


def test_random_stress_obs_in_bounds():
    n, steps = 100, 1000
    venv = ClutchVectorEnv(
        num_envs=n, manoeuvre="launch_upshift", temperatures="random",
        thermal_dynamics=True, observe_temperature=True,
        vehicle_randomization={"mass_kg": (1000, 1800), "road_grade_rad": (-0.1, 0.1),
                               "friction_scale": (0.8, 1.2)})
    low = venv.single_observation_space.low
    high = venv.single_observation_space.high
    obs, _ = venv.reset(seed=2024)
    rng = np.random.default_rng(2024)
    kind = np.arange(n) % 4  # uniform, all -1, all +1, random -1/+1 per element
    ends, phases_seen = 0, set()
    for k in range(steps):
        a = rng.uniform(-1.0, 1.0, (n, 2))
        a[kind == 1] = -1.0
        a[kind == 2] = 1.0
        a[kind == 3] = rng.choice([-1.0, 1.0], size=(int(np.sum(kind == 3)), 2))
        obs, rewards, terminated, truncated, info = venv.step(a)
        assert np.isfinite(obs).all(), k
        assert np.isfinite(rewards).all(), k
        inside = np.all((obs >= low) & (obs <= high), axis=1)
        assert inside.all(), (k, np.flatnonzero(~inside), obs[~inside])
        assert np.all(info["cost"] >= 0)
        ends += int(np.sum(terminated | truncated))
        phases_seen.update(np.unique(obs[:, 12]).tolist())
    assert ends > 0
    assert {0.0, 1.0, 2.0, 3.0} <= phases_seen  # launch, engaged, opening, synchronising


@pytest.mark.parametrize("fidelity", ["paper", "vehicle"])
def test_parallel_and_serial_kernels_agree(fidelity):
    """Batches of >= PARALLEL_MIN_ROWS run on numba's thread pool; the rows must come out
    exactly as the serial build computes them."""
    from clutch_gym._jit import PARALLEL_MIN_ROWS
    from clutch_gym.envs.core import EnvCore, env_step_batch

    n = PARALLEL_MIN_ROWS + 7
    rng = np.random.default_rng(11)
    cores = [EnvCore(n, "launch_upshift", temperatures="random", fidelity=fidelity)
             for _ in range(2)]
    for core in cores:
        core.reset_indices(np.arange(n), np.random.default_rng(5))
    for _ in range(150):
        a = rng.uniform(-1, 1, (n, 2))
        for core, kernel in zip(cores, (env_step_batch.serial, env_step_batch.parallel),
                                strict=True):
            kernel(core.states, core.param_rows, core.env, a, core._all, core.position_mode,
                   core.thermal_dynamics, core._fidelity, core.weights,
                   core.max_episode_steps, core.filters, core.obs_full, core.reward,
                   core.terminated, core.truncated, core.cost, core.constraints)
        np.testing.assert_array_equal(cores[0].states, cores[1].states)
        np.testing.assert_array_equal(cores[0].reward, cores[1].reward)
        np.testing.assert_array_equal(cores[0].obs_full, cores[1].obs_full)
    assert (cores[0].states[:, 0] != cores[0].states[0, 0]).any()
