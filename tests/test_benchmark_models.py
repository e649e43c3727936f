"""Outside models in the benchmark (issue 12): SB3 / sb3-contrib zips in rl_zoo3's folder
layout with their VecNormalize, recurrent state carried, observation options from the model,
``--manoeuvre``, ``NAME=module:factory``, Controller objects, specs refused before any row.

Each model is trained for a few hundred steps on the Launch env with tiny nets (what it does
is not the point; that the benchmark runs it as trained is)."""

import sys
import warnings
from collections import OrderedDict

import numpy as np
import pytest
import yaml

from clutch_gym.eval import benchmark as B
from clutch_gym.training import models

ENV_ID = "ClutchGym/Launch-v0"
ENV = "ClutchGym-Launch-v0"
TINY = {"net_arch": [8]}


def _venv(observe_temperature=False, normalize=False):
    from stable_baselines3.common.vec_env import VecNormalize

    from clutch_gym.envs.sb3 import ClutchSB3VecEnv

    venv = ClutchSB3VecEnv(num_envs=2, manoeuvre="launch", max_episode_steps=500,
                           observe_temperature=observe_temperature)
    venv.seed(0)
    return VecNormalize(venv, gamma=0.99) if normalize else venv


def _zoo_save(root, algo, model, vn=None, config=None, env_kwargs=None):
    """Write ``model`` the way rl_zoo3's ExperimentManager does: logs/<algo>/<Env>_1/<Env>.zip,
    and <Env>/ with vecnormalize.pkl, config.yml and args.yml (yaml.dump of OrderedDicts)."""
    run = root / algo / f"{ENV}_1"
    stats = run / ENV
    stats.mkdir(parents=True)
    model.save(str(run / f"{ENV}.zip"))
    if vn is not None:
        vn.save(str(stats / "vecnormalize.pkl"))
    config = OrderedDict(sorted((config or {"n_timesteps": 128, "policy": "MlpPolicy"}).items()))
    (stats / "config.yml").write_text(yaml.dump(config))
    args = OrderedDict([("algo", algo), ("env_kwargs", env_kwargs), ("seed", 0)])
    (stats / "args.yml").write_text(yaml.dump(args))
    return run


@pytest.fixture(scope="module")
def zoo_models(tmp_path_factory):
    sb3 = pytest.importorskip("stable_baselines3")
    contrib = pytest.importorskip("sb3_contrib")
    root = tmp_path_factory.mktemp("logs")
    out = {}
    vn = _venv(normalize=True)
    ppo = sb3.PPO("MlpPolicy", vn, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu",
                  policy_kwargs=dict(TINY))
    ppo.learn(256)
    out["ppo"] = (_zoo_save(root, "ppo", ppo, vn, {"normalize": True, "n_timesteps": 256,
                                                   "policy": "MlpPolicy"}), vn)
    sac = sb3.SAC("MlpPolicy", _venv(), learning_starts=50, batch_size=16, buffer_size=1000,
                  seed=0, device="cpu", policy_kwargs=dict(TINY))
    sac.learn(100)
    out["sac"] = _zoo_save(root, "sac", sac)
    lstm = contrib.RecurrentPPO("MlpLstmPolicy", _venv(), n_steps=32, batch_size=32, n_epochs=1,
                                seed=0, device="cpu",
                                policy_kwargs={"net_arch": [8], "lstm_hidden_size": 8})
    lstm.learn(64)
    out["recurrentppo"] = _zoo_save(root, "ppo_lstm", lstm)
    hot = sb3.PPO("MlpPolicy", _venv(observe_temperature=True), n_steps=64, batch_size=64,
                  n_epochs=1, seed=0, device="cpu", policy_kwargs=dict(TINY))
    hot.learn(128)
    folder = tmp_path_factory.mktemp("plain")
    hot.save(str(folder / "hot.zip"))   # a bare zip: nothing says observe_temperature
    out["hot"] = folder / "hot.zip"
    return root, out


def _bench(tmp_path, specs, **kw):
    kw.setdefault("trust_pickle", True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return B.benchmark(tmp_path, specs, [0], theta_cm=(80.0,), backend="serial",
                           progress=False, plots=False, manoeuvre="launch", **kw)


def test_zoo_ppo_with_vecnormalize_runs_normalised(zoo_models, tmp_path):
    """The zoo model ran without its VecNormalize and no warning (launch 0.70 s vs 1.11 s)."""
    root, m = zoo_models
    run, vn = m["ppo"]
    with pytest.warns(UserWarning, match="trust_pickle"):
        agent = B.make_controller(f"zoo=ppo:{run}", trust_pickle=True, manoeuvre="launch")
    assert agent.files.vecnormalize == run / ENV / "vecnormalize.pkl"
    np.testing.assert_array_equal(agent.obs_rms.mean, vn.obs_rms.mean)
    np.testing.assert_array_equal(agent.obs_rms.var, vn.obs_rms.var)
    # and act() is the model on the normalised observation
    obs = np.random.default_rng(0).normal(100.0, 50.0, 14).astype(np.float32)
    expected, _ = agent.model.predict(vn.normalize_obs(obs).astype(np.float32),
                                      deterministic=True)
    np.testing.assert_allclose(agent.act(obs), np.clip(expected, -1, 1), rtol=1e-6)
    # the log folder (as rl_zoo3.enjoy picks the latest run) and the zip itself find it too
    for path in (root, root / "ppo", run / f"{ENV}.zip"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            other = B.make_controller(f"z=ppo:{path}", trust_pickle=True, manoeuvre="launch")
        np.testing.assert_array_equal(other.obs_rms.mean, vn.obs_rms.mean)
    rows = _bench(tmp_path, [f"zoo=ppo:{run}"])
    assert [(r["controller"], r["manoeuvre"]) for r in rows] == [("zoo", "launch")]


def test_missing_vecnormalize_warns(zoo_models, tmp_path):
    import shutil

    run, _ = zoo_models[1]["ppo"]
    copy = tmp_path / "ppo" / run.name
    shutil.copytree(run, copy)
    (copy / ENV / "vecnormalize.pkl").unlink()
    with pytest.warns(models.MissingNormalizationWarning, match="config.yml says normalize"):
        agent = B.make_controller(f"zoo=ppo:{copy}", trust_pickle=True)
    assert agent.obs_rms is None


def test_pickles_refused_without_trust_before_any_row(zoo_models, tmp_path, capsys,
                                                       monkeypatch):
    run, _ = zoo_models[1]["ppo"]
    monkeypatch.setattr(B, "run_one", lambda *a, **k: pytest.fail("a row ran"))
    rc = B.main(["--out", str(tmp_path), "--controllers", f"pi,zoo=ppo:{run}", "--seeds", "1",
                 "--theta-cm", "80", "--backend", "serial", "--no-plots"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert f"zoo=ppo:{run}" in err and "--trust-pickle" in err
    assert not (tmp_path / "benchmark.csv").exists()


def test_sac_loads_as_sac_and_a_wrong_algo_is_named(zoo_models, tmp_path):
    """SAC failed with a TypeError about use_sde (it was loaded as PPO)."""
    run = zoo_models[1]["sac"]
    rows = _bench(tmp_path, [f"sac=sac:{run}", f"auto={run}"])  # NAME=PATH reads the algorithm
    assert sorted(r["controller"] for r in rows) == ["auto", "sac"]
    with pytest.raises(B.SpecError, match="saved by SAC, not ppo"):
        B.validate_specs([f"bad=ppo:{run}"], trust_pickle=True)


def test_recurrent_state_is_carried_and_reset(zoo_models, tmp_path):
    """RecurrentPPO ran with its LSTM state reset every step."""
    run = zoo_models[1]["recurrentppo"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        agent = B.make_controller(f"lstm=recurrentppo:{run}", trust_pickle=True)
    assert agent.recurrent and agent.algo == "recurrentppo"
    obs = np.random.default_rng(1).normal(100.0, 50.0, (3, 14)).astype(np.float32)
    agent.reset(0)
    assert agent.lstm_state is None and agent.episode_start.all()
    a0 = agent.act(obs[0])
    s1 = [x.copy() for x in agent.lstm_state]
    assert not agent.episode_start.any()
    a1 = agent.act(obs[1])
    s2 = agent.lstm_state
    assert any(not np.array_equal(x, y) for x, y in zip(s1, s2, strict=True))
    # what the old benchmark did: a fresh state at every step
    fresh, _ = agent.model.predict(obs[1], state=None, episode_start=np.ones(1, bool),
                                   deterministic=True)
    assert not np.array_equal(np.clip(fresh, -1, 1), a1)
    agent.reset(1)
    assert agent.lstm_state is None and agent.episode_start.all()
    np.testing.assert_array_equal(agent.act(obs[0]), a0)  # a new episode starts afresh
    rows = _bench(tmp_path, [f"lstm=ppo_lstm:{run}"])  # zoo's name of RecurrentPPO
    assert rows[0]["controller"] == "lstm"


def test_observe_temperature_model_from_its_shape_or_a_flag(zoo_models, tmp_path, capsys):
    """A 16-element (observe_temperature) model crashed on shape."""
    path = zoo_models[1]["hot"]
    rows = _bench(tmp_path, [f"hot=ppo:{path}"])
    assert len(rows) == 1 and rows[0]["controller"] == "hot"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        agent = B.make_controller(f"hot=ppo:{path}", trust_pickle=True)
        assert agent.observe_temperature is True
        rc = B.main(["--out", str(tmp_path / "x"), "--controllers", f"hot=ppo:{path}",
                     "--trust-pickle", "--observe-temperature", "false", "--no-plots",
                     "--seeds", "1", "--theta-cm", "80", "--backend", "serial"])
    err = capsys.readouterr().err
    assert rc == 2 and "observe_temperature=False" in err and "takes 16" in err
    with pytest.raises(Exception, match="observation has 5 elements"):
        models.observation_options(5, {}, where="m.zip")


def test_obs_dims_are_the_envs():
    import gymnasium as gym

    for ot, n in models.OBS_DIMS.items():
        env = gym.make(ENV_ID, observe_temperature=ot)
        assert env.observation_space.shape == (n,)


def _factory_module(tmp_path, monkeypatch):
    (tmp_path / "my_controllers.py").write_text(
        "from clutch_gym.baselines.pi import PISlipController\n"
        "def make(params):\n"
        "    ctl = PISlipController(params)\n"
        "    ctl.built_with = params\n"
        "    return ctl\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "my_controllers", raising=False)


def test_module_factory_and_controller_objects(tmp_path, monkeypatch, capsys):
    from clutch_gym.baselines.pi import PISlipController

    _factory_module(tmp_path, monkeypatch)
    obj = PISlipController()
    obj.name = "pi_object"
    rows = B.benchmark(tmp_path / "out", ["mine=my_controllers:make", obj,
                                          lambda params: PISlipController(params)],
                       [0], theta_cm=(80.0,), backend="process", workers=2,
                       progress=False, plots=False, manoeuvre="launch")
    err = capsys.readouterr().err
    assert "cannot be pickled" in err and "running serially" in err
    by = {r["controller"]: r for r in rows}
    assert set(by) == {"mine", "pi_object", "pi"}
    # the factory is called with the row's vehicle; the same controller from its name agrees
    reference = B.benchmark(tmp_path / "ref", ["pi"], [0], theta_cm=(80.0,), backend="serial",
                            progress=False, plots=False, manoeuvre="launch")[0]
    for k in ("launch_time_s", "jerk_rms_m_s3", "min_omega_e_rad_s"):
        assert by["mine"][k] == reference[k] == by["pi"][k]
    assert all(r["manoeuvre"] == "launch" for r in rows)


@pytest.mark.parametrize("spec, words", [
    ("nope", "unknown controller"),
    ("x=no_such_module_xyz:make", "cannot import module 'no_such_module_xyz'"),
    ("x=clutch_gym.baselines.pi:nothing_here", "has no 'nothing_here'"),
    ("x=ppo:/no/such/model", "model not found"),
    ("pi,pi", "also"),
])
def test_bad_specs_are_refused_before_any_row(spec, words, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(B, "run_one", lambda *a, **k: pytest.fail("a row ran"))
    rc = B.main(["--out", str(tmp_path), "--controllers", f"pi,{spec}" if spec != "pi,pi"
                 else spec, "--seeds", "1", "--theta-cm", "80", "--no-plots"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and words in err, err
    assert not (tmp_path / "benchmark.csv").exists()
    with pytest.raises(B.SpecError):
        B.benchmark(tmp_path, [object()], [0], progress=False, plots=False)


def test_manoeuvre_rows_and_an_old_csv(tmp_path):
    import csv

    rows = B.benchmark(tmp_path, ["pi"], [0], theta_cm=(80.0,), backend="serial",
                       progress=False, plots=False, manoeuvre="upshift")
    assert rows[0]["manoeuvre"] == "upshift" and "manoeuvre" in B.KEY_COLUMNS
    old = tmp_path / "old"
    old.mkdir()
    legacy = [c for c in B.CSV_COLUMNS if c != "manoeuvre"]
    with open(tmp_path / "benchmark.csv", newline="") as fh, \
            open(old / "benchmark.csv", "w", newline="") as dst:
        writer = csv.DictWriter(dst, fieldnames=legacy, lineterminator="\n")
        writer.writeheader()
        for r in csv.DictReader(fh):
            writer.writerow({k: r[k] for k in legacy})
    assert [r["manoeuvre"] for r in B.read_csv(old / "benchmark.csv")] == ["launch_upshift"]
    with pytest.raises(B.SpecError, match="manoeuvre"):
        B.benchmark(tmp_path, ["pi"], [0], progress=False, plots=False, manoeuvre="downshift")
