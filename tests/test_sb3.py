"""Tests of the stable-baselines3 VecEnv adapter ClutchSB3VecEnv."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import VecEnv, VecNormalize  # noqa: E402

from clutch_gym.envs.sb3 import ClutchSB3VecEnv  # noqa: E402

STALL = np.array([-1.0, 1.0])
GENTLE = np.array([-0.6, -1.0])


def _stall_row0(n):
    a = np.tile(GENTLE, (n, 1))
    a[0] = STALL
    return a


def test_vecenv_protocol_and_episode_info():
    venv = ClutchSB3VecEnv(num_envs=4, manoeuvre="launch", temperatures="144_110")
    assert isinstance(venv, VecEnv)
    assert venv.num_envs == 4
    assert venv.observation_space.shape == (14,)
    assert venv.action_space.shape == (2,)
    obs = venv.reset()
    assert obs.shape == (4, 14)
    actions = _stall_row0(4)
    total, length = 0.0, 0
    for _ in range(200):
        obs, rewards, dones, infos = venv.step(actions)
        assert obs.shape == (4, 14)
        assert rewards.shape == (4,) and dones.shape == (4,)
        assert isinstance(infos, list) and len(infos) == 4
        assert all(isinstance(i, dict) and "cost" in i for i in infos)
        total += float(rewards[0])
        length += 1
        if dones[0]:
            break
    else:
        pytest.fail("the stall policy did not end row 0")
    assert not dones[1:].any()
    info = infos[0]
    assert "terminal_observation" in info and "episode" in info
    assert info["terminal_observation"].shape == (14,)
    assert info["terminal_observation"][0] < 80.0  # the stalled engine
    assert obs[0, 0] == pytest.approx(100.0, abs=1.0)  # reset in the same step (idle)
    assert info["TimeLimit.truncated"] is False
    assert info["episode"]["l"] == length
    assert info["episode"]["r"] == pytest.approx(total, rel=1e-5)
    assert info["metrics"]["stalled"]
    assert all("terminal_observation" not in i for i in infos[1:])


def test_time_limit_truncation_is_flagged():
    venv = ClutchSB3VecEnv(num_envs=2, manoeuvre="launch", temperatures="144_110",
                           max_episode_steps=30)
    venv.reset()
    for _k in range(30):
        obs, rewards, dones, infos = venv.step(np.tile(GENTLE, (2, 1)))
    assert dones.all()
    assert all(i["TimeLimit.truncated"] is True for i in infos)
    assert all(i["episode"]["l"] == 30 for i in infos)


def test_seed_makes_episodes_reproducible():
    actions = np.random.default_rng(1).uniform(-1, 1, (30, 4, 2))

    def run(seed):
        venv = ClutchSB3VecEnv(num_envs=4, manoeuvre="launch")
        venv.seed(seed)
        out = [venv.reset()]
        for a in actions:
            out.append(venv.step(a)[0])
        return np.array(out)

    first = run(5)
    np.testing.assert_array_equal(first, run(5))
    assert not np.array_equal(first, run(6))  # temperatures are drawn from the seed


def test_ppo_smoke_and_vecnormalize():
    from stable_baselines3 import PPO

    venv = ClutchSB3VecEnv(num_envs=4, manoeuvre="launch")
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, device="cpu",
                seed=0)
    model.learn(256)
    assert model.num_timesteps >= 256
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (4, 2)

    norm = VecNormalize(ClutchSB3VecEnv(num_envs=4, manoeuvre="launch"))
    obs = norm.reset()
    assert obs.shape == (4, 14) and np.isfinite(obs).all()
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs, rewards, dones, infos = norm.step(rng.uniform(-1, 1, (4, 2)))
        assert obs.shape == (4, 14) and np.isfinite(obs).all()
        assert np.isfinite(rewards).all()
    assert norm.obs_rms.count > 20
    assert np.abs(obs).max() <= norm.clip_obs


@pytest.mark.parametrize("shape", [(2, 4), (8,), (1, 8), (4, 1, 2), (4, 3)])
def test_wrongly_shaped_action_batches_are_refused(shape):
    """Four envs take (4, 2); a (2, 4) or (8,) batch used to be reshaped into rows that
    mixed one env's engine command with another's clutch (issue 11)."""
    venv = ClutchSB3VecEnv(num_envs=4, manoeuvre="launch", temperatures="80_80")
    venv.reset()
    bad = np.zeros(shape)
    with pytest.raises(ValueError, match=r"shape \(4, 2\).*got \(" + ", ".join(
            str(k) for k in shape) + r",?\)"):
        venv.step(bad)
    obs, _, _, _ = venv.step(np.zeros((4, 2)))  # the right shape still steps
    assert obs.shape == (4, 14)
