"""Issue 12: one info schema (reset = step = final step; single = native vector = sync), NaN
where a metric is not reached only in episode_metrics(), JSON specs, params dicts, options."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec

import clutch_gym
from clutch_gym.envs.core import INFO_KEYS, INFO_SCHEMA, METRIC_NAMES, TIME_METRICS
from clutch_gym.params import ParameterError, load_params

ID = "ClutchGym/Launch-v0"
STALL = np.array([-1.0, 1.0], np.float32)


def _episode(env, seed=0, action=STALL, steps=60):
    infos = [env.reset(seed=seed)[1]]
    for _ in range(steps):
        *_, te, tr, info = env.step(action)
        infos.append(info)
        if te or tr:
            break
    return infos


def _check_schema(info):
    assert list(info) == list(INFO_KEYS)
    for key, dtype in INFO_SCHEMA:
        assert type(info[key]) is dtype, (key, type(info[key]))
        assert info[key] is not None and not np.isnan(info[key]), key


def test_reset_step_and_final_step_share_one_flat_numpy_schema():
    env = gym.make(ID, temperatures="144_110", max_episode_steps=60)
    infos = _episode(env)
    assert infos[-1]["stalled"]                       # the final step ended the episode
    for info in infos:
        _check_schema(info)
    assert infos[0]["time_s"] == 0.0 and infos[0]["cost"] == 0.0
    assert infos[0]["theta_cm_C"] == 144.0


def test_not_reached_is_inf_in_info_and_nan_in_episode_metrics():
    env = gym.make(ID, temperatures="144_110")
    infos = _episode(env)
    m = env.unwrapped.episode_metrics()
    assert set(m) == set(METRIC_NAMES)
    for key in TIME_METRICS:
        assert infos[-1][key] == np.inf and np.isnan(m[key]) and m[key] is not None
    for key in METRIC_NAMES:
        if key not in TIME_METRICS and key != "lurch_rad_s2":
            assert infos[-1][key] == m[key], key


def test_native_vector_env_equals_sync_and_single_envs_seeded_seed_plus_k():
    n, seed = 3, 11
    native = gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point",
                          max_episode_steps=500)
    sync = gym.make_vec(ID, num_envs=n, vectorization_mode="sync")
    assert native.unwrapped.autoreset_mode == sync.autoreset_mode
    o_native, i_native = native.reset(seed=seed)
    o_sync, i_sync = sync.reset(seed=seed)
    assert set(i_native) == set(i_sync) == set(INFO_KEYS) | {f"_{k}" for k in INFO_KEYS}
    np.testing.assert_array_equal(o_native, o_sync)
    for k in range(n):
        single = gym.make(ID)
        obs, info = single.reset(seed=seed + k)
        np.testing.assert_array_equal(obs, o_native[k])
        assert info["theta_cm_C"] == i_native["theta_cm_C"][k]
    actions = np.tile([0.2, 0.3], (n, 1)).astype(np.float32)
    for _ in range(3):
        r_native, r_sync = native.step(actions), sync.step(actions)
    assert set(r_native[4]) == set(r_sync[4])
    np.testing.assert_allclose(r_native[0], r_sync[0], rtol=1e-6)
    for key in INFO_KEYS:
        np.testing.assert_allclose(r_native[4][key].astype(float),
                                   r_sync[4][key].astype(float), rtol=1e-9, err_msg=key)


def test_native_same_step_final_info_has_the_schema():
    venv = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point",
                        temperatures="144_110", autoreset_mode="SameStep")
    venv.reset(seed=0)
    a = np.tile(STALL, (2, 1))
    for _ in range(100):
        *_, te, tr, info = venv.step(a)
        if te.any():
            break
    assert set(info["final_info"]) == set(info) - {"final_obs", "_final_obs", "final_info",
                                                   "_final_info"}
    assert info["final_info"]["stalled"][0] and not info["stalled"][0]


def test_spec_with_clutch_params_survives_json():
    params = clutch_gym.ClutchParams().replace(vehicle={"mass_kg": 1500.0})
    env = gym.make(ID, params=params, temperatures=(80.0, 80.0))
    spec = EnvSpec.from_json(env.spec.to_json())
    again = gym.make(spec)
    assert again.unwrapped.params == params
    np.testing.assert_array_equal(again.reset(seed=1)[0], env.reset(seed=1)[0])


def test_params_dict_is_validated_like_a_file_naming_the_field():
    d = clutch_gym.ClutchParams().to_dict()
    assert load_params(d) == clutch_gym.ClutchParams()
    d["vehicle"]["mass_kg"] = -5.0
    with pytest.raises(ParameterError, match="mass_kg"):
        gym.make(ID, params=d)
    with pytest.raises(ParameterError, match="mass_kgg"):
        load_params({"vehicle": {"mass_kgg": 1.0}})


def test_reset_options_temperatures_and_vehicle_apply_to_that_episode():
    env = gym.make(ID, vehicle_randomization={"road_grade_rad": (-0.1, 0.1)})
    _, info = env.reset(seed=0, options={"temperatures": "80_80", "mass_kg": 2000.0,
                                         "road_grade_rad": 0.05})
    assert info["theta_cm_C"] == 80.0 and info["theta_cs_C"] == 80.0
    from clutch_gym import layout as L
    row = env.unwrapped.core.param_rows[0]
    assert row[L.VEHICLE_MASS_KG] == 2000.0 and row[L.VEHICLE_ROAD_GRADE_RAD] == 0.05
    _, info = env.reset(seed=0)                       # next episode: the constructor's
    assert info["theta_cm_C"] != 80.0
    assert env.unwrapped.core.param_rows[0][L.VEHICLE_MASS_KG] != 2000.0
    venv = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point")
    _, info = venv.reset(seed=0, options={"temperatures": (275.0, 213.0)})
    np.testing.assert_array_equal(info["theta_cm_C"], 275.0)


def test_reset_options_refuse_unknown_keys_and_uncovered_values():
    env = gym.make(ID)
    with pytest.raises(ValueError, match=r"'temperature'.*known keys.*temperatures"):
        env.reset(options={"temperature": "80_80"})
    with pytest.raises(ValueError, match="road_grade_rad"):
        env.reset(options={"road_grade_rad": 0.1})   # outside what the bounds cover
    with pytest.raises(ValueError, match="mass_kg"):
        env.reset(options={"mass_kg": -1.0})
    with pytest.raises(ValueError, match="paper pair"):
        env.reset(options={"temperatures": "hot"})
