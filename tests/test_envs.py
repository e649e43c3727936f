"""Tests of the single Gymnasium environments ClutchGym/{Launch,Upshift,LaunchUpshift}-v0."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest

import clutch_gym  # noqa: F401  (registers the ids)
from clutch_gym.baselines.pi import PISlipController
from clutch_gym.envs.clutch_env import ClutchEnv
from clutch_gym.envs.core import CONSTRAINT_NAMES, METRIC_NAMES, RewardWeights
from clutch_gym.params import ClutchParams, ParameterError, pack
from clutch_gym.physics.thermal import cushion_steady_state_C

IDS = ("ClutchGym/Launch-v0", "ClutchGym/Upshift-v0", "ClutchGym/LaunchUpshift-v0")
MAX_STEPS = {"ClutchGym/Launch-v0": 500, "ClutchGym/Upshift-v0": 300,
             "ClutchGym/LaunchUpshift-v0": 1000}
REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

STALL_ACTION = np.array([-1.0, 1.0], dtype=np.float32)  # -50 N m, clutch fully closed
# engine a little above idle torque, clutch request 0: neither stalls nor engages in 5 s
GENTLE_ACTION = np.array([-0.6, -1.0], dtype=np.float32)

ZERO_WEIGHTS = {"time_per_s": 0.0, "jerk": 0.0, "lurch": 0.0, "friction_energy_per_kJ": 0.0,
                "stall": 0.0, "constraint_per_s": 0.0, "slip_progress_per_rad_s": 0.0}

_SPACE_WORDS = re.compile(r"observation|action|space", re.IGNORECASE)


def _space_warnings(records):
    return [str(w.message) for w in records if _SPACE_WORDS.search(str(w.message))]


def run_episode(env, policy, seed=None, max_steps=100_000):
    """Run one episode; returns (reset_info, observations, rewards, infos, terminated,
    truncated). ``policy(obs, info, k) -> action``."""
    obs, info = env.reset(seed=seed)
    reset_info = info
    observations, rewards, infos = [obs], [], []
    terminated = truncated = False
    for k in range(max_steps):
        obs, r, terminated, truncated, info = env.step(policy(obs, info, k))
        observations.append(obs)
        rewards.append(r)
        infos.append(info)
        if terminated or truncated:
            break
    return reset_info, np.array(observations), np.array(rewards), infos, terminated, truncated


def const_policy(action):
    return lambda obs, info, k: action


def random_policy(seed):
    rng = np.random.default_rng(seed)
    return lambda obs, info, k: rng.uniform(-1.0, 1.0, 2).astype(np.float32)


# ---- API checkers ---------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_env_checker(env_id):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        check_env(gymnasium.make(env_id).unwrapped)
    assert not _space_warnings(rec)


def test_gymnasium_env_checker_temperature_and_position_mode():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("ClutchGym/Upshift-v0", observe_temperature=True,
                         action_mode="position")
    assert env.observation_space.shape == (16,)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not _space_warnings(rec)


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_env_checker(env_id):
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        check_env(gymnasium.make(env_id), warn=True)
    assert not _space_warnings(rec), _space_warnings(rec)


def test_make_in_fresh_interpreter(tmp_path):
    code = ("import gymnasium; [gymnasium.make('clutch_gym:'+i) for i in "
            "('ClutchGym/Launch-v0','ClutchGym/Upshift-v0','ClutchGym/LaunchUpshift-v0')]; "
            "print('ok')")
    env = {**os.environ, "PYTHONPATH": REPO_ROOT}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "ok" in proc.stdout


# ---- episode length and end-of-episode info -------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_registered_max_episode_steps(env_id):
    env = gymnasium.make(env_id)
    assert env.spec.max_episode_steps == MAX_STEPS[env_id]
    for seed in range(2):
        _, _, rewards, _, terminated, truncated = run_episode(
            env, random_policy(seed), seed=seed, max_steps=MAX_STEPS[env_id] + 10)
        assert terminated or truncated
        assert len(rewards) <= MAX_STEPS[env_id]
        if truncated:
            assert len(rewards) == MAX_STEPS[env_id]
    # a policy that neither stalls nor engages runs exactly to the limit
    _, _, rewards, _, terminated, truncated = run_episode(
        gymnasium.make("ClutchGym/Launch-v0", temperatures="144_110"),
        const_policy(GENTLE_ACTION), seed=0, max_steps=600)
    assert truncated and not terminated and len(rewards) == 500


def test_final_step_info_has_metrics():
    """Both episode ends (termination and the registered time limit) carry ``metrics``."""
    missing, ends = [], set()
    for env_id in IDS:
        env = gymnasium.make(env_id)
        policies = {"random0": random_policy(0), "random1": random_policy(1),
                    "stall": const_policy(STALL_ACTION)}
        if env_id == "ClutchGym/Launch-v0":
            policies["gentle"] = const_policy(GENTLE_ACTION)
        for name, pol in policies.items():
            _, _, rewards, infos, terminated, truncated = run_episode(
                env, pol, seed=0, max_steps=MAX_STEPS[env_id] + 10)
            end = "terminated" if terminated else "truncated" if truncated else "running"
            ends.add(end)
            # issue 12: the metrics are in every step's info (the episode so far)
            if not all(set(METRIC_NAMES) <= set(i) for i in infos):
                missing.append(f"{env_id} {name}: {end} at step {len(rewards)}")
            assert infos[-1]["episode_time_s"] == pytest.approx(infos[-1]["time_s"])
    assert ends == {"terminated", "truncated"}
    assert not missing, "metrics missing from a step's info: " + "; ".join(missing)


# ---- seeding --------------------------------------------------------------------------------
def test_same_seed_same_episode():
    actions = np.random.default_rng(42).uniform(-1.0, 1.0, (300, 2)).astype(np.float32)
    runs = []
    for _ in range(2):
        env = gymnasium.make("ClutchGym/LaunchUpshift-v0", temperatures="random")
        obs, info = env.reset(seed=123)
        trace = {"obs": [obs], "rewards": [], "infos": [info]}
        for a in actions:
            obs, r, te, tr, info = env.step(a)
            trace["obs"].append(obs)
            trace["rewards"].append(r)
            if te or tr:
                obs, info = env.reset()
                trace["obs"].append(obs)
                trace["infos"].append(info)
        runs.append(trace)
    a, b = runs
    assert "theta_cm_C" in a["infos"][0] and "theta_cs_C" in a["infos"][0]
    np.testing.assert_array_equal(np.array(a["obs"]), np.array(b["obs"]))
    np.testing.assert_array_equal(np.array(a["rewards"]), np.array(b["rewards"]))
    assert a["infos"] == b["infos"]

    env = gymnasium.make("ClutchGym/LaunchUpshift-v0", temperatures="random")
    _, other = env.reset(seed=124)
    assert other["theta_cm_C"] != a["infos"][0]["theta_cm_C"]
    assert other["theta_cs_C"] != a["infos"][0]["theta_cs_C"]


# ---- temperatures ---------------------------------------------------------------------------
@pytest.mark.parametrize("temperatures, expected", [("275_213", (275.0, 213.0)),
                                                    ((100, 90), (100.0, 90.0))])
def test_fixed_temperatures(temperatures, expected):
    env = gymnasium.make("ClutchGym/Launch-v0", temperatures=temperatures,
                         observe_temperature=True)
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        assert info["theta_cm_C"] == expected[0]
        assert info["theta_cs_C"] == expected[1]
    # the implied ambient keeps the imposed pair a steady state (no thermal dynamics)
    for _ in range(50):
        obs, *_ = env.step(GENTLE_ACTION)
    assert obs[14] == pytest.approx(expected[0], abs=1e-3)
    assert obs[15] == pytest.approx(expected[1], abs=1e-3)


def test_random_temperatures_cover_range_and_cushion_is_steady_state():
    pv = pack(ClutchParams())
    env = gymnasium.make("ClutchGym/Launch-v0", temperatures="random")
    env.reset(seed=5)
    cm, cs, expected_cs = [], [], []
    for _ in range(200):
        _, info = env.reset()
        cm.append(info["theta_cm_C"])
        cs.append(info["theta_cs_C"])
        expected_cs.append(float(cushion_steady_state_C(info["theta_cm_C"], info["theta_a_C"],
                                                        pv)))
    cm = np.array(cm)
    assert cm.min() >= 80.0 and cm.max() <= 350.0
    assert cm.min() < 100.0 and cm.max() > 330.0
    assert len(np.unique(cm)) == 200
    np.testing.assert_allclose(cs, expected_cs, rtol=1e-12, atol=1e-9)
    assert np.all(np.array(cs) < cm)  # the cushion sits between the facings and the air


def test_observe_temperature_adds_the_temperatures():
    plain = gymnasium.make("ClutchGym/LaunchUpshift-v0")
    hot = gymnasium.make("ClutchGym/LaunchUpshift-v0", observe_temperature=True)
    assert plain.observation_space.shape == (14,)
    assert hot.observation_space.shape == (16,)
    o_plain, _ = plain.reset(seed=9)
    o_hot, info = hot.reset(seed=9)
    assert o_hot.shape == (16,)
    np.testing.assert_array_equal(o_hot[:14], o_plain)
    assert o_hot[14] == pytest.approx(info["theta_cm_C"], rel=1e-6)
    assert o_hot[15] == pytest.approx(info["theta_cs_C"], rel=1e-6)
    assert hot.observation_space.contains(o_hot)


# ---- baseline, stall, reward ----------------------------------------------------------------
def test_pi_baseline_completes_launch_upshift():
    env = gymnasium.make("ClutchGym/LaunchUpshift-v0", temperatures="80_80")
    ctrl = PISlipController()
    ctrl.reset()
    _, obs, rewards, infos, terminated, truncated = run_episode(
        env, lambda o, i, k: ctrl.act(o, i), seed=0, max_steps=1100)
    assert terminated and not truncated
    m = env.unwrapped.episode_metrics()
    assert m["success"] and infos[-1]["success"]
    assert not m["stalled"]
    # the PI closes the last 1-2 rad/s of slip slowly (its integral action): 4.0 s with the
    # physically sized drag of issue 10 (2.3 s with the old 0.03 N m s/rad viscous drag)
    assert 1.5 <= m["engagement_time_s"] <= 4.5
    assert np.isfinite(m["upshift_time_s"]) and m["upshift_time_s"] > 0.0
    assert infos[-1]["upshift_time_s"] == m["upshift_time_s"]
    assert m["shift_time_s"] >= m["upshift_time_s"]
    assert obs[:, 0].min() >= 80.0
    assert m["min_omega_e_rad_s"] >= 80.0
    assert obs[-1, 11] == 2  # ends in 2nd
    assert m["episode_time_s"] == pytest.approx(infos[-1]["time_s"])


def test_stall_terminates_with_penalty():
    env = gymnasium.make("ClutchGym/Launch-v0", temperatures="144_110")
    _, obs, rewards, infos, terminated, truncated = run_episode(
        env, const_policy(STALL_ACTION), seed=0, max_steps=500)
    assert terminated and not truncated
    assert len(rewards) < 100
    m = env.unwrapped.episode_metrics()
    assert m["stalled"] and not m["success"] and infos[-1]["stalled"]
    assert obs[-1, 0] < 80.0
    stall = RewardWeights().stall
    assert rewards[-1] <= -stall
    assert np.all(rewards[:-1] > -stall)  # the penalty comes once
    assert infos[-1]["constraint_stall"] > 0.0


def _time_only_weights():
    return {**ZERO_WEIGHTS, "time_per_s": 1.0}


def test_time_reward_is_minus_dt_while_slipping():
    env = gymnasium.make("ClutchGym/Launch-v0", temperatures="80_80",
                         reward_weights=_time_only_weights())
    ctrl = PISlipController()
    ctrl.reset()
    _, _, rewards, infos, terminated, _ = run_episode(
        env, lambda o, i, k: ctrl.act(o, i), seed=0, max_steps=500)
    assert terminated
    phases = np.array([i["phase"] for i in infos])
    slipping = rewards[phases == 0]
    engaged = rewards[phases == 1]
    assert len(slipping) > 50 and len(engaged) > 10
    assert np.all(slipping == -0.01)
    assert np.all(engaged == 0.0)


@pytest.mark.parametrize("policy", ["random", "stall"])
def test_zero_weights_give_zero_reward(policy):
    env = gymnasium.make("ClutchGym/LaunchUpshift-v0", reward_weights=dict(ZERO_WEIGHTS))
    pol = random_policy(3) if policy == "random" else const_policy(STALL_ACTION)
    _, _, rewards, infos, _, _ = run_episode(env, pol, seed=3, max_steps=400)
    assert len(rewards) > 5
    assert np.all(rewards == 0.0)


@pytest.mark.parametrize("policy", ["random", "stall"])
def test_cost_counts_positive_constraints(policy):
    env = gymnasium.make("ClutchGym/LaunchUpshift-v0")
    pol = random_policy(4) if policy == "random" else const_policy(STALL_ACTION)
    _, _, _, infos, _, _ = run_episode(env, pol, seed=4, max_steps=400)
    any_positive = False
    for info in infos:
        cons = {name: info[f"constraint_{name}"] for name in CONSTRAINT_NAMES}
        assert all(v >= 0.0 for v in cons.values())
        assert isinstance(info["cost"], np.float64)
        n_pos = sum(v > 0.0 for v in cons.values())
        assert info["cost"] == n_pos
        any_positive |= n_pos > 0
    assert any_positive


# ---- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize("action, element, text", [
    ([2.0, 0.0], 0, "2.0"),
    ([0.0, 1.5], 1, "1.5"),
    ([0.0, -1.25], 1, "-1.25"),
    ([float("nan"), 0.0], 0, "nan"),
    ([0.0, float("nan")], 1, "nan"),
])
def test_bad_action_raises(action, element, text):
    env = gymnasium.make("ClutchGym/Launch-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError) as exc:
        env.step(np.array(action, dtype=np.float32))
    msg = str(exc.value)
    assert f"[{element}]" in msg and text in msg, msg


def test_bad_action_shape_raises():
    env = gymnasium.make("ClutchGym/Launch-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(np.zeros(3, dtype=np.float32))


@pytest.mark.parametrize("kwargs, exc_type, word", [
    ({"temperatures": "hot"}, ValueError, "temperatures"),
    ({"temperatures": (-400, 20)}, ValueError, "theta_cm"),
    ({"action_mode": "speed"}, ValueError, "action_mode"),
    ({"sensor_noise": -1}, ValueError, "sensor_noise"),
    ({"params": "missing.toml"}, ParameterError, "missing.toml"),
    ({"reward_weights": {"time_per_s": -1}}, ValueError, "time_per_s"),
])
def test_bad_constructor_args(kwargs, exc_type, word):
    with pytest.raises(exc_type, match=re.escape(word)):
        gymnasium.make("ClutchGym/Launch-v0", **kwargs)


def test_bad_manoeuvre():
    with pytest.raises(ValueError, match="manoeuvre"):
        ClutchEnv(manoeuvre="drift")


# ---- params file, rendering, sensor noise ---------------------------------------------------
def test_params_from_toml_path(tmp_path):
    path = tmp_path / "heavy.toml"
    ClutchParams().replace(vehicle={"mass_kg": 1600}).to_toml(path)
    env = gymnasium.make("ClutchGym/Launch-v0", params=str(path), temperatures="144_110")
    assert env.unwrapped.params.vehicle.mass_kg == 1600
    default = gymnasium.make("ClutchGym/Launch-v0", temperatures="144_110")
    assert default.unwrapped.params.vehicle.mass_kg != 1600
    # the file's vehicle is the one simulated: same actions, different vehicle speed
    _, obs_heavy, *_ = run_episode(env, const_policy(np.float32([0.0, 0.2])), seed=0,
                                   max_steps=60)
    _, obs_default, *_ = run_episode(default, const_policy(np.float32([0.0, 0.2])), seed=0,
                                     max_steps=60)
    n = min(len(obs_heavy), len(obs_default))
    assert not np.allclose(obs_heavy[:n, 5], obs_default[:n, 5])


def test_render_rgb_array():
    env = gymnasium.make("ClutchGym/Launch-v0", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(30):
        env.step(np.float32([0.0, 0.0]))
    img = env.render()
    assert isinstance(img, np.ndarray) and img.dtype == np.uint8
    assert img.ndim == 3 and img.shape[2] == 3
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert img.min() != img.max()


def test_sensor_noise():
    actions = np.random.default_rng(1).uniform(-0.5, 1.0, (100, 2)).astype(np.float32)
    traces = {}
    for noise in (0.0, 0.5):
        env = gymnasium.make("ClutchGym/Launch-v0", temperatures="144_110", sensor_noise=noise)
        obs, _ = env.reset(seed=11)
        out = [obs]
        for a in actions:
            obs, _, te, tr, _ = env.step(a)
            out.append(obs)
            assert env.observation_space.contains(obs)
            if te or tr:
                break
        traces[noise] = np.array(out)
    clean, noisy = traces[0.0], traces[0.5]
    assert clean.shape == noisy.shape and len(clean) > 20
    assert not np.allclose(clean[:, 0], noisy[:, 0])
    # a number is the std of the speed noise (rad/s): engine speed error has std ~0.5
    assert 0.3 < np.std(noisy[:, 0] - clean[:, 0]) < 0.8
    # set-points, positions, torques, phase and time carry no noise
    np.testing.assert_array_equal(noisy[:, [3, 4, 6, 7, 8, 9, 10, 11, 12, 13]],
                                  clean[:, [3, 4, 6, 7, 8, 9, 10, 11, 12, 13]])


def test_shift_progress_shaping_telescopes():
    """With only the shift-progress weight, the rewards of an upshift sum to 2 * weight."""
    from clutch_gym.baselines.mpc import SwitchedMPC

    weights = {**ZERO_WEIGHTS, "shift_progress": 3.0}
    env = gymnasium.make("ClutchGym/Upshift-v0", temperatures="80_80", reward_weights=weights)
    ctl = SwitchedMPC()
    obs, info = env.reset(seed=0)
    ctl.reset(0)
    rewards, gears = [], []
    while True:
        obs, r, terminated, truncated, info = env.step(ctl.act(obs, info))
        rewards.append(r)
        gears.append(int(obs[11]))
        if terminated or truncated:
            break
    assert 0 in gears and gears[-1] == 2
    assert sum(rewards) == pytest.approx(6.0)
    assert set(np.round(rewards, 9)) <= {0.0, 3.0}
