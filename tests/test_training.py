"""Training entry point: run, save, resume, determinism, and the PPO agent's protocol."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import clutch_gym  # noqa: F401
from clutch_gym.baselines.protocol import Controller
from clutch_gym.training.agent import PPOAgent
from clutch_gym.training.train import ConfigError, load_config, train

CONFIG = Path(__file__).parent / "data" / "ppo_tiny.yaml"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    train(CONFIG, out, progress=False)
    return out


def _weights(folder):
    from safetensors.torch import load_file

    return load_file(str(Path(folder) / "policy.safetensors"))


def _assert_same_weights(a_folder, b_folder, prefix=""):
    import torch

    a, b = _weights(a_folder), _weights(b_folder)
    assert a.keys() == b.keys()
    for k in a:
        if k.startswith(prefix):
            assert torch.equal(a[k], b[k]), k


def test_training_writes_safe_policy_checkpoints_and_metadata(run_dir):
    for name in ("policy/policy.safetensors", "policy/policy.json", "policy/manifest.json",
                 "policy/metadata.json", "best/manifest.json", "metadata.json",
                 "evaluations.json"):
        assert (run_dir / name).exists(), name
    # nothing a loader would have to unpickle
    assert not list(run_dir.rglob("*.pkl")) and not list(run_dir.rglob("*.zip"))
    meta = json.loads((run_dir / "metadata.json").read_text())
    assert meta["timesteps"] >= 1024 and meta["seed"] == 3
    assert meta["config"]["env_id"] == "ClutchGym/Launch-v0"
    assert 0.0 < meta["env_time_fraction"] < 1.0
    assert {"torch", "stable_baselines3", "gymnasium", "clutch_gym"} <= set(meta["versions"])
    assert json.loads((run_dir / "policy" / "metadata.json").read_text()) == meta
    steps = sorted(p.name for p in (run_dir / "checkpoints").iterdir())
    assert steps == ["step_000000000512", "step_000000001024"], steps
    evaluations = json.loads((run_dir / "evaluations.json").read_text())
    assert evaluations and "80_80" in evaluations[-1]["pairs"]


def test_resume_continues_from_the_last_checkpoint(run_dir, tmp_path, capsys):
    import shutil

    out = tmp_path / "resumed"
    shutil.copytree(run_dir, out)
    train(CONFIG, out, resume=True, n_timesteps=2048, progress=False)
    assert "resuming from" in capsys.readouterr().out
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["resumed_from"] is not None and "step_000000001024" in meta["resumed_from"]
    assert meta["timesteps"] >= 2048
    assert meta["wall_time_s"] > meta["wall_time_this_run_s"]  # earlier wall time carried


def test_same_seed_same_policy(run_dir, tmp_path):
    train(CONFIG, tmp_path, progress=False)
    _assert_same_weights(run_dir / "policy", tmp_path / "policy")


def test_killed_run_resumes_to_the_weights_of_the_uninterrupted_run(tmp_path):
    """SIGKILL a training process right after its first checkpoint; ``--resume`` must end
    with the uninterrupted run's weights, bit for bit (every generator and the optimizer,
    VecNormalize and vector-env state restored)."""
    import signal
    import subprocess
    import sys
    import time

    reference = tmp_path / "reference"
    train(CONFIG, reference, n_timesteps=2048, progress=False)
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "clutch_gym.training.train",
                             "--config", str(CONFIG), "--out", str(killed),
                             "--timesteps", "2048", "--no-progress"],
                            cwd=Path(__file__).resolve().parents[1],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not list((killed / "checkpoints").glob("step_*")):
        assert proc.poll() is None and time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "policy").exists(), "the run finished before the kill"
    train(CONFIG, killed, resume=True, n_timesteps=2048, progress=False)
    meta = json.loads((killed / "metadata.json").read_text())
    assert meta["resumed_from"] is not None
    _assert_same_weights(reference / "policy", killed / "policy")
    evaluations = json.loads((killed / "evaluations.json").read_text())
    assert [e["timesteps"] for e in evaluations] == [
        e["timesteps"] for e in json.loads((reference / "evaluations.json").read_text())]


def test_resume_skips_an_incomplete_checkpoint_and_says_why(run_dir, tmp_path, capsys):
    """A kill while a checkpoint is written leaves, at worst, a temporary folder (ignored) or
    -- on a file system without atomic rename -- a checkpoint whose files do not match its
    manifest: resume takes the newest complete one and names the one it skipped."""
    import shutil

    out = tmp_path / "run"
    shutil.copytree(run_dir, out)
    ckpts = out / "checkpoints"
    broken = ckpts / "step_000000001536"
    shutil.copytree(ckpts / "step_000000001024", broken)
    (broken / "state.safetensors").write_bytes(b"")            # truncated by the kill
    shutil.copytree(ckpts / "step_000000001024", ckpts / ".step_000000002048.x1y2.tmp")
    no_manifest = ckpts / "step_000000002048"
    shutil.copytree(ckpts / "step_000000001024", no_manifest)
    (no_manifest / "manifest.json").unlink()
    train(CONFIG, out, resume=True, n_timesteps=1536, progress=False)
    printed = capsys.readouterr().out
    assert "skipping incomplete checkpoint" in printed and "step_000000001536" in printed
    assert "step_000000002048" in printed and "manifest" in printed
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["resumed_from"].endswith("step_000000001024")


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
    import yaml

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
    # the network is the source's; the observation statistics went on adapting (training=True)
    _assert_same_weights(run_dir / "policy", out / "policy", prefix="policy.")
    cfg["init_from"] = str(tmp_path / "nowhere")
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ConfigError, match="init_from"):
        load_config(path)
    pickled = tmp_path / "sb3"
    pickled.mkdir()
    (pickled / "model.zip").write_bytes(b"PK")
    cfg["init_from"] = str(pickled)
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ConfigError, match="convert-policy"):
        load_config(path)
