"""Training entry point: run, save, resume, determinism, and the PPO agent's protocol."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import clutch_gym  # noqa: F401
from baselines.protocol import Controller
from training.agent import PPOAgent
from training.train import ConfigError, load_config, train

CONFIG = Path(__file__).parent / "data" / "ppo_tiny.yaml"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    train(CONFIG, out, progress=False)
    return out


def test_training_writes_model_stats_and_metadata(run_dir):
    for name in ("model.zip", "vecnormalize.pkl", "metadata.json", "evaluations.json"):
        assert (run_dir / name).exists(), name
    meta = json.loads((run_dir / "metadata.json").read_text())
    assert meta["timesteps"] >= 1024 and meta["seed"] == 3
    assert meta["config"]["env_id"] == "ClutchGym/Launch-v0"
    assert 0.0 < meta["env_time_fraction"] < 1.0
    assert {"torch", "stable_baselines3", "gymnasium", "clutch_gym"} <= set(meta["versions"])
    assert sorted(p.name for p in (run_dir / "checkpoints").glob("ppo_*_steps.zip"))
    evaluations = json.loads((run_dir / "evaluations.json").read_text())
    assert evaluations and "80_80" in evaluations[-1]["pairs"]


def test_resume_continues_from_the_last_checkpoint(run_dir, tmp_path):
    import shutil

    out = tmp_path / "resumed"
    shutil.copytree(run_dir, out)
    train(CONFIG, out, resume=True, n_timesteps=2048, progress=False)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["resumed_from"] is not None and "ppo_1024_steps" in meta["resumed_from"]
    assert meta["timesteps"] >= 2048
    assert meta["wall_time_s"] > meta["wall_time_this_run_s"]  # earlier wall time carried


def test_same_seed_same_policy(run_dir, tmp_path):
    from stable_baselines3 import PPO

    train(CONFIG, tmp_path, progress=False)
    a = PPO.load(run_dir / "model.zip").policy.state_dict()
    b = PPO.load(tmp_path / "model.zip").policy.state_dict()
    for k in a:
        np.testing.assert_array_equal(a[k].numpy(), b[k].numpy(), err_msg=k)


def test_agent_loads_and_acts_through_the_protocol(run_dir):
    agent = PPOAgent.load(run_dir)
    assert isinstance(agent, Controller)
    assert agent.obs_rms is not None  # VecNormalize statistics applied
    env = gym.make("ClutchGym/Launch-v0", temperatures="80_80")
    obs, info = env.reset(seed=0)
    agent.reset(0)
    for _ in range(20):
        action = agent.act(obs, info)
        assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert len(agent.compute_times) >= 1


def test_bad_configs_name_the_problem(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("env_id: ClutchGym/Drift-v0\nn_envs: 2\nn_timesteps: 10\nhyperparams: {}\n")
    with pytest.raises(ConfigError, match="env_id"):
        load_config(bad)
    bad.write_text("env_id: ClutchGym/Launch-v0\nn_envs: 2\nhyperparams: {}\n")
    with pytest.raises(ConfigError, match="n_timesteps"):
        load_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_init_from_starts_at_a_policys_weights(run_dir, tmp_path):
    """``init_from``: fine-tuning starts from a policy folder's weights and normalisation
    statistics (here the tiny run's own, on the vehicle plant), recorded in the metadata; a
    folder without a model is refused by name."""
    import torch
    import yaml
    from stable_baselines3 import PPO

    cfg = yaml.safe_load(CONFIG.read_text())
    cfg["init_from"] = str(run_dir)
    cfg["n_timesteps"] = 128
    cfg["hyperparams"]["learning_rate"] = 0.0       # no update: the weights must be the source's
    cfg["env_kwargs"]["fidelity"] = "vehicle"
    cfg.pop("eval")
    path = tmp_path / "ft.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = train(path, tmp_path / "ft", progress=False)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["initialised_from"] == str(run_dir)
    a = PPO.load(run_dir / "model.zip").policy.state_dict()
    b = PPO.load(out / "model.zip").policy.state_dict()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    cfg["init_from"] = str(tmp_path / "nowhere")
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ConfigError, match="init_from"):
        load_config(path)
