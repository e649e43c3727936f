"""Policy files execute nothing: a verified manifest, an allow-list, pickles only on request."""

import json
import pickle
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from clutch_gym.training import policy_io
from clutch_gym.training.agent import PPOAgent

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = [ROOT / "clutch_gym" / "policies" / "ppo_launch_upshift",
           ROOT / "clutch_gym" / "policies" / "ppo_launch_upshift_vehicle",
           ROOT / "clutch_gym" / "policies" / "ppo_launch_upshift_robust"]


class _Payload:
    """Unpickling this writes a marker file: what a tampered pickle could do instead."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "code ran"))


@pytest.fixture
def policy_copy(tmp_path):
    dst = tmp_path / "policy"
    shutil.copytree(SHIPPED[0], dst)
    return dst


@pytest.mark.parametrize("folder", SHIPPED, ids=lambda p: p.name)
def test_shipped_policies_are_pickle_free_and_verified(folder):
    assert not list(folder.glob("*.zip")) and not list(folder.glob("*.pkl"))
    manifest = policy_io.verify_manifest(folder)
    assert set(manifest["files"]) == {p.name for p in folder.iterdir()} - {"manifest.json"}


def test_a_changed_byte_is_refused_naming_the_file(policy_copy):
    weights = policy_copy / "policy.safetensors"
    data = bytearray(weights.read_bytes())
    data[-5] ^= 0x01                   # one weight's bit, the file still parses
    weights.write_bytes(bytes(data))
    with pytest.raises(policy_io.PolicyFileError, match=r"policy\.safetensors.*SHA-256"):
        PPOAgent.load(policy_copy)


def test_a_spec_naming_a_class_outside_the_allow_list_is_refused(policy_copy):
    spec = json.loads((policy_copy / "policy.json").read_text())
    spec["policy_kwargs"]["activation_fn"] = "os.system"
    (policy_copy / "policy.json").write_text(json.dumps(spec))
    policy_io.write_manifest(policy_copy)          # a consistent, but hostile, folder
    with pytest.raises(policy_io.PolicyFileError, match="activation_fn 'os.system'"):
        PPOAgent.load(policy_copy)


def test_a_manifest_pointing_outside_its_folder_is_refused(policy_copy, tmp_path):
    outside = tmp_path / "outside.json"
    outside.write_text("{}")
    manifest = json.loads((policy_copy / "manifest.json").read_text())
    manifest["files"]["../outside.json"] = {"sha256": policy_io.sha256_file(outside)}
    (policy_copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(policy_io.PolicyFileError, match="outside.json"):
        policy_io.verify_manifest(policy_copy)


def test_a_missing_or_unlisted_weights_file_is_refused(policy_copy):
    manifest = json.loads((policy_copy / "manifest.json").read_text())
    del manifest["files"]["policy.safetensors"]
    (policy_copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(policy_io.PolicyFileError, match="does not list policy.safetensors"):
        PPOAgent.load(policy_copy)
    (policy_copy / "manifest.json").unlink()
    with pytest.raises(policy_io.PolicyFileError, match="no manifest.json"):
        PPOAgent.load(policy_copy)


def _sb3_files(folder: Path):
    """A real SB3 model.zip and vecnormalize.pkl from a small untrained PPO."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from clutch_gym.envs.sb3 import ClutchSB3VecEnv

    venv = VecNormalize(ClutchSB3VecEnv(num_envs=2, manoeuvre="launch"))
    venv.seed(0)
    venv.reset()
    for _ in range(20):                               # non-trivial statistics
        venv.step(np.zeros((2, 2), np.float32))
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=16, seed=0, device="cpu",
                policy_kwargs={"net_arch": [8, 8]})
    folder.mkdir(parents=True, exist_ok=True)
    model.save(str(folder / "model.zip"))
    venv.save(str(folder / "vecnormalize.pkl"))
    return folder


def test_a_tampered_pickle_is_refused_and_runs_nothing(tmp_path):
    folder = _sb3_files(tmp_path / "sb3")
    marker = tmp_path / "marker"
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(policy_io.UnsafePolicyError, match="trust_pickle"):
        PPOAgent.load(folder)
    with pytest.raises(policy_io.UnsafePolicyError, match="executes any code"):
        PPOAgent.load(folder / "model.zip", folder / "vecnormalize.pkl")
    assert not marker.exists()
    # the same file with the explicit opt-in: the warning names the risk, and the risk is real
    with pytest.warns(UserWarning, match="executes any code"):
        PPOAgent.load(folder, trust_pickle=True)
    assert marker.read_text() == "code ran"


def test_convert_sb3_keeps_every_action(tmp_path):
    folder = _sb3_files(tmp_path / "sb3")
    with pytest.raises(policy_io.UnsafePolicyError):
        policy_io.convert_sb3(folder, tmp_path / "safe")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        original = PPOAgent.load(folder, trust_pickle=True)
        policy_io.convert_sb3(folder, tmp_path / "safe", trust_pickle=True)
    converted = PPOAgent.load(tmp_path / "safe")
    assert converted.obs_rms is not None
    rng = np.random.default_rng(0)
    for _ in range(50):
        obs = rng.normal(0.0, 200.0, 14).astype(np.float32)
        np.testing.assert_array_equal(original.act(obs), converted.act(obs))


def test_convert_policy_cli_requires_the_flag(tmp_path, capsys):
    folder = _sb3_files(tmp_path / "sb3")
    assert policy_io.main([str(folder), "--out", str(tmp_path / "safe")]) == 2
    assert "--trust-pickle" in capsys.readouterr().err
    assert not (tmp_path / "safe").exists()


def test_benchmark_refuses_tampered_policies_before_running_a_row(tmp_path, policy_copy,
                                                                  capsys):
    """The benchmark exited 0 with a normal row after running a tampered pickle's code."""
    from clutch_gym.eval.benchmark import main as benchmark_main

    folder = _sb3_files(tmp_path / "sb3")
    marker = tmp_path / "marker"
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    out = tmp_path / "bench"
    args = ["--out", str(out), "--seeds", "1", "--theta-cm", "80", "--backend", "serial",
            "--no-plots"]
    assert benchmark_main(args + ["--controllers", f"evil={folder}"]) == 2
    assert "--trust-pickle" in capsys.readouterr().err
    assert not marker.exists() and not (out / "benchmark.csv").exists()
    (policy_copy / "policy.json").write_text("{}")
    assert benchmark_main(args + ["--controllers", f"changed={policy_copy}"]) == 2
    assert "SHA-256" in capsys.readouterr().err and not (out / "benchmark.csv").exists()
