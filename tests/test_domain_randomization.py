"""Domain randomisation over the robustness matrix's factors (issue 13): actuator dead time,
engine torque-rise lag and speed-sensor noise drawn per episode like mass, grade and
friction, and the shipped policy trained with it."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import clutch_gym  # noqa: F401  (registers the ids)
from clutch_gym import layout as L
from clutch_gym import plant as P
from clutch_gym.envs.clutch_env import ClutchEnv
from clutch_gym.envs.vector_env import ClutchVectorEnv
from clutch_gym.params import ParameterError
from clutch_gym.scenarios import VehicleRandomization

NEW = {"actuator_dead_time_s": (0.0, 0.045), "engine_torque_lag_rise_s": (0.04, 0.32),
       "sensor_noise_rad_s": (0.0, 1.1)}
OLD = {"mass_kg": (1000.0, 1600.0), "road_grade_rad": (-0.02, 0.085),
       "friction_scale": (0.82, 1.18)}
COLUMNS = {"mass_kg": L.VEHICLE_MASS_KG, "road_grade_rad": L.VEHICLE_ROAD_GRADE_RAD,
           "friction_scale": L.FRICTION_SCALE, "actuator_dead_time_s": L.ACTUATOR_DEAD_TIME_S,
           "engine_torque_lag_rise_s": L.ENGINE_TORQUE_LAG_RISE_S}
N = 16


def draws(core) -> dict:
    """The randomised values of every row of an EnvCore."""
    out = {name: core.param_rows[:, col].copy() for name, col in COLUMNS.items()}
    out["sensor_noise_rad_s"] = None if core.noise_rows is None else core.noise_rows.copy()
    return out


def test_new_draws_lie_in_their_ranges_differ_across_rows_and_repeat_for_a_seed():
    venv = ClutchVectorEnv(N, fidelity="vehicle", vehicle_randomization={**OLD, **NEW})
    venv.reset(seed=11)
    first = draws(venv.core)
    for name, (lo, hi) in {**OLD, **NEW}.items():
        v = first[name]
        assert v.shape == (N,)
        assert np.all((v >= lo) & (v <= hi)), name
        assert len(np.unique(v)) == N, name          # every row its own vehicle
    again = ClutchVectorEnv(N, fidelity="vehicle", vehicle_randomization={**OLD, **NEW})
    again.reset(seed=11)
    for name, v in draws(again.core).items():
        np.testing.assert_array_equal(v, first[name], err_msg=name)
    again.reset(seed=12)
    assert not np.array_equal(draws(again.core)["actuator_dead_time_s"],
                              first["actuator_dead_time_s"])
    # autoreset draws a new vehicle for the row that ended (from the row's own stream)
    core = venv.core
    before = draws(core)
    core.reset_indices(np.array([3]), [venv._row_rngs[3]])
    after = draws(core)
    for name in NEW:
        assert after[name][3] != before[name][3], name
        np.testing.assert_array_equal(np.delete(after[name], 3), np.delete(before[name], 3))


def test_unset_fields_leave_the_parameter_file_values_and_the_older_draws_unchanged():
    """The new fields draw after mass, grade and friction: adding them does not move those
    draws, and leaving them None keeps the parameter file's dead time, lag and no noise."""
    old = ClutchVectorEnv(N, fidelity="vehicle", vehicle_randomization=OLD)
    new = ClutchVectorEnv(N, fidelity="vehicle", vehicle_randomization={**OLD, **NEW})
    old.reset(seed=3)
    new.reset(seed=3)
    a, b = draws(old.core), draws(new.core)
    for name in OLD:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    p = old.params
    assert np.all(a["actuator_dead_time_s"] == p.actuator.dead_time_s)
    assert np.all(a["engine_torque_lag_rise_s"] == p.engine.torque_lag_rise_s)
    assert old.core.noise_rows is None


def test_vector_rows_draw_what_single_envs_draw_for_the_same_seed():
    venv = ClutchVectorEnv(4, fidelity="vehicle", vehicle_randomization={**OLD, **NEW})
    venv.reset(seed=20)
    v = draws(venv.core)
    for k in range(4):
        env = ClutchEnv(fidelity="vehicle", vehicle_randomization={**OLD, **NEW})
        env.reset(seed=20 + k)
        s = draws(env.core)
        for name in (*OLD, *NEW):
            assert s[name][0] == v[name][k], (name, k)


@pytest.mark.parametrize("field, span, words", [
    ("actuator_dead_time_s", (0.0, 0.2), "0.15"),         # above actuator.dead_time_s's bound
    ("actuator_dead_time_s", (-0.01, 0.02), "0.0"),
    ("engine_torque_lag_rise_s", (0.3, 0.1), "low <= high"),
    ("engine_torque_lag_rise_s", (0.1, math.nan), "finite"),
    ("sensor_noise_rad_s", (-0.5, 1.0), "rad/s"),
    ("sensor_noise_rad_s", "0-1", "pair"),
    ("sensor_noise_rad_s", (1.0,), "pair"),
    ("mass_kg", (0.0, 1000.0), "kg"),
])
def test_a_bad_range_names_the_field(field, span, words):
    with pytest.raises(ParameterError, match=f"VehicleRandomization.{field}") as exc:
        VehicleRandomization(**{field: span})
    assert words in str(exc.value)
    with pytest.raises(ValueError, match=field):      # through the env's keywords too
        ClutchEnv(vehicle_randomization={field: span})


def test_randomised_noise_and_a_fixed_sensor_noise_are_refused_together():
    with pytest.raises(ValueError, match="sensor_noise_rad_s"):
        ClutchEnv(sensor_noise=0.5, vehicle_randomization={"sensor_noise_rad_s": (0.0, 1.0)})
    # the other noise groups combine with it
    ClutchEnv(sensor_noise={"x_to_mm": 0.01},
              vehicle_randomization={"sensor_noise_rad_s": (0.0, 1.0)})


def test_the_drawn_noise_std_is_the_noise_each_row_sees():
    """Rows with std 0 see the true speeds; a fixed range (s, s) gives noise of std s on
    both speeds, as sensor_noise = s does."""
    pair = {"temperatures": "144_110"}   # the draw moves the temperatures' stream
    clean = ClutchVectorEnv(N, vehicle_randomization={"sensor_noise_rad_s": (0.0, 0.0)},
                            **pair)
    noisy = ClutchVectorEnv(N, vehicle_randomization={"sensor_noise_rad_s": (0.8, 0.8)},
                            **pair)
    fixed = ClutchVectorEnv(N, sensor_noise=0.8, **pair)
    ref = ClutchVectorEnv(N, **pair)
    obs = {name: [] for name in ("clean", "noisy", "fixed", "ref")}
    action = np.tile([0.2, -1.0], (N, 1)).astype(np.float32)   # clutch open: nothing ends
    for name, env in (("clean", clean), ("noisy", noisy), ("fixed", fixed), ("ref", ref)):
        obs[name].append(env.reset(seed=1)[0])
        for _ in range(30):
            obs[name].append(env.step(action)[0])
    clean, noisy, fixed, ref = (np.array(obs[k]) for k in ("clean", "noisy", "fixed", "ref"))
    np.testing.assert_array_equal(clean, ref)
    err = (noisy - ref)[:, :, 0:2]
    assert 0.7 < err.std() < 0.9
    np.testing.assert_allclose(noisy, fixed, atol=1e-4)


def test_observations_stay_in_the_space_over_the_randomised_ranges():
    """Extremes of every range (matrix levels included) at vehicle fidelity, random
    actions, autoreset: every observation lies in the observation space."""
    vr = {"mass_kg": (1040.0, 1560.0), "road_grade_rad": (0.0, math.atan(0.08)),
          "friction_scale": (0.85, 1.15), "actuator_dead_time_s": (0.0, 0.15),
          "engine_torque_lag_rise_s": (0.0, 1.0), "sensor_noise_rad_s": (0.0, 5.0)}
    venv = ClutchVectorEnv(32, fidelity="vehicle", vehicle_randomization=vr,
                           max_episode_steps=300)
    space = venv.single_observation_space
    obs, _ = venv.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(600):
        assert all(space.contains(o) for o in obs)
        obs = venv.step(rng.uniform(-1.0, 1.0, (32, 2)).astype(np.float32))[0]


def test_dead_time_and_torque_lag_reach_the_plant():
    """The drawn columns are the plant's: a row with a long torque-rise lag builds engine
    torque more slowly than one with none, and a row with a long dead time moves the
    bearing later."""
    vr = {"engine_torque_lag_rise_s": (0.0, 1.0), "actuator_dead_time_s": (0.0, 0.15)}
    venv = ClutchVectorEnv(N, manoeuvre="launch", fidelity="vehicle",
                           vehicle_randomization=vr, temperatures="80_80")
    venv.reset(seed=2)
    lag = venv.core.param_rows[:, L.ENGINE_TORQUE_LAG_RISE_S]
    dead = venv.core.param_rows[:, L.ACTUATOR_DEAD_TIME_S]
    x0 = venv.core.states[:, P.X_TO].copy()
    action = np.tile([1.0, 1.0], (N, 1)).astype(np.float32)
    for _ in range(5):
        obs = venv.step(action)[0]
    torque = obs[:, 8]
    moved = np.abs(venv.core.states[:, P.X_TO] - x0)
    slow, fast = np.argmax(lag), np.argmin(lag)
    assert torque[slow] < torque[fast]
    late, early = np.argmax(dead), np.argmin(dead)
    assert moved[late] < moved[early]


ROBUST = Path(__file__).resolve().parents[1] / "clutch_gym" / "policies" / \
    "ppo_launch_upshift_robust"


def test_the_robust_config_loads_with_the_randomisation():
    from clutch_gym.training.train import load_config

    cfg = load_config("shipped:ppo_launch_upshift_robust")
    vr = VehicleRandomization(**cfg["env_kwargs"]["vehicle_randomization"])
    assert cfg["env_kwargs"]["fidelity"] == "vehicle"
    # covers the robustness matrix's "full" levels
    from clutch_gym.eval.robustness import MATRIX_LEVELS

    full = MATRIX_LEVELS["full"]["factors"]
    checks = {"mass_kg": (vr.mass_kg, 1.0), "friction_scale": (vr.friction_scale, 1.0),
              "dead_time_ms": (vr.actuator_dead_time_s, 1000.0),
              "torque_lag_ms": (vr.engine_torque_lag_rise_s, 1000.0),
              "noise_rad_s": (vr.sensor_noise_rad_s, 1.0)}
    for factor, (span, scale) in checks.items():
        assert span[0] * scale <= min(full[factor]) and max(full[factor]) <= span[1] * scale
    grades = [math.atan(g / 100.0) for g in full["grade_pct"]]
    assert vr.road_grade_rad[0] <= 0.0 and max(grades) <= vr.road_grade_rad[1]


@pytest.mark.skipif(not ROBUST.is_dir(), reason="the robust policy is not shipped yet")
def test_the_shipped_robust_policy_loads_and_engages_a_nominal_launch_at_80_C():
    from clutch_gym.eval.rollout import run_episode
    from clutch_gym.training.agent import PPOAgent

    agent = PPOAgent.load("shipped:ppo_launch_upshift_robust")
    env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures="80_80", fidelity="vehicle",
                   action_mode=agent.action_mode, observe_temperature=agent.observe_temperature)
    _, info, _ = run_episode(env, agent, seed=0)
    m = info["metrics"]
    assert not m["stalled"]
    assert np.isfinite(m["engagement_time_s"])


@pytest.mark.skipif(not ROBUST.is_dir(), reason="the robust policy is not shipped yet")
def test_the_shipped_robust_policy_is_pickle_free_verified_and_has_its_provenance():
    import json

    from clutch_gym.training import policy_io

    assert not list(ROBUST.glob("*.zip")) and not list(ROBUST.glob("*.pkl"))
    manifest = policy_io.verify_manifest(ROBUST)
    assert set(manifest["files"]) == {p.name for p in ROBUST.iterdir()} - {"manifest.json"}
    meta = json.loads((ROBUST / "metadata.json").read_text())
    kwargs = meta["config"]["env_kwargs"]
    assert kwargs["fidelity"] == "vehicle"
    assert set(NEW) <= set(kwargs["vehicle_randomization"])
    assert meta["initialised_from"] == "shipped:ppo_launch_upshift"
    assert meta["timesteps"] >= 1_000_000 and 0.0 < meta["env_time_fraction"] < 1.0
