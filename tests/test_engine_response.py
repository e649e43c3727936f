"""The engine's answer to a torque request, identified from a logged request beside the ECU's
torque (clutch_gym.diagnose.engine_response): on the vehicle simulator's own engine, and on the
real car's (the proving ground's ECU, code the plant does not share), whose log of the ECU's
torque is late by whole CAN samples."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import clutch_gym  # noqa: F401
from clutch_gym import plant as P
from clutch_gym.diagnose import engine_response as ER
from clutch_gym.eval import real_car as RC
from clutch_gym.eval import sim2real as S
from clutch_gym.params import ClutchParams
from clutch_gym.recordings import Recording

TEMPERATURES = ((80.0, 80.0), (200.0, 154.3))


def _simulator_recordings(params: ClutchParams) -> list[Recording]:
    """The PI driving the vehicle-fidelity env, logged as a logger at the task instant sees
    it: the request sent and the engine speed at that instant, the ECU torque of the period
    the request starts."""
    recs = []
    for cm, cs in TEMPERATURES:
        ctl = S.build_controller("pi", params)
        env = gym.make("ClutchGym/LaunchUpshift-v0", temperatures=(cm, cs), params=params,
                       fidelity="vehicle", action_mode=ctl.action_mode)
        obs, info = env.reset(seed=0)
        ctl.reset(0)
        t, req, te, we = [], [], [], []
        done = False
        while not done:
            we.append(env.unwrapped.core.states[0][P.OMEGA_E])
            obs, _, term, trunc, info = env.step(ctl.act(obs, info))
            s = env.unwrapped.core.states[0]
            t.append(0.01 * len(t))
            req.append(s[P.T_E_CMD])
            te.append(s[P.T_E])
            done = term or trunc
        env.close()
        n = len(t)
        recs.append(Recording(name=f"sim_{cm:.0f}", path=None, t_s=np.array(t),
                              omega_e_rad_s=np.array(we), omega_c_rad_s=np.zeros(n),
                              T_e_Nm=np.array(te), gear=np.ones(n, dtype=np.int64),
                              x_to_ref_mm=np.zeros(n), T_e_req_Nm=np.array(req)))
    return recs


def test_the_vehicle_engines_delay_and_lags_are_recovered_from_its_request():
    """The vehicle simulator's engine (30 ms delay, 100 / 30 ms lags) is found to within 3 ms
    each from the request and the ECU torque; against a file that says the engine has none,
    the three differ and are written, and against its own file they are not."""
    nominal = ClutchParams()
    recs = _simulator_recordings(nominal)
    file_says_none = nominal.replace(engine={"torque_delay_s": 0.0, "torque_lag_rise_s": 0.0,
                                             "torque_lag_fall_s": 0.0})
    block = ER.identify(recs, {}, file_says_none)
    assert block["identified"]
    truth = {"torque_delay_s": 0.03, "torque_lag_rise_s": 0.1, "torque_lag_fall_s": 0.03}
    for name, value in truth.items():
        assert block["params"][name]["value"] == pytest.approx(value, abs=0.003), name
        assert block["params"][name]["file"] == 0.0
    assert block["written"] and set(block["differs_from_file"]) == set(truth)
    assert block["rms_error_Nm"]["fitted"] < 0.2 * block["rms_error_Nm"]["file"]
    params, notes = ER.to_params(file_says_none, [], block)
    for name, value in truth.items():
        assert getattr(params.engine, name) == pytest.approx(value, abs=0.003)
    assert notes and "torque request" in notes[0]
    # against the file it came from the timing stands: nothing written, nothing noted
    own = ER.identify(recs, {}, nominal)
    assert not own["written"] and own["differs_from_file"] == []
    assert ER.to_params(nominal, [], own) == (nominal, [])


def test_the_cars_engine_answers_at_once_once_its_late_log_is_aligned():
    """The real car's ECU answers a request at once (its rate limit only) and its torque is
    logged a CAN sample or two late: with the input alignment's whole samples taken out, the
    fit finds no delay and no lag (within 2 ms) and writes that over the file's 30 and
    100 / 30 ms; left in, the late log reads as that many samples of engine delay."""
    car = RC.RealCar(RC.DEFAULT_EFFECTS, seed=2)
    late = int(car.camp["torque_delay_samples"])
    assert late >= 1
    recs = []
    for cm, cs in TEMPERATURES:
        drive = car.drive(S.build_controller("pi", ClutchParams()), cm, cs, 1300.0, 0.0,
                          seed=1, name=f"car_{cm:.0f}")
        recs.append(Recording(name=drive.name, path=None, **drive.columns))
    assert all(r.T_e_req_Nm is not None for r in recs)
    block = ER.identify(recs, {"T_e_Nm": {"samples": -late}}, ClutchParams())
    for name in ER.NAMES:
        assert block["params"][name]["value"] < 0.002, name
    assert block["written"] and block["ecu_torque_shift_samples"] == late
    unaligned = ER.identify(recs, {}, ClutchParams())
    assert unaligned["params"]["torque_delay_s"]["value"] == pytest.approx(0.01 * late,
                                                                            abs=0.002)


def test_without_a_logged_request_nothing_is_identified_and_the_file_stands():
    rec = _simulator_recordings(ClutchParams())[0]
    rec.T_e_req_Nm = None
    block = ER.identify([rec], {}, ClutchParams())
    assert not block["identified"] and "T_e_req_Nm" in block["why"]
    assert ER.to_params(ClutchParams(), ["n"], block) == (ClutchParams(), ["n"])
