"""The wheel: one import name, the shipped policies and configs inside, a licence, and the
policies load by name from the installed package alone."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(ROOT),
                    "-w", str(out)], check=True, capture_output=True, cwd=out)
    (path,) = out.glob("clutch_gym-*.whl")
    return path


def test_wheel_installs_one_project_owned_import_name(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"clutch_gym"}, top        # no top-level baselines / eval / training
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)


def test_wheel_ships_policies_and_configs(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for policy in ("ppo_launch_upshift", "ppo_launch_upshift_vehicle",
                   "ppo_launch_upshift_robust"):
        for f in ("manifest.json", "policy.json", "policy.safetensors", "metadata.json"):
            assert f"clutch_gym/policies/{policy}/{f}" in names, (policy, f)
    for config in ("ppo_launch_upshift", "ppo_launch_upshift_vehicle",
                   "ppo_launch_upshift_robust"):
        assert f"clutch_gym/training/configs/{config}.yaml" in names


def test_shipped_names_resolve_from_the_unpacked_wheel_alone(wheel, tmp_path):
    """``shipped:<name>`` from an installed wheel (here unpacked, the repository not on the
    path): the policy verifies against its manifest and loads; the config reads."""
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = ("import clutch_gym, sys; assert clutch_gym.__file__.startswith(sys.argv[1]);"
            "from clutch_gym.training.agent import PPOAgent;"
            "from clutch_gym.training.train import load_config;"
            "a = PPOAgent.load('shipped:ppo_launch_upshift'); assert a.obs_rms is not None;"
            "c = load_config('shipped:ppo_launch_upshift_vehicle');"
            "assert c['init_from'] == 'shipped:ppo_launch_upshift'; print('ok')")
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    result = subprocess.run([sys.executable, "-c", code, str(site)], capture_output=True,
                            text=True, cwd=tmp_path, env=env)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr[-2000:]
