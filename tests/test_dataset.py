"""``clutch-gym dataset``: controllers' episodes as Minari datasets that rebuild their env."""

import numpy as np
import pytest

pytest.importorskip("minari")
pytest.importorskip("jax")          # minari[create]: its DataCollector needs jax

from clutch_gym.eval.dataset import DatasetError, datasets_path, main, record  # noqa: E402


def test_dataset_records_infos_and_recovers_its_environment(tmp_path, monkeypatch):
    import minari

    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    ds = record(tmp_path, "pi", episodes=2, manoeuvre="launch", temperatures="80_80",
                progress=False, max_episode_steps=60)
    assert ds.spec.dataset_id == "clutch_gym/launch/pi-v0" and ds.total_episodes == 2
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]   # staging removed
    with datasets_path(tmp_path):
        ds = minari.load_dataset("clutch_gym/launch/pi-v0")
        episodes = list(ds.iterate_episodes())
        env = ds.recover_environment()
    assert [len(e.actions) for e in episodes] == [60, 60]
    first = episodes[0]
    # infos recorded at reset and every step, same keys throughout: the flat schema
    assert "cost" in first.infos and len(first.infos["cost"]) == 61
    assert np.isfinite(first.observations).all()
    # the recovered env is the recorded one: same first observation for the same seed
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, first.observations[0], rtol=1e-6)


def test_dataset_refuses_bad_requests_by_name(tmp_path, capsys):
    with pytest.raises(DatasetError, match="unknown controller 'nope'"):
        record(tmp_path, "nope", episodes=1, progress=False)
    with pytest.raises(DatasetError, match="--episodes"):
        record(tmp_path, "pi", episodes=0, progress=False)
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match="is a file"):
        record(tmp_path / "file", "pi", episodes=1, progress=False)
    from clutch_gym.cli import main as cli_main

    assert cli_main(["dataset", "--controllers", "nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("clutch-gym dataset:") and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        main(["--manoeuvre", "drift", "--out", str(tmp_path)])
    assert exc.value.code == 2 and "drift" in capsys.readouterr().err
