"""Naming the physics the library leaves out (clutch_gym.diagnose.characterise).

Real slip phases, lock-ups and torque reversals come from the project's generator (two
launches and an upshift, replayed by the nominal model); the residuals handed to
``characterise`` are white noise (or the model's own residuals) with signals of known form
injected, so each kind's detection and its false-positive rate are checked directly.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from clutch_gym.diagnose import characterise as C
from clutch_gym.diagnose import fit as F
from clutch_gym.diagnose import replay as R
from clutch_gym.diagnose.characterise import characterise
from clutch_gym.diagnose.data import LOCKED, OPEN, SLIPPING, _window_means, prepare
from clutch_gym.diagnose.pipeline import align_inputs
from clutch_gym.diagnose.synth import synthesize
from clutch_gym.physics.driveline import clutch_side_inertia, engine_inertia, total_ratio
from clutch_gym.physics.engine import full_load_torque
from clutch_gym.recordings import read_folder


def _case(root, effects=(), seed=1):
    synthesize(root, effects=effects, seed=seed, n_launch=2, n_upshift=1)
    recs = [prepare(r) for r in read_folder(root)[0]]
    align_inputs(recs)
    ev = F.evaluate(recs, [])
    return recs, ev.outputs, ev.residuals


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    return _case(tmp_path_factory.mktemp("char") / "null")


def _white(recs, rng):
    return [rng.standard_normal((len(d.channels), d.n)) for d in recs]


def _windowed(recs, residuals):
    """What Prepared.residuals does to a residual: window means out, unused samples 0."""
    out = []
    for d, r in zip(recs, residuals, strict=True):
        r = r.copy()
        for i, ch in enumerate(d.channels):
            r[i] -= _window_means(r[i], d.window_id, ch.use)
            r[i] = np.where(ch.use, r[i], 0.0)
        out.append(r)
    return out


def _angle(d, omega):
    return np.r_[0.0, np.cumsum(0.5 * (omega[1:] + omega[:-1]) * np.diff(d.t))]


def _integrated(d, torque, inertia):
    """Speed error (rad/s) a torque error (N m, per sample) builds inside each window."""
    inc = torque / inertia * np.r_[np.diff(d.t), 0.0]
    cum = np.cumsum(inc)
    starts = np.r_[0, np.flatnonzero(np.diff(d.window_id)) + 1]
    return cum - np.repeat(cum[starts] - inc[starts], np.diff(np.r_[starts, d.n]))


def _check_schema(cands):
    strengths = [c["strength"] for c in cands]
    assert strengths == sorted(strengths, reverse=True)
    for c in cands:
        assert set(c) == {"kind", "physics", "evidence", "strength", "strong"}
        assert c["kind"] in C.KINDS
        assert isinstance(c["physics"], str) and c["physics"]
        assert isinstance(c["evidence"], dict) and "p_value" in c["evidence"]
        assert c["strength"] > C.Z_REPORT
        if c["kind"] != "unclassified":
            assert c["strong"] == (c["strength"] > C.Z_STRONG)


def _first(cands, kind):
    _check_schema(cands)
    assert cands, "nothing found"
    assert cands[0]["kind"] == kind, [(c["kind"], round(c["strength"], 1)) for c in cands]
    assert cands[0]["strong"], cands[0]
    return cands[0]


def test_white_noise_gives_no_strong_candidate(case):
    recs, outs, _ = case
    strong = []
    for seed in range(20):
        cands = characterise(recs, outs, _windowed(recs, _white(recs, np.random.default_rng(seed))))
        _check_schema(cands)
        strong += [c["kind"] for c in cands if c["strong"]]
    assert len(strong) <= 1, strong


@pytest.mark.parametrize("angle", ["clutch", "slip"])
def test_clutch_order_ripple(case, angle):
    """Order 1 of the clutch angle (or of the slip angle) while slipping."""
    recs, outs, _ = case
    rng = np.random.default_rng(11)
    res = _white(recs, rng)
    for d, r in zip(recs, res, strict=True):
        we, wc = d.channels[0].measured, d.channels[1].measured
        theta = _angle(d, wc) if angle == "clutch" else _angle(d, we) - _angle(d, wc)
        r[0] += np.where(d.mode == SLIPPING, 2.5 * np.sin(theta + rng.uniform(0, 6.3)), 0.0)
    top = _first(characterise(recs, outs, _windowed(recs, res)), "clutch_order_ripple")
    ev = top["evidence"]
    assert ev["order"] == 1.0 and ev["angle"] == angle and ev["mode"] == "slipping"
    assert ev["channel"] == "omega_e_rad_s"
    assert 1.5 < ev["amplitude_sigma"] < 3.5
    # torque amplitude = speed amplitude x J_e x 2 pi f
    assert ev["torque_amplitude_Nm"] > 0.5 * ev["amplitude_rad_s"] * 0.2 * 2 * np.pi * 5


def test_a_ripple_the_segment_means_cannot_see_matters_by_its_torque_amplitude(case):
    """An order-1 slip-angle ripple (a runout) at 10-30 Hz averages out inside the 0.1 s
    segments the structure test and the practical size judge: at 2 noise sigmas it leaves
    neither a significant structure nor a practical one, while the order test finds it strong,
    and its torque amplitude against the clutch torque transmitted while slipping makes it
    matter (``practical.oscillation_matters``: a weak candidate, a small amplitude or a kind
    that is not an oscillation does not; a locked ripple is held against the engine torque)."""
    from clutch_gym.diagnose import practical as PR

    recs, outs, _ = case
    rng = np.random.default_rng(11)
    res = _white(recs, rng)
    for d, r in zip(recs, res, strict=True):
        theta = _angle(d, d.channels[0].measured) - _angle(d, d.channels[1].measured)
        r[0] += np.where(d.mode == SLIPPING, 2.0 * np.sin(theta + rng.uniform(0, 6.3)), 0.0)
    res = _windowed(recs, res)
    ev = dataclasses.replace(F.evaluate(recs, []), residuals=res)
    structure = F.structure_test(recs, ev)
    size = PR.size(recs, ev, structure)
    assert not structure["significant"], structure["channels"]["omega_e_rad_s"]
    assert PR.matters(size) == (False, [])
    cands = characterise(recs, outs, res)
    top = _first(cands, "clutch_order_ripple")
    why = PR.oscillation_matters(size, cands)
    ratio = top["evidence"]["torque_amplitude_Nm"] / size["clutch_torque_transmitted_rms_Nm"]
    assert ratio > 0.05 and len(why) == 1 and "clutch_order_ripple" in why[0], (ratio, why)

    def cand(kind, amplitude, mode="slipping", strong=True):
        return {"kind": kind, "strong": strong,
                "evidence": {"torque_amplitude_Nm": amplitude, "mode": mode}}

    sz = {"clutch_torque_transmitted_rms_Nm": 100.0, "engine_torque_locked_rms_Nm": 50.0}
    assert PR.oscillation_matters(sz, [cand("judder_band", 3.1)])
    assert not PR.oscillation_matters(sz, [cand("judder_band", 2.9)])
    assert not PR.oscillation_matters(sz, [cand("judder_band", 30.0, strong=False)])
    assert not PR.oscillation_matters(sz, [cand("open_clutch_drag", 30.0)])
    # 2 N m is 4 % of the engine torque while locked, 2 % of the clutch torque while slipping
    assert PR.oscillation_matters(sz, [cand("engine_order_ripple", 2.0, mode="locked")])
    assert not PR.oscillation_matters(sz, [cand("engine_order_ripple", 2.0)])


def test_engine_order_ripple_while_locked(case):
    recs, outs, _ = case
    rng = np.random.default_rng(12)
    res = _white(recs, rng)
    for d, r in zip(recs, res, strict=True):
        theta = _angle(d, d.channels[0].measured)
        r[0] += np.where(d.mode == LOCKED, 1.0 * np.sin(0.5 * theta + 0.3), 0.0)
    top = _first(characterise(recs, outs, _windowed(recs, res)), "engine_order_ripple")
    assert top["evidence"]["order"] == 0.5 and top["evidence"]["mode"] == "locked"


@pytest.mark.parametrize("base", ["white", "model"])
def test_judder_band(case, base):
    """A 9 Hz oscillation while slipping whose frequency does not follow the speeds."""
    recs, outs, model_res = case
    rng = np.random.default_rng(13)
    res = _white(recs, rng) if base == "white" else [r.copy() for r in model_res]
    rung = []
    for d, r in zip(recs, res, strict=True):
        ringing = np.where(d.mode == SLIPPING,
                           2.0 * np.sin(2 * np.pi * 9.0 * d.t + rng.uniform(0, 6.3)), 0.0)
        r[0] += ringing
        rung.append(_with_measured(d, 0, ringing))     # the car rings: so does the log
    top = _first(characterise(rung, outs, _windowed(recs, res)), "judder_band")
    assert abs(top["evidence"]["frequency_hz"] - 9.0) <= 0.5
    assert not top["evidence"]["follows_speed"]
    ring = top["evidence"]["band_excess_rad2_s2"]
    assert ring["measured"] > ring["model"]


def _with_measured(d, channel, added):
    """``d`` with ``added`` (rad/s) on the measured speed of ``channel``."""
    chans = list(d.channels)
    chans[channel] = dataclasses.replace(chans[channel],
                                         measured=chans[channel].measured + added)
    return dataclasses.replace(d, channels=chans)


def test_a_ringing_only_the_model_has_is_no_judder(case):
    """The same residual peak, but from the model's output ringing (a driveline mode the
    replay drives harder than the car): the log is quiet, so it is no judder."""
    recs, outs, model_res = case
    rng = np.random.default_rng(13)
    res, outs_rung = [r.copy() for r in model_res], []
    for d, r, o in zip(recs, res, outs, strict=True):
        ringing = np.where(d.mode == SLIPPING,
                           2.0 * np.sin(2 * np.pi * 9.0 * d.t + rng.uniform(0, 6.3)), 0.0)
        r[0] -= ringing
        o = o.copy()
        o[:, R.O_WE] += ringing
        outs_rung.append(o)
    cands = characterise(recs, outs_rung, _windowed(recs, res))
    assert "judder_band" not in [c["kind"] for c in cands]


def _reversals(d, out):
    tq = out[:, R.O_TFC]
    k = np.flatnonzero((tq[1:] * tq[:-1] < 0) & (d.gear[1:] > 0)) + 1
    return [(i, np.sign(tq[i])) for i in k]


@pytest.mark.parametrize("base", ["white", "model"])
def test_torque_reversal_lash(case, base):
    """The speeds jump in the direction of the new torque right after it changes sign."""
    recs, outs, model_res = case
    rng = np.random.default_rng(14)
    res = _white(recs, rng) if base == "white" else [r.copy() for r in model_res]
    n_events = 0
    for d, o, r in zip(recs, outs, res, strict=True):
        for k, sign in _reversals(d, o):
            after = (d.t >= d.t[k] + 0.05) & (d.t < d.t[k] + 0.25)
            r[0][after] += 4.0 * sign
            r[1][after] += 4.0 * sign
            n_events += 1
    assert n_events >= 4
    top = _first(characterise(recs, outs, _windowed(recs, res)), "torque_reversal_lash")
    assert top["evidence"]["events"] >= 4
    assert top["evidence"]["mean_jump_sigma"] > 1.0


def test_engine_speed_torque_droop(case):
    """Delivered torque 10 N m per 100 rad/s short of the logged one, at high load only."""
    recs, outs, _ = case
    res = _white(recs, np.random.default_rng(15))
    high = np.quantile(np.concatenate([d.te[d.mode == LOCKED] for d in recs]), 0.75)
    for d, r in zip(recs, res, strict=True):
        we = d.channels[0].measured
        inertia = np.array([engine_inertia(d.pv) + clutch_side_inertia(
            total_ratio(max(int(g), 1), d.pv), d.pv) for g in d.gear])
        torque = np.where((d.te >= high) & (d.mode == LOCKED), -10.0 * (we - 150.0) / 100.0, 0.0)
        dw = _integrated(d, torque, inertia)
        r[0] += dw / d.channels[0].sigma
        r[1] += np.where(d.mode == LOCKED, dw / d.channels[1].sigma, 0.0)
    top = _first(characterise(recs, outs, _windowed(recs, res)), "engine_speed_torque_droop")
    ev = top["evidence"]
    assert ev["slope_difference_Nm_per_100_rad_s"] == pytest.approx(-10.0, abs=2.0)
    assert abs(ev["low_load_slope_Nm_per_100_rad_s"]) < 2.0


def test_open_clutch_drag(case):
    """The engine loses 2 N m while the clutch is open (and nowhere else)."""
    recs, outs, _ = case
    res = _white(recs, np.random.default_rng(16))
    for d, r in zip(recs, res, strict=True):
        dw = _integrated(d, np.where(d.mode == OPEN, -2.0, 0.0), engine_inertia(d.pv))
        r[0] += dw / d.channels[0].sigma
    top = _first(characterise(recs, outs, _windowed(recs, res)), "open_clutch_drag")
    assert top["evidence"]["drag_Nm"] == pytest.approx(2.0, abs=0.5)
    assert abs(top["evidence"]["engine_torque_offset_Nm"]) < 0.5


def test_slip_speed_dependence_is_reported(case):
    """A clutch torque that grows with sliding speed (in-library-like, reported for the
    pipeline to cross-check)."""
    recs, outs, _ = case
    res = _white(recs, np.random.default_rng(17))
    for d, o, r in zip(recs, outs, res, strict=True):
        slip = o[:, R.O_WE] - o[:, R.O_WC]
        extra = np.where(d.mode == SLIPPING,
                         0.2 * np.abs(o[:, R.O_TFC]) * np.abs(slip) / 100.0, 0.0) * np.sign(slip)
        r[0] -= _integrated(d, extra, engine_inertia(d.pv)) / d.channels[0].sigma
    cands = characterise(recs, outs, _windowed(recs, res))
    _check_schema(cands)
    slip = [c for c in cands if c["kind"] == "slip_speed_dependence"]
    assert slip and slip[0]["strong"]
    assert slip[0]["evidence"]["relative_change_per_100_rad_s"] > 0.1


@pytest.mark.parametrize("effect, kind", [("judder", "judder_band"),
                                          ("backlash", "torque_reversal_lash"),
                                          ("open_drag", "open_clutch_drag")])
def test_generator_effects_end_to_end(tmp_path, effect, kind):
    """Out-of-library effects of the project's generator, on the nominal model's residuals."""
    recs, outs, res = _case(tmp_path / effect, effects=((effect, 0.6),))
    _first(characterise(recs, outs, res), kind)


def test_full_load_table_matches_the_engine_model(case):
    pv = case[0][0].pv
    w = np.linspace(0.0, 700.0, 57)
    expected = np.array([full_load_torque(float(x), pv) for x in w])
    np.testing.assert_allclose(C._full_load(w, pv), expected)


def test_implied_torque_regression_recovers_a_known_error(case):
    """The run-wise integrated regression returns the injected engine-torque error and
    its white-noise standard error matches the scatter over noise draws."""
    recs, outs, _ = case
    estimates, ses = [], []
    for seed in range(12):
        res = _white(recs, np.random.default_rng(100 + seed))
        for d, r in zip(recs, res, strict=True):
            inertia = engine_inertia(d.pv)
            r[0] += _integrated(d, np.where(d.mode == OPEN, 1.5, 0.0), inertia) \
                / d.channels[0].sigma
        rs = C._prepare(recs, outs, _windowed(recs, res))
        des = C._Design(1)
        for rec in rs:
            des.add(rec, rec.mode == OPEN, np.ones((rec.n, 1)), C._engine_terms(rec, (0,)))
        fit = des.fit()
        est, se, _, _ = C._contrast(fit, np.array([1.0]))
        estimates.append(est)
        ses.append(np.sqrt(fit[1][0, 0]))
    assert np.mean(estimates) == pytest.approx(1.5, abs=3 * np.mean(ses) / np.sqrt(12) + 0.05)
    assert 0.5 < np.std(estimates, ddof=1) / np.mean(ses) < 1.6


def test_empty_input():
    assert characterise([], [], []) == []
