"""One case: the truth plant run over a manoeuvre's ticks (closed loop, or open loop on another
run's commands), the per-effect effect-to-noise replays, writing the recordings and the
answer key, and the nominal replay that checks the null chain."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from clutch_gym import layout as L
from clutch_gym.diagnose.synth.driver import (
    _STANDBY_BELOW_KISS_MM,
    C_XM,
    N_C,
    _controller,
    _launch,
    _Manoeuvre,
    _upshift,
)
from clutch_gym.diagnose.synth.effects import (
    _P0,
    E_ACT_DELAY,
    E_ENG_DELAY,
    E_ENG_GAIN,
    E_ENG_OFF,
    E_FADE_INV_T,
    E_FADE_ONSET,
    E_JUD_PHASE,
    E_LASH,
    E_SHAFT_C,
    E_SHAFT_COUL,
    E_SHAFT_K,
    E_WC_GAIN,
    EFFECTS,
    _build,
    _resolve,
)
from clutch_gym.diagnose.synth.sensors import (
    ENGINE_TORQUE_DELAY_SAMPLES,
    NOISE,
    SAMPLE_PERIOD_S,
    SPEED_NOISE_RAD_S,
    SPEED_QUANTUM_RAD_S,
    _meas,
    _recording,
)
from clutch_gym.diagnose.synth.tolerances import _apply as _apply_nuisance
from clutch_gym.diagnose.synth.tolerances import _draw as _draw_nuisance
from clutch_gym.diagnose.synth.tolerances import _ecu_torque_gain
from clutch_gym.diagnose.synth.truth import (
    MAX_STEP_S,
    N_O,
    N_S,
    O_GEAR,
    O_LOCKED,
    O_TARGET,
    O_TCRANK,
    O_TEST,
    O_TFC,
    O_THCM,
    O_THCS,
    O_WC,
    O_WCM,
    O_WE,
    O_WEM,
    O_WW,
    O_X,
    S_GEAR,
    S_LOCKED,
    S_PHI,
    S_SYNC,
    S_TARGET,
    S_TFC,
    S_THCM,
    S_THCS,
    S_TOUT,
    S_WC,
    S_WE,
    S_WW,
    S_X,
    S_X1,
    _lookup,
    _step,
)
from clutch_gym.params import pack
from clutch_gym.physics.driveline import primary_side_inertia, total_ratio
from clutch_gym.physics.engine import delivered_torque, engine_torque
from clutch_gym.physics.friction import temperature_factor
from clutch_gym.physics.thermal import cushion_temperature_step, facing_temperature_step
from clutch_gym.tcu import position_for_torque

__all__ = ["WINDOW_S", "simulate_case", "synthesize", "replay_nominal"]

WINDOW_S = 0.5                # window of the local effect-to-noise ratio (answer key)


@numba.njit(cache=True)
def _simulate(closed, kind, pv, pv_tcu, ev, dp, t, init, noise_e, noise_c, tcmd, tfcref, xref,
              reqgear, out):
    """Run one manoeuvre on the ticks t. Closed loop: the driver/TCU writes tcmd, tfcref, xref,
    reqgear; open loop: they are read. ``init`` = (omega_e, theta_cm, theta_cs, theta_a,
    engaged, T_e0)."""
    n = t.shape[0]
    st = np.zeros(N_S)
    cs = np.zeros(N_C)
    theta_a = init[3]
    engaged = init[4] > 0.5
    st[S_WE] = init[0]
    st[S_THCM] = init[1]
    st[S_THCS] = init[2]
    st[S_GEAR] = 1.0
    st[S_TARGET] = 1.0
    if engaged:
        st[S_WC] = init[0]
        st[S_WW] = init[0] / total_ratio(1, pv)
        st[S_X] = pv[L.ACTUATOR_STROKE_MAX_MM]
        st[S_LOCKED] = 1.0
        if ev[E_SHAFT_K] > 0.0:  # shaft pre-twisted by the driving torque
            t_w = init[5] * total_ratio(1, pv)
            st[S_PHI] = t_w / ev[E_SHAFT_K] + ev[E_LASH]
    else:
        st[S_X] = position_for_torque(0.0, pv_tcu) - _STANDBY_BELOW_KISS_MM
        st[S_PHI] = -ev[E_LASH]
    st[S_X1] = st[S_X]
    cs[C_XM] = st[S_X]
    x0 = st[S_X]
    te_prev = init[5]
    te0 = init[5]
    gain_c = 1.0 + ev[E_WC_GAIN]
    # shaft stability: step count per period so that the fastest shaft mode is resolved
    w_fast = 0.0
    if ev[E_SHAFT_K] > 0.0:
        j_min = primary_side_inertia(pv) * total_ratio(2, pv) ** 2 \
            + pv[L.DRIVELINE_SECONDARY_INERTIA_KG_M2]
        w_fast = math.sqrt(ev[E_SHAFT_K] / j_min) + ev[E_SHAFT_C] / j_min \
            + ev[E_SHAFT_COUL] / 0.05 / j_min
    delayed_engine = ev[E_ENG_DELAY] > 0.0 or ev[E_ENG_GAIN] != 1.0 or ev[E_ENG_OFF] != 0.0
    for k in range(n):
        tk = t[k]
        we_m = _meas(st[S_WE], noise_e[k], 1.0 / SPEED_QUANTUM_RAD_S)
        wc_m = _meas(gain_c * st[S_WC], noise_c[k], 1.0 / SPEED_QUANTUM_RAD_S)
        dt = t[k + 1] - tk if k < n - 1 else t[k] - t[k - 1]
        gear = int(st[S_GEAR])
        if closed:
            t_cmd, tfc, x_ref, want = _controller(kind, k, tk, dt, we_m, wc_m, gear, te_prev,
                                                  dp, cs, pv_tcu)
            tcmd[k] = t_cmd
            # CAN resolution of the TCU's signals (assumption: 0.001 mm, 0.1 N m); the truth
            # actuator gets the quantised command, so the recorded command is exact
            tfcref[k] = math.floor(tfc * 10.0 + 0.5) / 10.0
            xref[k] = math.floor(x_ref * 1000.0 + 0.5) / 1000.0
            reqgear[k] = want
        # gear actuator at the tick: dog out once asked and the clutch torque is low
        st[S_TARGET] = reqgear[k]
        if gear > 0 and reqgear[k] != gear and abs(st[S_TFC]) <= \
                pv[L.DRIVELINE_GEAR_RELEASE_TORQUE_NM]:
            st[S_GEAR] = 0.0
            st[S_TOUT] = tk
            st[S_SYNC] = 0.0
            st[S_LOCKED] = 0.0
            if ev[E_LASH] > 0.0:
                st[S_PHI] = min(max(st[S_PHI], -ev[E_LASH]), ev[E_LASH])
            else:
                st[S_PHI] = 0.0
        t_est = engine_torque(tcmd[k], te_prev, st[S_WE], dt, pv)
        out[k, O_WE] = st[S_WE]
        out[k, O_WC] = st[S_WC]
        out[k, O_WW] = st[S_WW]
        out[k, O_X] = st[S_X]
        out[k, O_GEAR] = st[S_GEAR]
        out[k, O_THCM] = st[S_THCM]
        out[k, O_THCS] = st[S_THCS]
        out[k, O_TEST] = t_est
        out[k, O_TFC] = st[S_TFC]
        out[k, O_LOCKED] = st[S_LOCKED]
        out[k, O_WEM] = we_m
        out[k, O_WCM] = wc_m
        out[k, O_TARGET] = reqgear[k]
        if k == n - 1:
            out[k, O_TCRANK] = np.nan
            break
        te_prev = t_est
        n_sub = max(int(math.ceil(dt / MAX_STEP_S - 1e-9)), 1)
        if w_fast > 0.0:
            n_sub = max(n_sub, int(math.ceil(dt * w_fast / 0.3)))
        h = dt / n_sub
        fade = temperature_factor(st[S_THCM], pv)
        if ev[E_FADE_INV_T] > 0.0 and st[S_THCM] > ev[E_FADE_ONSET]:
            z = (st[S_THCM] - ev[E_FADE_ONSET]) * ev[E_FADE_INV_T]
            fade *= math.exp(-z * z)
        work = 0.0
        crank_sum = 0.0
        for j in range(n_sub):
            t0 = tk + j * h
            tm = t0 + 0.5 * h
            if delayed_engine:
                te_d = _lookup(t, out[:, O_TEST], tm - ev[E_ENG_DELAY], k, te0)
                t_crank = delivered_torque(ev[E_ENG_GAIN] * te_d + ev[E_ENG_OFF], pv)
            else:
                t_crank = delivered_torque(t_est, pv)
            if ev[E_ACT_DELAY] > 0.0:
                u = _lookup(t, xref, tm - ev[E_ACT_DELAY], k, x0)
            else:
                u = xref[k]
            crank_sum += t_crank
            work += _step(st, t0, h, u, t_crank, fade, pv, ev)
        out[k, O_TCRANK] = crank_sum / n_sub
        theta_cm = st[S_THCM]
        st[S_THCM] = facing_temperature_step(theta_cm, theta_a, work / dt, dt, pv)
        st[S_THCS] = cushion_temperature_step(st[S_THCS], theta_cm, theta_a, dt, pv)



@dataclass
class _Run:
    """One manoeuvre through the truth plant: truth per tick and the commands."""

    m: _Manoeuvre
    out: np.ndarray
    tcmd: np.ndarray
    tfcref: np.ndarray
    xref: np.ndarray
    reqgear: np.ndarray


def _run(m: _Manoeuvre, ev: np.ndarray, pv: np.ndarray, pv_tcu: np.ndarray,
         commands: _Run | None = None) -> _Run:
    """Closed loop (``commands`` None) or open loop on another run's commands."""
    n = m.t.size
    ev = ev.copy()
    ev[E_JUD_PHASE] = m.judder_phase
    if m.nuisance is not None:  # the run's own mass and grade, the campaign's ECU bias
        pv = pv.copy()
        _apply_nuisance(m.nuisance, ev, pv)
    out = np.zeros((n, N_O))
    if commands is None:
        tcmd, tfcref, xref = np.zeros(n), np.zeros(n), np.zeros(n)
        reqgear = np.ones(n, dtype=np.int64)
        closed = True
    else:
        # open loop: the ECU estimate of the commanded run is the engine command
        tcmd = commands.out[:, O_TEST].copy()
        tfcref, xref = commands.tfcref.copy(), commands.xref.copy()
        reqgear = commands.reqgear.copy()
        closed = False
    _simulate(closed, m.kind, pv, pv_tcu, ev, m.dp, m.t, m.init, m.noise_e, m.noise_c, tcmd,
              tfcref, xref, reqgear, out)
    return _Run(m, out, tcmd, tfcref, xref, reqgear)


def _speeds(run: _Run, ev: np.ndarray) -> np.ndarray:
    """Noise-free sensor readings (omega_e, omega_c) of a run, (n, 2)."""
    return np.stack([run.out[:, O_WE], (1.0 + ev[E_WC_GAIN]) * run.out[:, O_WC]], axis=1)



def simulate_case(effects: Sequence[tuple[str, float]] = (), seed: int = 0, n_launch: int = 6,
                  n_upshift: int = 4, tolerances: bool = False) -> dict:
    """Run a case without writing files: the truth runs and the per-effect open-loop replays.

    Returns {"manoeuvres", "runs" (with effects, closed loop), "effects" (resolved),
    "effect_to_noise" and "effect_to_noise_window_max" (per effect: this effect's marginal
    change, i.e. all effects against all but this one), "total_effect_to_noise",
    "total_effect_to_noise_window_max" (all effects against none), "pv", "ev" (the case's,
    before any per-run tolerance), "nuisance" ({recording name: :class:`Nuisance`}, empty
    without tolerances)}.

    ``tolerances``: each run gets its own vehicle mass and road grade and the case one ECU
    torque bias (:mod:`.tolerances`), in the truth runs and in both arms of every
    effect-to-noise replay; False leaves the case exactly as without them.
    """
    resolved = _resolve(effects)
    pv_nom = pack(_P0)
    ev, pv = _build(resolved, pv_nom)
    mans = ([_launch(i, n_launch, seed) for i in range(n_launch)]
            + [_upshift(i, n_upshift, seed) for i in range(n_upshift)])
    if tolerances:
        gain = _ecu_torque_gain(seed)
        for m, i in zip(mans, [*range(n_launch), *range(n_upshift)], strict=True):
            m.nuisance = _draw_nuisance(seed, m.kind, i, gain)
    runs = [_run(m, ev, pv, pv_nom) for m in mans]

    def ratio(ev_b, pv_b):
        """(RMS over everything, largest RMS over a 0.5 s window) of the speed change / sigma."""
        sq, cnt, peak = 0.0, 0, 0.0
        w = int(round(WINDOW_S / SAMPLE_PERIOD_S))
        for r in runs:
            b = _run(r.m, ev_b, pv_b, pv_nom, commands=r)
            diff = _speeds(r, ev) - _speeds(b, ev_b)
            sq += float(np.sum(diff * diff))
            cnt += diff.size
            for i in range(0, diff.shape[0], w):
                peak = max(peak, float(np.sqrt(np.mean(diff[i:i + w] ** 2))))
        return (math.sqrt(sq / max(cnt, 1)) / SPEED_NOISE_RAD_S, peak / SPEED_NOISE_RAD_S)

    ratios, peaks = {}, {}
    for name, size, _ in resolved:
        if size == 0.0:
            ratios[name], peaks[name] = 0.0, 0.0
            continue
        others = [r for r in resolved if r[0] != name]
        ev_b, pv_b = _build(others, pv_nom)
        ratios[name], peaks[name] = ratio(ev_b, pv_b)
    active = [r for r in resolved if r[1] != 0.0]
    if not active:
        total = (0.0, 0.0)
    elif len(active) == 1:
        total = (ratios[active[0][0]], peaks[active[0][0]])
    else:
        total = ratio(*_build([], pv_nom))
    return {"manoeuvres": mans, "runs": runs, "effects": resolved, "effect_to_noise": ratios,
            "effect_to_noise_window_max": peaks, "total_effect_to_noise": total[0],
            "total_effect_to_noise_window_max": total[1], "pv": pv, "ev": ev,
            "nuisance": {m.name: m.nuisance for m in mans if m.nuisance is not None}}


def synthesize(out_dir, effects: Sequence[tuple[str, float]] = (), seed: int = 0,
               n_launch: int = 6, n_upshift: int = 4, position_sensor: bool = True,
               temperature_channels: bool = True, fmt: str = "csv",
               tolerances: bool = False) -> dict:
    """Write a case to ``out_dir``: recordings (+ sidecars), ``vehicle.toml``, and the blind
    ``answer_key.json``; returns the answer key.

    ``effects``: (name, size) pairs from :data:`EFFECTS` (a bare name means size 0.6);
    empty for a null case. ``tolerances``: per-run mass and grade and a campaign ECU torque
    bias (see :func:`simulate_case`); the sidecars then state a ``[tolerance]`` and the
    answer key the draws (``"tolerances"``, ``"ecu_torque_gain"``, ``"nuisance"``).
    """
    from clutch_gym.recordings import write_recording

    if fmt not in ("csv", "parquet"):
        raise ValueError(f"fmt must be 'csv' or 'parquet', got {fmt!r}")
    if n_launch < 0 or n_upshift < 0 or n_launch + n_upshift < 1:
        raise ValueError("need at least one recording (n_launch + n_upshift >= 1)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    case = simulate_case(effects, seed, n_launch, n_upshift, tolerances=tolerances)
    _P0.to_toml(out_dir / "vehicle.toml")
    names = []
    for run in case["runs"]:
        rec = _recording(run, out_dir, position_sensor, temperature_channels)
        write_recording(rec, out_dir / f"{rec.name}.{fmt}", fmt=fmt)
        names.append(rec.name)
    phases = {r.m.name: r.m.judder_phase for r in case["runs"]}
    key = {
        "seed": int(seed),
        "effects": [{"name": n, "family": EFFECTS[n].family,
                     "in_library": EFFECTS[n].in_library, "size": s,
                     "params": dict(p, phase_rad=phases) if n == "judder" else p,
                     "effect_to_noise": case["effect_to_noise"][n],
                     "effect_to_noise_window_max": case["effect_to_noise_window_max"][n]}
                    for n, s, p in case["effects"]],
        "total_effect_to_noise": case["total_effect_to_noise"],
        "total_effect_to_noise_window_max": case["total_effect_to_noise_window_max"],
        "noise": dict(NOISE, position_sensor=bool(position_sensor),
                      temperature_channels=bool(temperature_channels)),
        "recordings": names,
    }
    if tolerances:  # keys only with tolerances: a case without stays byte for byte as before
        key["tolerances"] = True
        key["ecu_torque_gain"] = _ecu_torque_gain(seed)
        key["nuisance"] = {n: {"mass_kg": u.mass_kg, "road_grade_rad": u.road_grade_rad}
                           for n, u in case["nuisance"].items()}
    path = out_dir / "answer_key.json"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(key, indent=2))
    os.replace(tmp, path)
    return key


# --------------------------------------------------------------------------------------
# Nominal replay (self-check of the null chain)
# --------------------------------------------------------------------------------------


def replay_nominal(rec, omega0: tuple[float, float] | None = None) -> np.ndarray:
    """Replay a recording through the nominal :class:`clutch_gym.plant.Plant` (thermal
    dynamics on), with the recorded command, the delay-corrected engine torque, the recorded
    gear-out, and each period's true length. Returns the replayed (omega_e, omega_c), (n, 2).

    ``omega0`` = initial (omega_e, omega_c); default: idle at rest for a launch, the mean of the
    first 5 samples for an upshift.
    """
    from clutch_gym import plant as P

    mano = rec.sidecar.get("manoeuvre", "launch")
    engaged = mano == "upshift"
    p = P.Plant(1, params=rec.params(), thermal_dynamics=True)
    if omega0 is None:
        we0 = (float(np.mean(rec.omega_e_rad_s[:5])) if engaged
               else p.params.engine.idle_speed_rad_s)
    else:
        we0 = omega0[0]
    p.reset(engaged=engaged, omega_e=we0, theta_cm=rec.initial("theta_cm_C"),
            theta_cs=rec.initial("theta_cs_C"), theta_a=rec.initial("theta_a_C"))
    if not engaged:  # the truth starts a launch with the bearing at its first command
        p.states[0, P.X_TO] = rec.x_to_ref_mm[0]
    if engaged and omega0 is not None:
        p.states[0, P.OMEGA_C] = omega0[1]
        p.states[0, P.OMEGA_W] = omega0[1] / p.params.gear_ratio(1)
    n = rec.n
    out = np.empty((n, 2))
    d = ENGINE_TORQUE_DELAY_SAMPLES
    te = np.concatenate([rec.T_e_Nm[d:], np.repeat(rec.T_e_Nm[-1:], d)])
    xr = rec.x_to_ref_mm
    s = p.states[0]
    for k in range(n):
        out[k] = s[P.OMEGA_E], s[P.OMEGA_C]
        if k == n - 1:
            break
        g = int(rec.gear[k])
        if g == 0 and s[P.GEAR] > 0:
            s[P.GEAR] = 0.0
            s[P.TARGET_GEAR] = 2.0
            s[P.NEUTRAL_TIME] = 0.0
        p.param_rows[0, L.SCENARIO_CONTROL_PERIOD_S] = rec.t_s[k + 1] - rec.t_s[k]
        p.step(np.array([te[k]]), np.array([xr[k]]))
    return out


