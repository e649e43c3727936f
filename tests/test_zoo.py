"""rl_zoo3 compatibility both ways (issue 12): the shipped hyperparameter files are zoo files
(rl_zoo3.train accepts them and its output benchmarks as trained), and ``clutch-gym train``
reads the same files, the ``clutch_gym:`` prefix, and trains SAC and TQC."""

import importlib.util
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
import yaml

from clutch_gym.eval import benchmark as B
from clutch_gym.training import hyperparams, train

ENV_ID = "ClutchGym/LaunchUpshift-v0"
ENV = "ClutchGym-LaunchUpshift-v0"


def _zoo_train(tmp_path, algo, conf, *params):
    # find, not import: importing rl_zoo3 patches gymnasium's TimeLimit for the whole process
    # (rl_zoo3.gym_patches adds "TimeLimit.truncated" to the last step's info), which broke
    # the Minari tests that ran later on the same worker
    if importlib.util.find_spec("rl_zoo3") is None:
        pytest.skip("rl_zoo3 is not installed")
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", algo, "--env", ENV_ID,
           "--gym-packages", "clutch_gym", "--conf-file", conf, "--log-folder",
           str(tmp_path / "logs"), "--eval-freq", "-1", "--seed", "0", "--device", "cpu",
           "-n", "64", "-params", "n_envs:1", *params]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    return tmp_path / "logs" / algo / f"{ENV}_1"


def test_rl_zoo3_trains_from_the_shipped_ppo_file_and_the_benchmark_reads_it(tmp_path):
    """rl_zoo3 rejected training/configs/*.yaml."""
    run = _zoo_train(tmp_path, "ppo", str(hyperparams.path("ppo")), "n_steps:64",
                     "batch_size:64", "n_epochs:1", 'policy_kwargs:"dict(net_arch=[8])"')
    stats = run / ENV
    assert (run / f"{ENV}.zip").is_file() and (stats / "vecnormalize.pkl").is_file()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        agent = B.make_controller(f"zoo=ppo:{tmp_path / 'logs'}", trust_pickle=True)
    import pickle

    with open(stats / "vecnormalize.pkl", "rb") as fh:
        vn = pickle.load(fh)
    np.testing.assert_array_equal(agent.obs_rms.mean, vn.obs_rms.mean)
    # zoo's config.yml env_kwargs (its OrderedDict dump, read without UnsafeLoader)
    shipped = hyperparams.load("ppo")[ENV_ID]
    assert agent.files.env_kwargs == shipped["env_kwargs"]
    assert vn.gamma == shipped["gamma"]  # zoo gave VecNormalize the algorithm's gamma
    rows = B.benchmark(tmp_path / "bench", [f"zoo=ppo:{run}"], [0], theta_cm=(80.0,),
                       backend="serial", progress=False, plots=False, trust_pickle=True)
    assert rows[0]["controller"] == "zoo" and rows[0]["manoeuvre"] == "launch_upshift"


def test_rl_zoo3_reads_the_sac_file_as_a_module(tmp_path):
    run = _zoo_train(tmp_path, "sac", "clutch_gym.training.hyperparams.sac",
                     "learning_starts:32", "buffer_size:1000", "batch_size:16",
                     "gradient_steps:1", 'policy_kwargs:"dict(net_arch=[8])"')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        agent = B.make_controller(f"s=sac:{run}", trust_pickle=True)
    assert agent.algo == "sac" and agent.obs_rms is not None


def test_shipped_zoo_files_match_the_clutch_gym_config():
    """One set of values: the zoo PPO file is the shipped clutch-gym config."""
    zoo = train.load_config("shipped:ppo")
    ours = train.load_config("shipped:ppo_launch_upshift")
    assert zoo["_format"] == "rl_zoo3" and zoo["algo"] == "ppo"
    for key in ("env_id", "n_envs", "n_timesteps", "policy", "env_kwargs", "hyperparams"):
        assert zoo[key] == ours[key], key
    assert zoo["normalize"] == ours["normalize"]
    assert train.load_config("shipped:sac")["algo"] == "sac"
    assert train.load_config("shipped:tqc")["algo"] == "tqc"


def _zoo_file(tmp_path, algo, entry, key="clutch_gym:ClutchGym/Launch-v0"):
    path = tmp_path / f"{algo}.yml"
    path.write_text(yaml.safe_dump({key: entry}))
    return path


ENV_KW = {"temperatures": {"theta_cm_C": [80.0, 350.0]}}


def test_clutch_gym_train_reads_a_zoo_file_with_the_prefix(tmp_path, capsys):
    """clutch-gym train rejected zoo files and the clutch_gym: prefix."""
    path = _zoo_file(tmp_path, "ppo", {
        "n_envs": 2, "n_timesteps": 64, "policy": "MlpPolicy", "normalize": True,
        "env_kwargs": ENV_KW, "n_steps": 32, "batch_size": 64, "n_epochs": 1, "gamma": 0.98,
        "learning_rate": "lin_3e-4",
        "policy_kwargs": "dict(net_arch=[8], activation_fn=nn.ReLU)"})
    out = tmp_path / "run"
    assert train.main(["--config", str(path), "--out", str(out), "--no-progress"]) == 0
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["config"]["env_id"] == "ClutchGym/Launch-v0"
    assert meta["config"]["normalize"] == {"norm_obs": True, "norm_reward": True, "gamma": 0.98}
    assert (out / "policy" / "manifest.json").is_file()  # PPO: the pickle-free format
    spec = json.loads((out / "policy" / "policy.json").read_text())
    assert spec["policy_kwargs"]["activation_fn"] == "ReLU"
    bad = _zoo_file(tmp_path, "bad", {"n_timesteps": 10, "env_wrapper": "x.Wrapper"})
    assert train.main(["--config", str(bad), "--out", str(tmp_path / "b")]) == 2
    assert "env_wrapper not supported" in capsys.readouterr().err
    two = tmp_path / "two.yml"
    two.write_text(yaml.safe_dump({"ClutchGym/Launch-v0": {"n_timesteps": 1},
                                   "ClutchGym/Upshift-v0": {"n_timesteps": 1}}))
    assert train.main(["--config", str(two), "--out", str(tmp_path / "c")]) == 2
    assert "pick one with --env" in capsys.readouterr().err
    assert train.load_config(two, env_id="clutch_gym:ClutchGym/Upshift-v0")["env_id"] == \
        "ClutchGym/Upshift-v0"


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_clutch_gym_train_trains_off_policy_algorithms(algo, tmp_path, capsys):
    """clutch-gym train trained PPO only."""
    if algo == "tqc":
        pytest.importorskip("sb3_contrib")
    entry = {"n_envs": 2, "n_timesteps": 64, "policy": "MlpPolicy", "env_kwargs": ENV_KW,
             "learning_starts": 32, "buffer_size": 1000, "batch_size": 16,
             "normalize": "dict(norm_obs=True, norm_reward=False)",
             "policy_kwargs": "dict(net_arch=[8])"}
    path = _zoo_file(tmp_path, "anything", entry)
    out = tmp_path / "run"
    assert train.main(["--config", str(path), "--out", str(out), "--algo", algo,
                       "--no-progress"]) == 0
    assert (out / "policy" / "model.zip").is_file()
    assert not list((out / "checkpoints").glob("step_*"))  # no resume: no checkpoints
    meta = json.loads((out / "policy" / "metadata.json").read_text())
    assert meta["config"]["algo"] == algo and meta["timesteps"] >= 64
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        agent = B.make_controller(f"{algo}={out}", trust_pickle=True)
    assert agent.algo == algo and agent.obs_rms is not None
    assert train.main(["--config", str(path), "--out", str(out), "--algo", algo,
                       "--resume"]) == 2
    assert "do not resume" in capsys.readouterr().err
