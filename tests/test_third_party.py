"""Issue 12: the envs work with the RL tools researchers already use (each skipped if the
tool is not installed; the ``thirdparty`` extra installs them)."""

import gymnasium as gym
import numpy as np
import pytest

import clutch_gym  # noqa: F401
from clutch_gym.envs.core import INFO_KEYS

ID = "clutch_gym:ClutchGym/Launch-v0"


def test_minari_records_infos_and_recovers_the_environment(tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    pytest.importorskip("jax")
    from minari import DataCollector

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    params = clutch_gym.ClutchParams().replace(vehicle={"mass_kg": 1400.0})
    env = DataCollector(gym.make(ID, params=params, max_episode_steps=30), record_infos=True)
    for seed in range(3):
        env.reset(seed=seed)
        done = False
        while not done:
            *_, te, tr, _ = env.step(env.action_space.sample())
            done = te or tr
    dataset = env.create_dataset(dataset_id="clutchgym/launch/test-v0", algorithm_name="random")
    assert dataset.total_episodes == 3
    episode = next(dataset.iterate_episodes())
    assert set(INFO_KEYS) <= set(episode.infos)
    assert len(episode.infos["time_s"]) == len(episode.rewards) + 1   # reset + every step
    recovered = dataset.recover_environment()
    assert recovered.unwrapped.params == params
    minari.delete_dataset("clutchgym/launch/test-v0")


def test_torchrl_gymenv_with_num_envs_and_info_reader():
    """TorchRL fills the final observation of rows that did not end with zeros and checks it
    against the Box: every bound must include 0 (the set-points' low was idle, 100 rad/s)."""
    pytest.importorskip("torchrl")
    import torch
    from torchrl.data import Unbounded
    from torchrl.envs import GymEnv
    from torchrl.envs.libs.gym import default_info_dict_reader

    env = GymEnv(ID, num_envs=4)
    assert env.rollout(3).batch_size == (4, 3)        # the zero-filled final obs is in-space
    keys = ["time_s", "cost", "constraint_stall", "engagement_time_s"]
    # with num_envs TorchRL cannot infer the info specs' batch shape: give them
    specs = {k: Unbounded(shape=(4,), dtype=torch.float64) for k in keys}
    env.set_info_dict_reader(default_info_dict_reader(keys, spec=specs))
    td = env.rollout(5)
    assert td.batch_size == (4, 5)
    assert td["next", "time_s"].shape == (4, 5)
    np.testing.assert_allclose(td["next", "time_s"][:, -1].numpy(), 0.05)
    env.close()


def test_torchrl_reads_every_info_key_of_the_single_env():
    pytest.importorskip("torchrl")
    from torchrl.envs import GymEnv
    from torchrl.envs.libs.gym import default_info_dict_reader

    env = GymEnv(ID)
    env.set_info_dict_reader(default_info_dict_reader())   # all keys, inferred
    td = env.rollout(3)
    assert set(INFO_KEYS) <= set(td["next"].keys())


def test_tianshou_collector_fills_a_buffer_without_nulls():
    """Tianshou's trainer raises on any NaN or None in the buffer (``buffer.hasnull()``),
    info included: the info must hold neither, at any step."""
    pytest.importorskip("tianshou")
    from tianshou.algorithm.algorithm_base import RandomActionPolicy
    from tianshou.data import Collector, VectorReplayBuffer
    from tianshou.env import DummyVectorEnv

    envs = DummyVectorEnv([lambda: gym.make(ID, temperatures="144_110",
                                            max_episode_steps=40) for _ in range(2)])
    policy = RandomActionPolicy(envs.action_space[0])
    buffer = VectorReplayBuffer(400, 2)
    collector = Collector(policy, envs, buffer, raise_on_nan_in_buffer=True)
    collector.reset(reset_buffer=True)
    stats = collector.collect(n_episode=4)
    assert stats.n_collected_episodes >= 4
    assert not buffer.hasnull()
    assert set(INFO_KEYS) <= set(buffer.info.keys())


def test_the_suite_never_imports_rl_zoo3_in_process():
    """rl_zoo3's import patches gymnasium.wrappers.TimeLimit for the whole process; the Minari
    tests (same keys at every step) must not run after it. The zoo tests use subprocesses."""
    import gymnasium.wrappers

    assert gymnasium.wrappers.TimeLimit.__module__.startswith("gymnasium"), \
        gymnasium.wrappers.TimeLimit.__module__
