"""A proving-ground test campaign: manoeuvres, per-run tolerances, files and the answer key.

===================  ========================================================================
step                 what it does
===================  ========================================================================
campaign draws       speed-noise sigma U(0.15, 0.35) rad/s, ECU torque delay 1 or 2 samples,
                     ambient U(12, 30) C, TCU thermal-estimate lag U(1, 2) s and update
                     period U(0.9, 1.1) s, ECU torque tolerance b U(-2, 2) % (the engine
                     delivers (1 + b) x the ECU value), all from ``seed`` only
manoeuvres           ``n_launch`` launches (facing 80-320 C, stratified over the campaign) and
                     ``n_upshift`` upshifts (80-280 C); cushion at its eq. (1) steady state
                     minus 0-10 K (the facing was heated recently); per run a mass U(+-2 %)
                     and a grade U(+-0.003 rad) (``tolerances``); two launches below 240 C
                     and the 1st and 3rd upshift get a kick-down
closed loop          driver + ECU + TCU on the truth with the effects (:mod:`.loop`)
effect-to-noise      per effect: the same commands (bearing command, ECU torque, gear
                     request, pedal) and gear sequence (the dog-out and gear-in instants)
                     replayed open loop through the truth without it; RMS of
                     the noise-free speed readings' change over all samples and both channels,
                     / sigma; also the largest RMS over 0.5 s windows
files                ``pg_launch_NN`` / ``pg_upshift_NN`` recordings + sidecars
                     (``clutch_gym.recordings.write_recording``), ``vehicle.toml`` (nominal
                     ``ClutchParams()``), ``answer_key.json`` (blind: for the scorer only)
===================  ========================================================================

The sidecar says what a test engineer knows: the nominal mass and a zero grade with their
tolerances, the ambient temperature and the TCU's own estimate of the initial facing
temperature (a few K off, tolerance 10 K), never the truth.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from clutch_gym import layout as L
from clutch_gym.params import ClutchParams, pack
from clutch_gym.physics.thermal import cushion_steady_state_C

from . import driver as DR
from . import effects as FX
from . import loop as LP
from . import sensors as S
from . import truth as T

GENERATOR = "proving_ground"
WINDOW_S = 0.5
MASS_TOL = 0.02
GRADE_TOL = 0.003
ECU_TOL = 0.02
THETA_CM_TOL_C = 10.0

_P0 = ClutchParams()
_PV0 = pack(_P0)


def _campaign(seed: int, tolerances: bool) -> dict:
    rng = np.random.default_rng([seed, 0])
    c = {
        "speed_noise_rad_s": float(rng.uniform(0.15, 0.35)),
        "torque_delay_samples": int(rng.integers(1, 3)),
        "ambient_C": round(float(rng.uniform(12.0, 30.0)), 1),
        "temperature_lag_s": float(rng.uniform(1.0, 2.0)),
        "temperature_update_s": float(rng.uniform(0.9, 1.1)),
        "ecu_bias": float(rng.uniform(-ECU_TOL, ECU_TOL)),
    }
    if not tolerances:
        c["ecu_bias"] = 0.0
    return c


def _stratified(rng, n, lo, hi):
    if n == 0:
        return np.zeros(0)
    return lo + (hi - lo) * (rng.permutation(n) + rng.uniform(0.0, 1.0, n)) / n


def _manoeuvres(seed, n_launch, n_upshift, tolerances, camp, period):
    """Everything a run needs, drawn from the seed (independent of the effects)."""
    rng_t = np.random.default_rng([seed, 1])
    th_launch = _stratified(rng_t, n_launch, 80.0, 320.0)
    th_up = _stratified(rng_t, n_upshift, 80.0, 280.0)
    kicks_l = [i for i in range(n_launch) if th_launch[i] < 240.0][:2]
    mans = []
    tab_t, tab_x = DR.tcu_map(_PV0)
    for kind, n, temps in ((DR.LAUNCH, n_launch, th_launch), (DR.UPSHIFT, n_upshift, th_up)):
        for i in range(n):
            rng = np.random.default_rng([seed, 2 + kind, i])
            th_cm = float(temps[i])
            th_a = camp["ambient_C"]
            th_cs = float(cushion_steady_state_C(th_cm, th_a, _PV0)) - float(rng.uniform(0, 10))
            if kind == DR.LAUNCH:
                plan, sched = DR.launch_plan(rng, th_cm, i in kicks_l, _PV0)
                name = f"pg_launch_{i + 1:02d}"
            else:
                plan, sched = DR.upshift_plan(rng, i in (0, 2), _PV0)
                name = f"pg_upshift_{i + 1:02d}"
            mass = _P0.vehicle.mass_kg * (1.0 + rng.uniform(-MASS_TOL, MASS_TOL))
            grade = float(rng.uniform(-GRADE_TOL, GRADE_TOL))
            if not tolerances:
                mass, grade = _P0.vehicle.mass_kg, 0.0
            dur = float(plan[DR.P_DUR])
            stride = int(round(period / T.STEP_S))
            n_rows = int(round(dur / period)) + 1
            n_steps = (n_rows - 1) * stride
            init = np.zeros(LP.N_I)
            t_ecu0 = DR.initial_engine_torque(plan, _PV0)
            init[LP.I_WE] = plan[DR.P_W0]
            if kind == DR.LAUNCH:
                init[LP.I_WC] = 0.0
                init[LP.I_STUCK] = 0.0
                init[LP.I_X] = plan[DR.P_KISS] - 0.3
                init[LP.I_RELEASE] = plan[DR.P_T_GO]
            else:
                init[LP.I_WC] = plan[DR.P_W0]
                init[LP.I_STUCK] = 1.0
                init[LP.I_X] = plan[DR.P_XMAX]
                init[LP.I_RELEASE] = 0.0
            init[LP.I_GEAR] = 1.0
            init[LP.I_THCM] = th_cm
            init[LP.I_THCS] = th_cs
            init[LP.I_THA] = th_a
            init[LP.I_TECU] = t_ecu0
            init[LP.I_SE] = rng.uniform(0.0, 2.0 * math.pi)
            init[LP.I_SC] = rng.uniform(0.0, 2.0 * math.pi)
            est_cm0 = th_cm + float(np.clip(rng.normal(0.0, 3.0), -6.0, 6.0))
            est_cs0 = th_cs + float(np.clip(rng.normal(0.0, 3.0), -6.0, 6.0))
            temp_cfg = np.array([camp["temperature_lag_s"], camp["temperature_update_s"],
                                 rng.uniform(0.0, camp["temperature_update_s"]), est_cm0,
                                 est_cs0, S.TEMPERATURE_NOISE_C])
            pv = _PV0.copy()
            pv[L.VEHICLE_MASS_KG] = mass
            pv[L.VEHICLE_ROAD_GRADE_RAD] = grade
            mans.append({
                "name": name, "kind": kind, "manoeuvre": "launch" if kind == 0 else "upshift",
                "plan": plan, "sched": sched, "init": init, "pv": pv,
                "mass_kg": float(mass), "road_grade_rad": grade, "theta_cm0_C": th_cm,
                "theta_cs0_C": th_cs, "theta_cm_estimate0_C": round(est_cm0, 1),
                "ripple_phase_rad": float(rng.uniform(0.0, 2.0 * math.pi)),
                "noise_e": rng.standard_normal(n_steps + 1),
                "noise_c": rng.standard_normal(n_steps + 1),
                "temp_noise": rng.standard_normal(2 * int(dur / 0.85) + 8),
                "temp_cfg": temp_cfg, "stride": stride, "n_rows": n_rows,
                "n_ticks": n_steps // LP.TICK_STEPS + 1,
                "log_seed": [seed, 9, kind, i], "t_ecu0": t_ecu0,
                "tab_t": tab_t, "tab_x": tab_x,
            })
    return mans


def _simulate(m: dict, ev: np.ndarray, sigma: float, inputs: np.ndarray | None = None,
              gears: tuple[float, float] = (np.nan, np.nan)):
    """Closed loop (inputs None) or open-loop replay of manoeuvre ``m`` with effects ``ev``:
    ``inputs`` the closed-loop ticks, ``gears`` its (dog-out, gear-in) instants (NaN for a
    launch: no shift)."""
    rows = np.zeros((m["n_rows"], LP.N_R))
    ticks = np.zeros((m["n_ticks"], LP.N_K))
    summary = np.zeros(LP.N_S)
    closed = inputs is None
    pvw = T.working_params(m["pv"], ev)
    init = m["init"].copy()
    if not closed:
        init[LP.I_FORCE_OUT], init[LP.I_FORCE_IN] = gears
    LP.run(closed, m["plan"], m["sched"], pvw, _PV0, ev, init, m["tab_t"], m["tab_x"],
           m["noise_e"], m["noise_c"], sigma, m["temp_noise"], m["temp_cfg"], m["stride"],
           m["n_rows"], ticks if closed else inputs, rows, ticks, summary)
    return rows, ticks, summary


def _recording_columns(m: dict, rows: np.ndarray, camp: dict, period: float,
                       position_sensor: bool, temperature_channels: bool) -> dict:
    rng = np.random.default_rng(m["log_seed"])
    n = rows.shape[0]
    cols = {
        "t_s": S.time_stamps(n, period, rng),
        "omega_e_rad_s": np.round(rows[:, LP.R_WE_M], 6),
        "omega_c_rad_s": np.round(rows[:, LP.R_WC_M], 6),
        "T_e_Nm": S.resolution(S.delayed(rows[:, LP.R_TECU], camp["torque_delay_samples"],
                                         m["t_ecu0"]), S.TORQUE_QUANTUM_NM),
        "x_to_ref_mm": S.resolution(rows[:, LP.R_XREF], S.COMMAND_QUANTUM_MM),
        "gear": rows[:, LP.R_GEAR].astype(np.int64),
        "theta_a_C": np.full(n, camp["ambient_C"]),
        "T_fc_ref_Nm": S.resolution(rows[:, LP.R_TFCREF], 0.1),
    }
    x_meas = S.position_reading(rows[:, LP.R_XA], rng)
    if position_sensor:
        cols["x_to_mm"] = x_meas
    if temperature_channels:
        cols["theta_cm_C"] = S.resolution(rows[:, LP.R_THCM_EST], S.TEMPERATURE_QUANTUM_C)
        cols["theta_cs_C"] = S.resolution(rows[:, LP.R_THCS_EST], S.TEMPERATURE_QUANTUM_C)
    return cols


def _sidecar(m: dict, camp: dict, tolerances: bool) -> dict:
    side = {
        "params": "vehicle.toml",
        "manoeuvre": m["manoeuvre"],
        "initial": {"theta_cm_C": m["theta_cm_estimate0_C"], "theta_a_C": camp["ambient_C"]},
        "known": {"mass_kg": _P0.vehicle.mass_kg, "road_grade_rad": 0.0},
        "tolerance": {"theta_cm_C": THETA_CM_TOL_C},
    }
    if tolerances:
        side["tolerance"].update(mass_kg=MASS_TOL * _P0.vehicle.mass_kg,
                                 road_grade_rad=GRADE_TOL)
    return side


def _gears(run) -> tuple[float, float]:
    """The closed-loop run's gear sequence: (dog-out, gear-in) instants, s (NaN: none)."""
    s = run["summary"]
    return (np.nan if s["gear_out_s"] is None else s["gear_out_s"],
            np.nan if s["gear_in_s"] is None else s["gear_in_s"])


def _ratios(runs, ev_fn, sigma, period):
    """(RMS, largest 0.5 s window RMS) / sigma of the reading change when the runs' commands
    drive a truth with the effects ev_fn(run) instead."""
    sq, cnt, peak = 0.0, 0, 0.0
    w = max(int(round(WINDOW_S / period)), 1)
    for r in runs:
        rows_b, _, _ = _simulate(r["m"], ev_fn(r), sigma, r["ticks"], _gears(r))
        a = r["rows"][:, [LP.R_WE_NF, LP.R_WC_NF]]
        b = rows_b[:, [LP.R_WE_NF, LP.R_WC_NF]]
        diff = a - b
        sq += float(np.sum(diff * diff))
        cnt += diff.size
        for i in range(0, diff.shape[0], w):
            peak = max(peak, float(np.sqrt(np.mean(diff[i:i + w] ** 2))))
    return math.sqrt(sq / max(cnt, 1)) / sigma, peak / sigma


def simulate_case(effects=(), seed: int = 0, n_launch: int = 6, n_upshift: int = 4,
                  position_sensor: bool = True, temperature_channels: bool = True,
                  tolerances: bool = True, sample_period_s: float = 0.01,
                  effect_to_noise: bool = True) -> dict:
    """Run a campaign without writing files.

    Returns {"campaign", "effects" (resolved (name, size, params)), "runs" (per recording:
    name, manoeuvre, columns, sidecar, summary, truth rows, ...), "effect_to_noise",
    "effect_to_noise_window_max" (per effect, marginal: all effects vs all but this one),
    "total_effect_to_noise", "total_effect_to_noise_window_max" (all vs none)}.
    """
    period = float(sample_period_s)
    stride = round(period / T.STEP_S)
    if not (0.002 - 1e-12 <= period <= 0.1) or abs(stride * T.STEP_S - period) > 1e-9:
        raise ValueError(f"sample_period_s must be a whole number of milliseconds in "
                         f"[0.002, 0.1] s, got {sample_period_s!r}")
    if n_launch < 0 or n_upshift < 0 or n_launch + n_upshift < 1:
        raise ValueError("need at least one recording (n_launch + n_upshift >= 1)")
    resolved = FX.resolve(effects)
    camp = _campaign(seed, tolerances)
    sigma = camp["speed_noise_rad_s"]
    gain = 1.0 + camp["ecu_bias"]
    runs = []
    for m in _manoeuvres(seed, n_launch, n_upshift, tolerances, camp, period):
        ev = FX.effect_vector(resolved, gain, m["ripple_phase_rad"])
        rows, ticks, summary = _simulate(m, ev, sigma)
        if not np.all(np.isfinite(rows)) or summary[LP.S_NONFINITE]:
            raise FloatingPointError(f"{m['name']}: the truth produced a non-finite value")
        runs.append({
            "name": m["name"], "manoeuvre": m["manoeuvre"], "m": m, "rows": rows,
            "ticks": ticks, "summary": _summary_dict(summary),
            "columns": _recording_columns(m, rows, camp, period, position_sensor,
                                          temperature_channels),
            "sidecar": _sidecar(m, camp, tolerances),
        })
    ratios, peaks = {}, {}
    total = (0.0, 0.0)
    if effect_to_noise:
        for name, size, _ in resolved:
            if size == 0.0:
                ratios[name], peaks[name] = 0.0, 0.0
                continue
            others = [e for e in resolved if e[0] != name]
            ratios[name], peaks[name] = _ratios(
                runs, lambda r, o=others: FX.effect_vector(o, gain, r["m"]["ripple_phase_rad"]),
                sigma, period)
        active = [e for e in resolved if e[1] != 0.0]
        if len(active) == 1:
            total = (ratios[active[0][0]], peaks[active[0][0]])
        elif active:
            total = _ratios(runs, lambda r: FX.effect_vector([], gain), sigma, period)
    return {"campaign": camp, "effects": resolved, "runs": runs, "effect_to_noise": ratios,
            "effect_to_noise_window_max": peaks, "total_effect_to_noise": total[0],
            "total_effect_to_noise_window_max": total[1], "sample_period_s": period,
            "position_sensor": bool(position_sensor),
            "temperature_channels": bool(temperature_channels), "seed": int(seed),
            "tolerances": bool(tolerances)}


def _summary_dict(s: np.ndarray) -> dict:
    def f(v):
        v = float(v)
        return None if math.isnan(v) else v
    return {"lock_time_s": f(s[LP.S_LOCK]), "min_omega_e_rad_s": f(s[LP.S_MIN_WE]),
            "max_omega_e_rad_s": f(s[LP.S_MAX_WE]), "final_gear": int(s[LP.S_FINAL_GEAR]),
            "final_locked": bool(s[LP.S_FINAL_STUCK] > 0.5),
            "gear_out_s": f(s[LP.S_GEAR_OUT]), "gear_in_s": f(s[LP.S_GEAR_IN]),
            "tcu_lock_s": f(s[LP.S_TCU_LOCK]),
            "breakaways_after_lock": int(s[LP.S_UNSTICK_AFTER_LOCK])}


def answer_key(case: dict) -> dict:
    """The blind answer key of a simulated case (same shape the scorer reads)."""
    camp = case["campaign"]
    phases = {r["name"]: r["m"]["ripple_phase_rad"] for r in case["runs"]}
    effects = []
    for name, size, prm in case["effects"]:
        spec = FX.EFFECTS[name]
        p = dict(prm, phase_rad=phases) if name == "torque_ripple" else dict(prm)
        effects.append({"name": name, "family": spec.family, "in_library": spec.in_library,
                        "size": size, "form": spec.form, "params": p,
                        "effect_to_noise": case["effect_to_noise"].get(name),
                        "effect_to_noise_window_max":
                            case["effect_to_noise_window_max"].get(name)})
    return {
        "generator": GENERATOR,
        "seed": case["seed"],
        "effects": effects,
        "total_effect_to_noise": case["total_effect_to_noise"],
        "total_effect_to_noise_window_max": case["total_effect_to_noise_window_max"],
        "noise": {
            "sample_period_s": case["sample_period_s"],
            "jitter_max_s": min(S.JITTER_S, 0.3 * case["sample_period_s"]),
            "torque_delay_samples": camp["torque_delay_samples"],
            "speed_noise_rad_s": camp["speed_noise_rad_s"],
            "speed_quantum_rad_s": S.SPEED_QUANTUM_RAD_S,
            "speed_sensor": "tooth period: 60-2 engine, 30 clutch shaft, 10 ms average",
            "torque_quantum_Nm": S.TORQUE_QUANTUM_NM,
            "position_sigma_mm": S.POSITION_NOISE_MM,
            "position_quantum_mm": S.POSITION_QUANTUM_MM,
            "temperature_sigma_C": S.TEMPERATURE_NOISE_C,
            "temperature_lag_s": camp["temperature_lag_s"],
            "temperature_update_s": camp["temperature_update_s"],
            "position_sensor": case["position_sensor"],
            "temperature_channels": case["temperature_channels"],
        },
        "nuisance": {r["name"]: {"mass_kg": r["m"]["mass_kg"],
                                 "road_grade_rad": r["m"]["road_grade_rad"],
                                 "theta_cm0_C": r["m"]["theta_cm0_C"],
                                 "theta_cs0_C": r["m"]["theta_cs0_C"]}
                     for r in case["runs"]},
        "ecu_torque_gain": 1.0 + camp["ecu_bias"],
        "tolerances": case["tolerances"],
        "runs": {r["name"]: r["summary"] for r in case["runs"]},
        "recordings": [r["name"] for r in case["runs"]],
    }


def synthesize(out_dir, effects=(), seed: int = 0, n_launch: int = 6, n_upshift: int = 4,
               position_sensor: bool = True, temperature_channels: bool = True,
               fmt: str = "csv", tolerances: bool = True,
               sample_period_s: float = 0.01) -> dict:
    """Write a campaign to ``out_dir`` (recordings + sidecars, ``vehicle.toml``, the blind
    ``answer_key.json``); returns the answer key.

    ``effects``: names (size 0.6), (name, size) pairs or "name=size" strings from
    :data:`EFFECTS`; empty for a null case.
    """
    from clutch_gym.recordings import Recording, write_recording

    if fmt not in ("csv", "parquet"):
        raise ValueError(f"fmt must be 'csv' or 'parquet', got {fmt!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    case = simulate_case(effects, seed, n_launch, n_upshift, position_sensor,
                         temperature_channels, tolerances, sample_period_s)
    vehicle = out_dir / "vehicle.toml"
    _P0.to_toml(vehicle)
    for r in case["runs"]:
        side = {k: v for k, v in r["sidecar"].items() if k != "params"}
        rec = Recording(name=r["name"], path=None, sidecar=side, params_path=vehicle,
                        **r["columns"])
        write_recording(rec, out_dir / f"{r['name']}.{fmt}", fmt=fmt)
    key = answer_key(case)
    path = out_dir / "answer_key.json"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(key, indent=2))
    os.replace(tmp, path)
    return key
