"""Issue 11 (reliability) for the environments: observation bounds derived from the
parameters and kept by extreme episodes; stepping out of order refused."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

import clutch_gym  # noqa: F401  (registers the ids)
from clutch_gym.envs.clutch_env import ClutchEnv
from clutch_gym.envs.core import OBS_NAMES, engine_runaway_speed
from clutch_gym.envs.vector_env import ClutchVectorEnv
from clutch_gym.params import ClutchParams
from clutch_gym.scenarios import VehicleRandomization

I = {name: k for k, name in enumerate(OBS_NAMES)}  # noqa: E741
#: heavy and light cars on steep grades with a wide friction spread
EXTREME = VehicleRandomization(mass_kg=(500.0, 3000.0), road_grade_rad=(-0.3, 0.3),
                               friction_scale=(0.3, 3.0))


def _bang_bang(rng, n, k):
    """Actions held 20 steps: half the rows at a random corner of [-1, 1]^2."""
    if k % 20:
        return None
    corner = rng.choice([-1.0, 1.0], (n, 2))
    return np.where(rng.random((n, 2)) < 0.5, corner, rng.uniform(-1.0, 1.0, (n, 2)))


def _outside(space, obs):
    """Names and values of the observation elements outside ``space``."""
    low, high = space.low, space.high
    bad = np.flatnonzero((obs < low) | (obs > high))
    return [(OBS_NAMES[k], float(obs[k]), float(low[k]), float(high[k])) for k in bad]


def _stress(manoeuvre, fidelity, temperatures, randomization, steps, n=48, seed=0):
    venv = ClutchVectorEnv(n, manoeuvre, temperatures=temperatures, observe_temperature=True,
                           fidelity=fidelity, vehicle_randomization=randomization,
                           max_episode_steps=steps)
    rng = np.random.default_rng(seed)
    obs, _ = venv.reset(seed=seed)
    space = venv.single_observation_space
    seen = [obs]
    a = None
    for k in range(int(steps * 1.5)):
        a = _bang_bang(rng, n, k) if k % 20 == 0 else a
        obs, _, _, _, info = venv.step(a)
        seen.append(obs)
        if "final_obs" in info:
            seen.append(np.stack(info["final_obs"][info["_final_obs"]]))  # object array
    seen = np.concatenate(seen)
    lo, hi = seen.min(axis=0), seen.max(axis=0)
    bad = [f"{OBS_NAMES[k]}: seen [{lo[k]:.4g}, {hi[k]:.4g}], bounds [{space.low[k]:.4g}, "
           f"{space.high[k]:.4g}]" for k in range(len(OBS_NAMES))
           if lo[k] < space.low[k] or hi[k] > space.high[k]]
    return bad, lo, hi, space


# ---- bounds follow the parameters ----------------------------------------------------------
def test_bounds_follow_the_parameters():
    """A bigger engine, a longer stroke, a fade table to 700 C and a later cut-off move the
    bounds; the single and the vector env share them."""
    base = ClutchParams()
    big = base.replace(
        engine={"torque_max_Nm": 400.0, "torque_min_Nm": -80.0,
                "full_load_speed_rad_s": (0.0, 100.0, 170.0, 330.0, 500.0, 700.0, 800.0),
                "full_load_torque_Nm": (0.0, 200.0, 400.0, 400.0, 300.0, 200.0, 0.0),
                "max_speed_rad_s": 750.0},
        actuator={"stroke_max_mm": 10.0},
        friction={"fade_temperature_C": (-40.0, 100.0, 250.0, 350.0, 500.0, 700.0),
                  "fade_factor": (1.0, 1.0, 0.95, 0.6, 0.2, 0.15)})
    spaces = {}
    for name, p in (("base", base), ("big", big)):
        single = ClutchEnv("launch_upshift", params=p, observe_temperature=True)
        vec = ClutchVectorEnv(3, "launch_upshift", params=p, observe_temperature=True,
                              max_episode_steps=1000)
        assert single.observation_space == vec.single_observation_space
        assert single.observation_space.dtype == np.float32
        assert single.observation_space.shape == (16,)
        spaces[name] = single.observation_space
    b, g = spaces["base"], spaces["big"]
    assert b.low[I["T_e_Nm"]] == -50 and b.high[I["T_e_Nm"]] == 250
    assert g.low[I["T_e_Nm"]] == -80 and g.high[I["T_e_Nm"]] == 400
    assert b.high[I["x_to_mm"]] == 8 and g.high[I["x_to_mm"]] == 10
    assert g.high[I["x_to_ref_mm"]] == 10
    assert b.low[I["theta_cm_C"]] == -50 and b.high[I["theta_cm_C"]] == 600
    assert g.low[I["theta_cm_C"]] == -40 and g.high[I["theta_cm_C"]] == 700
    assert engine_runaway_speed(base) == pytest.approx(648.9, abs=0.1)
    assert 790 < engine_runaway_speed(big) < 800
    # default speeds: the runaway speed plus the margin, not 1000 rad/s
    assert 650 < b.high[I["omega_e_rad_s"]] < 700 < g.high[I["omega_e_rad_s"]]
    # a flat road cannot roll the car back; a 10 % uphill grade can, over the episode
    hill = ClutchEnv("launch_upshift", vehicle_randomization={"road_grade_rad": (0.0, 0.1)})
    assert b.low[I["vehicle_speed_m_s"]] > -2 > hill.observation_space.low[I["vehicle_speed_m_s"]]
    # the episode length bounds the time in phase
    assert ClutchEnv("launch").observation_space.high[I["time_in_phase_s"]] == 5
    assert ClutchVectorEnv(2, "launch", max_episode_steps=200).single_observation_space.high[
        I["time_in_phase_s"]] == 2
    # facings heated by slip power may exceed the fade table; imposed ones may not
    heated = ClutchEnv("launch_upshift", observe_temperature=True, thermal_dynamics=True)
    assert heated.observation_space.high[I["theta_cm_C"]] > 600


@pytest.mark.parametrize("fidelity", ["paper", "vehicle"])
@pytest.mark.parametrize("manoeuvre,steps", [("launch", 500), ("launch_upshift", 1000)])
def test_extreme_episodes_stay_inside_the_bounds(manoeuvre, steps, fidelity):
    """Bang-bang and random actions from random and hot temperatures on extreme vehicles
    (500-3000 kg, +-0.3 rad grade, friction x0.3-3, facings heated at vehicle fidelity:
    they reach 1300 C) never leave the observation space (the old fixed bounds: omega_e
    1154 > 1000 rad/s)."""
    for temperatures in ("random", "350_250"):
        bad, *_ = _stress(manoeuvre, fidelity, temperatures, EXTREME, steps)
        assert not bad, (temperatures, bad)


def test_upshift_extreme_grades_stay_inside_the_bounds_paper():
    bad, *_ = _stress("upshift", "paper", "350_250", EXTREME, 300)
    assert not bad


def test_upshift_moderate_grades_stay_inside_the_bounds_vehicle():
    moderate = VehicleRandomization(mass_kg=(500.0, 3000.0), road_grade_rad=(-0.1, 0.1),
                                    friction_scale=(0.3, 3.0))
    bad, *_ = _stress("upshift", "vehicle", "random", moderate, 300)
    assert not bad


def test_upshift_steep_downhill_start_is_inside_the_engine_envelope_vehicle():
    """init_vehicle started the engaged vehicle-fidelity upshift with the cruise torque
    unclamped: -184 N m at 3000 kg on a -0.3 rad grade, outside [-50, 250] N m."""
    bad, *_ = _stress("upshift", "vehicle", "350_250", EXTREME, 300)
    assert not bad


def test_single_env_episodes_stay_inside_through_gymnasium_make():
    """The registered env with the passive checker: hot pair, randomised vehicle, random
    actions; every observation is in the space."""
    rng = np.random.default_rng(3)
    for kwargs in ({"temperatures": "350_250", "vehicle_randomization": EXTREME},
                   {"temperatures": "random", "fidelity": "vehicle",
                    "observe_temperature": True, "vehicle_randomization": EXTREME}):
        env = gymnasium.make("ClutchGym/LaunchUpshift-v0", **kwargs)
        for seed in range(2):
            obs, _ = env.reset(seed=seed)
            assert env.observation_space.contains(obs), _outside(env.observation_space, obs)
            done = False
            while not done:
                a = rng.choice([-1.0, 1.0], 2).astype(np.float32)
                obs, _, terminated, truncated, _ = env.step(a)
                assert env.observation_space.contains(obs), _outside(env.observation_space, obs)
                done = terminated or truncated


# ---- order of calls -----------------------------------------------------------------------
def test_single_env_refuses_step_before_reset_and_after_termination():
    env = ClutchEnv("launch", temperatures="80_80")
    with pytest.raises(ResetNeeded, match="before the first reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    stall = np.array([-1.0, 1.0], np.float32)
    for _ in range(500):
        _, _, terminated, truncated, _ = env.step(stall)
        if terminated:
            break
    assert terminated
    with pytest.raises(ResetNeeded, match=r"after the episode ended \(terminated at t = "):
        env.step(stall)
    env.reset()
    env.step(stall)  # a reset makes it steppable again


def test_gymnasium_make_keeps_its_order_enforcing_and_checker():
    """Through gymnasium.make (OrderEnforcing, PassiveEnvChecker, TimeLimit) the same
    errors come out; a truncated episode is followed by reset as usual."""
    env = gymnasium.make("ClutchGym/Upshift-v0", temperatures="80_80")
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    gentle = np.array([0.0, 1.0], np.float32)  # stays engaged in 1st: truncates at 300 steps
    steps = 0
    terminated = truncated = False
    while not (terminated or truncated) and steps < 400:
        _, _, terminated, truncated, info = env.step(gentle)
        steps += 1
    assert truncated and not terminated and steps == 300
    assert info["episode_time_s"] == pytest.approx(3.0)
    env.reset()
    env.step(gentle)


def test_vector_env_refuses_step_before_reset_but_autoresets():
    venv = ClutchVectorEnv(2, "launch", temperatures="80_80", max_episode_steps=50)
    with pytest.raises(ResetNeeded, match="before the first reset"):
        venv.step(np.zeros((2, 2)))
    venv.reset(seed=0)
    for _ in range(120):  # past two truncations: NEXT_STEP autoreset, no error
        venv.step(np.zeros((2, 2)))
    vec = gymnasium.make_vec("ClutchGym/Launch-v0", num_envs=2,
                             vectorization_mode="vector_entry_point")
    with pytest.raises(ResetNeeded):
        vec.step(np.zeros((2, 2)))
