"""The PPO policies shipped in clutch_gym/policies/ load by name and drive the manoeuvre."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np

import clutch_gym  # noqa: F401
from clutch_gym.eval.rollout import run_episode
from clutch_gym.training.agent import PPOAgent

POLICY = Path(__file__).resolve().parents[1] / "clutch_gym" / "policies" / "ppo_launch_upshift"


def test_shipped_policy_has_its_provenance():
    meta = json.loads((POLICY / "metadata.json").read_text())
    for key in ("command", "config", "seed", "timesteps", "wall_time_s", "versions"):
        assert key in meta, key
    assert meta["config"]["env_id"] == "ClutchGym/LaunchUpshift-v0"
    assert meta["timesteps"] >= 1_000_000


def test_shipped_policy_completes_the_manoeuvre_without_stall():
    """Launch + upshift at (80, 80) and at (350, 250), where the paper MPC cannot launch."""
    agent = PPOAgent.load(POLICY)
    for pair in ("80_80", "350_250"):
        env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures=pair,
                       action_mode=agent.action_mode,
                       observe_temperature=agent.observe_temperature)
        _, info, _ = run_episode(env, agent, seed=0)
        m = info["metrics"]
        assert not m["stalled"] and m["min_omega_e_rad_s"] >= 80.0, pair
        assert np.isfinite(m["engagement_time_s"]) and np.isfinite(m["upshift_time_s"]), pair
        assert m["success"], pair


VEHICLE_POLICY = POLICY.parent / "ppo_launch_upshift_vehicle"


def test_vehicle_policy_has_its_provenance():
    meta = json.loads((VEHICLE_POLICY / "metadata.json").read_text())
    assert meta["config"]["env_kwargs"]["fidelity"] == "vehicle"
    # the path it had when it was trained, before policies moved into the package
    assert meta["initialised_from"] == "policies/ppo_launch_upshift"
    assert meta["timesteps"] >= 1_000_000


def test_vehicle_policy_completes_the_manoeuvre_on_the_vehicle_plant():
    """The policy fine-tuned on the vehicle plant launches and upshifts there at (80, 80)
    and (275, 213), without stalling and with less jerk than the paper policy meets there."""
    vehicle = PPOAgent.load(VEHICLE_POLICY)
    paper = PPOAgent.load(POLICY)
    for pair in ("80_80", "275_213"):
        jerk = {}
        for name, agent in (("vehicle", vehicle), ("paper", paper)):
            env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures=pair,
                           fidelity="vehicle", action_mode=agent.action_mode)
            _, info, _ = run_episode(env, agent, seed=0)
            m = info["metrics"]
            jerk[name] = m["jerk_rms_m_s3"]
            if name == "vehicle":
                assert m["success"] and not m["stalled"], pair
        assert jerk["vehicle"] < jerk["paper"], (pair, jerk)
