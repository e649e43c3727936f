"""Tests of the paper's switched MPC baseline (clutch_gym/baselines/mpc.py) in closed loop.

Every closed-loop episode runs once per module (module-scoped fixtures); the tests read the
recorded trajectory, metrics, actions and the observations fed to ``act``.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import clutch_gym  # noqa: F401  (registers the ids)
from clutch_gym.baselines.mpc import SwitchedMPC
from clutch_gym.baselines.pi import PISlipController
from clutch_gym.baselines.protocol import Controller
from clutch_gym.envs.core import (
    CLOSING,
    ENGAGED,
    ENGINE_TORQUE_TOLERANCE_NM,
    LAUNCH,
    OPENING,
    SYNC,
)
from clutch_gym.eval.rollout import TRAJECTORY_COLUMNS, run_episode

ENV_ID = "ClutchGym/LaunchUpshift-v0"
PAIRS = ("80_80", "144_110", "275_213", "350_250")
PHASE_OBS = 12  # index of the phase element of the observation
SLIP_OBS = 2  # omega_e - omega_c
UPSHIFT_REQUEST_S = 6.0
STALL_SPEED = 80.0  # rad/s
T_E_MIN, T_E_MAX, T_E_RATE = -50.0, 250.0, 100.0  # N m, N m, N m per step

PAPER_ENGAGEMENT_S = 2.46
PAPER_UPSHIFT_S = 1.16

_GOLDEN = Path(__file__).resolve().parent / "regenerate_golden.py"
_spec = importlib.util.spec_from_file_location("regenerate_golden", _GOLDEN)
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)


@dataclass
class Run:
    trajectory: np.ndarray  # (T + 1, len(TRAJECTORY_COLUMNS))
    metrics: dict
    observations: np.ndarray  # (T, n_obs): what act() was fed
    times: np.ndarray  # (T,) info["time_s"] fed with each observation
    actions: np.ndarray  # (T, 2) what act() returned
    active: list  # active_history
    compute_times: list
    n_act: int

    def column(self, name: str) -> np.ndarray:
        return self.trajectory[:, TRAJECTORY_COLUMNS.index(name)]


def _run(temperatures: str, thermal_tcu: bool) -> Run:
    ctl = SwitchedMPC(thermal_tcu=thermal_tcu)
    env = gymnasium.make(ENV_ID, temperatures=temperatures, action_mode=ctl.action_mode,
                         observe_temperature=ctl.observe_temperature)
    observations, times, actions = [], [], []
    act = ctl.act

    def recording_act(observation, info):
        observations.append(np.array(observation, dtype=np.float64))  # copy: buffers reused
        times.append(float(info["time_s"]))
        action = act(observation, info)
        actions.append(np.array(action, dtype=np.float64))
        return action

    ctl.act = recording_act
    try:
        trajectory, info, _ = run_episode(env, ctl, seed=0)
    finally:
        env.close()
    return Run(trajectory, info["metrics"], np.array(observations), np.array(times),
               np.array(actions), list(ctl.active_history), list(ctl.compute_times),
               len(actions))


@pytest.fixture(scope="module")
def paper():
    """Paper MPC (temperature-blind TCU) at the three pairs the targets name."""
    return {pair: _run(pair, thermal_tcu=False) for pair in ("80_80", "275_213", "350_250")}


@pytest.fixture(scope="module")
def cold(paper) -> Run:
    return paper["80_80"]


@pytest.fixture(scope="module")
def thermal():
    """Temperature-aware variant at the four paper pairs."""
    return {pair: _run(pair, thermal_tcu=True) for pair in PAIRS}


# ---- 1. paper targets --------------------------------------------------------------------
def test_paper_targets_80_80(cold):
    m = cold.metrics
    assert not np.isnan(m["engagement_time_s"]), "launch did not engage at (80, 80) C"
    assert m["engagement_time_s"] == pytest.approx(PAPER_ENGAGEMENT_S, rel=0.10)
    assert not np.isnan(m["upshift_time_s"]), "upshift did not engage at (80, 80) C"
    assert m["upshift_time_s"] == pytest.approx(PAPER_UPSHIFT_S, rel=0.10)


def test_paper_targets_275_213(paper):
    hot, ref = paper["275_213"].metrics, paper["80_80"].metrics
    assert not np.isnan(hot["engagement_time_s"])
    assert hot["engagement_time_s"] < ref["engagement_time_s"]
    assert not np.isnan(hot["upshift_time_s"])
    assert hot["upshift_time_s"] == pytest.approx(ref["upshift_time_s"], rel=0.05)


def test_paper_launch_does_not_engage_at_350_250(paper):
    assert np.isnan(paper["350_250"].metrics["engagement_time_s"])


def test_thermal_variant_engages_at_350_250(thermal):
    assert not np.isnan(thermal["350_250"].metrics["engagement_time_s"])


@pytest.mark.parametrize("pair", PAIRS)
def test_thermal_variant_never_stalls(thermal, pair):
    assert thermal[pair].metrics["stalled"] is False
    assert thermal[pair].column("omega_e").min() >= STALL_SPEED


def test_thermal_variant_attributes():
    ctl = SwitchedMPC(thermal_tcu=True)
    assert ctl.action_mode == "position" and ctl.observe_temperature is True
    ctl = SwitchedMPC(thermal_tcu=False)
    assert ctl.action_mode == "torque" and ctl.observe_temperature is False


# ---- 2. closed loop at (80, 80): constraints ---------------------------------------------
def test_closed_loop_engages_without_stalling(cold):
    m = cold.metrics
    assert not np.isnan(m["engagement_time_s"]) and not m["stalled"]
    assert m["min_omega_e_rad_s"] >= STALL_SPEED
    omega_e = cold.column("omega_e")
    assert omega_e.min() >= STALL_SPEED, f"omega_e dips to {omega_e.min():.3f} rad/s"


def _engine_torque_commands(run: Run) -> np.ndarray:
    return T_E_MIN + (run.actions[:, 0] + 1.0) / 2.0 * (T_E_MAX - T_E_MIN)


def test_closed_loop_actions_and_torque_bounds(cold):
    a = cold.actions
    assert a.shape == (cold.n_act, 2) and np.all(np.isfinite(a))
    assert a.min() >= -1.0 and a.max() <= 1.0
    t_e = _engine_torque_commands(cold)
    assert t_e.min() >= T_E_MIN and t_e.max() <= T_E_MAX


def test_closed_loop_engine_torque_rate(cold):
    d = np.abs(np.diff(_engine_torque_commands(cold)))
    # the MPC projects onto the rate bound exactly; the float32 action resolves ~1e-5 N m
    tol = ENGINE_TORQUE_TOLERANCE_NM
    assert d.max() <= T_E_RATE + tol, (
        f"max |dT_e| = {d.max():.6f} N m at steps {np.flatnonzero(d > T_E_RATE + tol) + 1}")


# ---- 3. golden trajectory regression -----------------------------------------------------
def test_golden_trajectory(cold):
    """Regenerate the file only deliberately (see tests/regenerate_golden.py)."""
    with np.load(golden.GOLDEN_PATH) as f:
        ref = {k: f[k] for k in f.files}
    assert tuple(ref["columns"]) == golden.GOLDEN_COLUMNS
    new = golden.golden_arrays(cold.trajectory, cold.metrics)
    got, want = new["trajectory"], ref["trajectory"]
    assert got.shape == want.shape, f"{got.shape[0]} rows, golden {want.shape[0]}"
    atol = {"time": 1e-9, "omega_e": 1e-3, "omega_c": 1e-3, "x_to": 1e-4, "T_e": 1e-2,
            "T_fc": 1e-2}
    for k, name in enumerate(golden.GOLDEN_COLUMNS):
        np.testing.assert_allclose(got[:, k], want[:, k], rtol=0.0, atol=atol[name],
                                   err_msg=f"column {name}")
    for name in golden.GOLDEN_METRICS:
        assert abs(float(new[name]) - float(ref[name])) <= 1e-6, (
            f"{name}: {float(new[name])!r}, golden {float(ref[name])!r}")


# ---- 4. controller switching -------------------------------------------------------------
def _segments(active: list) -> list:
    return [name for k, name in enumerate(active) if k == 0 or active[k - 1] != name]


def test_one_controller_per_step(cold):
    assert len(cold.active) == cold.n_act == cold.trajectory.shape[0] - 1
    assert set(cold.active) <= {"MPC1", "MPC2", "MPC3"}


def test_controller_follows_observed_phase(cold):
    """The paper's rule with the engaged phase latched until the shift request: MPC1 until
    the first engaged observation, MPC2 until the request (first OPENING), MPC3 until engaged
    in 2nd, MPC2 after."""
    phase = np.rint(cold.observations[:, PHASE_OBS]).astype(int)
    expected, current = [], "MPC1"
    for p in phase:
        if p == ENGAGED and current in ("MPC1", "MPC3"):
            current = "MPC2"
        elif p in (OPENING, SYNC, CLOSING) and current == "MPC2" and "MPC3" not in expected:
            current = "MPC3"
        expected.append(current)
    wrong = [(k, int(p), a, e) for k, (p, a, e) in
             enumerate(zip(phase, cold.active, expected, strict=True)) if a != e]
    assert not wrong, f"(step, phase, controller, expected) mismatches: {wrong[:10]}"
    for p, name in {LAUNCH: "MPC1", ENGAGED: "MPC2", OPENING: "MPC3", SYNC: "MPC3",
                    CLOSING: "MPC3"}.items():
        assert SwitchedMPC.controller_for_phase(p) == name


def test_switch_sequence(cold):
    segments = _segments(cold.active)
    assert segments == ["MPC1", "MPC2", "MPC3", "MPC2"], segments
    assert len(segments) - 1 == 3


def test_switch_mpc1_to_mpc2_at_first_slip_below_1(cold):
    k_switch = next(k for k in range(1, cold.n_act)
                    if cold.active[k - 1] == "MPC1" and cold.active[k] == "MPC2")
    k_slip = int(np.flatnonzero(np.abs(cold.observations[:, SLIP_OBS]) < 1.0)[0])
    assert k_switch == k_slip
    assert all(name == "MPC1" for name in cold.active[:k_switch])


def test_switch_into_mpc3_at_upshift_request(cold):
    k_request = int(np.flatnonzero(cold.times >= UPSHIFT_REQUEST_S - 1e-9)[0])
    k_mpc3 = cold.active.index("MPC3")
    assert k_mpc3 == k_request, (f"MPC3 first at step {k_mpc3} (t = {cold.times[k_mpc3]:.2f} "
                                 f"s), request observed at step {k_request}")


# ---- 5. protocol -------------------------------------------------------------------------
@pytest.mark.parametrize("make", [lambda: SwitchedMPC(), lambda: SwitchedMPC(thermal_tcu=True),
                                  PISlipController], ids=["mpc_paper", "mpc_thermal", "pi"])
def test_protocol(make):
    ctl = make()
    assert isinstance(ctl, Controller)
    assert isinstance(ctl.name, str) and ctl.name
    assert ctl.action_mode in ("torque", "position")
    assert isinstance(ctl.observe_temperature, bool)
    env = gymnasium.make(ENV_ID, temperatures="80_80", action_mode=ctl.action_mode,
                         observe_temperature=ctl.observe_temperature)
    obs, info = env.reset(seed=0)
    ctl.reset(0)
    assert ctl.compute_times == []
    for k in range(5):
        action = ctl.act(obs, info)
        assert np.shape(action) == (2,)
        assert len(ctl.compute_times) == k + 1
        obs, _, _, _, info = env.step(action)
    env.close()
    assert all(isinstance(t, float) and t >= 0.0 for t in ctl.compute_times)
    ctl.reset(1)
    assert ctl.compute_times == []


def test_compute_times_one_per_act_over_episode(cold):
    assert len(cold.compute_times) == cold.n_act
    assert cold.n_act == cold.trajectory.shape[0] - 1


def test_same_seed_repeats_with_one_controller():
    """reset() gives every OSQP workspace a fresh start: no warm start or adapted step size
    carries over, so one controller repeats an episode exactly."""
    ctl = SwitchedMPC()
    env = gymnasium.make(ENV_ID, temperatures="80_80")
    runs = [run_episode(env, ctl, seed=0) for _ in range(2)]
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][2] == runs[1][2]
