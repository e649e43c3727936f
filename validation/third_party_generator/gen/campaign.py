"""A campaign = 10 runs of one vehicle (6 launches, 4 upshifts) with per-run tolerances;
simulation of many campaigns in one vectorised batch; effect-to-noise; file writing."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .effects import build_E
from .nominal import Nominal
from .plant import SUB, H
from .sensors import log_run, PERIOD
from . import sensors
from .sim import simulate

PREROLL = 0.5
N_LAUNCH, N_UP = 6, 4
MASS_SIGMA, MASS_TOL = 0.01, 0.02          # of nominal
GRADE_SIGMA, GRADE_TOL = 0.0015, 0.003     # rad
THETA_EST_SIGMA, THETA_TOL = 5.0, 10.0     # C, sidecar's initial facing temperature
GAIN_HALF = 0.02


def draw_campaign(seed: int, nom: Nominal):
    """Per-run nuisances and driver inputs (deterministic in ``seed``)."""
    rng = np.random.default_rng([seed, 0])
    n = N_LAUNCH + N_UP
    man = np.array([0] * N_LAUNCH + [1] * N_UP)
    order = rng.permutation(n)                       # file order: manoeuvres interleaved
    man = man[order]
    gain = float(rng.uniform(1 - GAIN_HALF, 1 + GAIN_HALF))
    mass = nom.m * (1 + np.clip(MASS_SIGMA * rng.standard_normal(n), -MASS_TOL, MASS_TOL))
    grade = np.clip(GRADE_SIGMA * rng.standard_normal(n), -GRADE_TOL, GRADE_TOL)
    # facing temperatures stratified over the campaign: launches 60..280 C, upshifts 150..320 C
    thl = np.linspace(60, 280, N_LAUNCH) + rng.uniform(-8, 8, N_LAUNCH)
    thu = np.linspace(150, 320, N_UP) + rng.uniform(-8, 0, N_UP)
    thl[0], thu[-1] = 60.0 + rng.uniform(0, 3), 320.0 - rng.uniform(0, 3)
    th = np.empty(n)
    th[man == 0] = rng.permutation(thl)
    th[man == 1] = rng.permutation(thu)
    tha = rng.uniform(15, 32, n)
    U = lambda lo, hi: rng.uniform(lo, hi, n)
    drv = dict(man=man, t_go=PREROLL + U(0.3, 0.6), T_L=U(95, 135), wL=U(170, 210),
               s_close=U(40, 60), Tc=U(0.4, 0.6), T_after=U(35, 60),
               t_req=PREROLL + U(0.8, 1.4), T_p1=U(60, 95), T_p2=U(70, 110), Tc2=U(0.4, 0.55))
    w0 = U(220, 260)
    dur = np.where(man == 0, U(6.5, 7.5), U(6.0, 7.0))
    th_est = np.round(th + THETA_EST_SIGMA * rng.standard_normal(n), 1)
    veh = dict(man=man, mass=mass, grade=grade, thcm0=th, tha=tha, gain=np.full(n, gain),
               w0=w0, T0=drv["T_p1"].copy())
    stems = [f"run_{j + 1:02d}" for j in range(n)]
    return dict(seed=seed, n=n, veh=veh, drv=drv, dur=dur, gain=gain, th_est=th_est,
                stems=stems)


def simulate_campaigns(nom, jobs):
    """``jobs``: list of (campaign, [(Effect, size), ...]).  Returns one rec per job."""
    cat = lambda key, src: np.concatenate([c[src][key] for c, _ in jobs])
    veh = {k: cat(k, "veh") for k in jobs[0][0]["veh"]}
    drv = {k: cat(k, "drv") for k in jobs[0][0]["drv"]}
    effs = [list(e) for c, e in jobs for _ in range(c["n"])]
    E = build_E(nom, len(effs), effs)
    rngs = [np.random.default_rng([c["seed"], j, 1]) for c, _ in jobs for j in range(c["n"])]
    t_end = PREROLL + max(float(c["dur"].max()) for c, _ in jobs) + 0.05
    rec = simulate(nom, E, veh, drv, t_end, rngs)
    out, i0 = [], 0
    for c, _ in jobs:
        out.append({k: v[:, :, i0:i0 + c["n"]] for k, v in rec.items()})
        i0 += c["n"]
    return out, E


def simulate_batched(nom, jobs, batch_keys):
    """``simulate_campaigns`` once per batch: jobs with equal ``batch_keys`` are simulated
    together (a batch's longest run sets every run's plant/TCU-noise length, so a batch's
    results do not depend on jobs outside it).  Returns the recs in job order."""
    recs = [None] * len(jobs)
    for key in dict.fromkeys(batch_keys):
        sel = [n for n, b in enumerate(batch_keys) if b == key]
        out, _ = simulate_campaigns(nom, [jobs[n] for n in sel])
        for n, r in zip(sel, out):
            recs[n] = r
    return recs


def log_campaign(camp, rec, gains_e, gains_c):
    """Logger output of every run: list of (cols, clean, noise, truth)."""
    k0 = int(round(PREROLL / PERIOD))
    runs = []
    for j in range(camp["n"]):
        n = int(round(camp["dur"][j] / PERIOD)) + 1
        rng = np.random.default_rng([camp["seed"], j, 2])
        runs.append(log_run(rec, j, k0, n, rng, (gains_e[j], gains_c[j]),
                            camp["veh"]["tha"][j]))
    return runs


def effect_to_noise(runs_eff, runs_nom):
    d = np.concatenate([(a[1] - b[1]).ravel() for a, b in zip(runs_eff, runs_nom)])
    nz = np.concatenate([a[2].ravel() for a in runs_eff])
    sigma = float(np.sqrt(np.mean(nz ** 2)))
    return float(np.sqrt(np.mean(d ** 2)) / sigma), sigma


def sidecar_text(camp, j, nom):
    man = "launch" if camp["veh"]["man"][j] == 0 else "upshift"
    tha = float(np.round(camp["veh"]["tha"][j], 1))
    return (f'params = "vehicle.toml"\nmanoeuvre = "{man}"\n\n[initial]\n'
            f'theta_cm_C = {float(camp["th_est"][j])!r}\ntheta_a_C = {tha!r}\n\n[known]\n'
            f'road_grade_rad = 0.0\nmass_kg = {float(nom.m)!r}\n\n[tolerance]\n'
            f'mass_kg = {float(nom.m * MASS_TOL)!r}\nroad_grade_rad = {GRADE_TOL!r}\n'
            f'theta_cm_C = {THETA_TOL!r}\n')


COLUMN_ORDER = ("t_s", "omega_e_rad_s", "omega_c_rad_s", "T_e_Nm", "x_to_mm", "x_to_ref_mm",
                "gear", "theta_cm_C", "theta_cs_C", "theta_a_C", "T_fc_ref_Nm")


def write_recordings(folder: Path, camp, runs, nom, omit_x=False, omit_temps=False):
    import pandas as pd
    folder.mkdir(parents=True, exist_ok=True)
    nom.p.to_toml(folder / "vehicle.toml")
    drop = set()
    if omit_x:
        drop.add("x_to_mm")
    if omit_temps:
        drop |= {"theta_cm_C", "theta_cs_C"}
    for j, (cols, *_rest) in enumerate(runs):
        stem = camp["stems"][j]
        df = pd.DataFrame({c: cols[c] for c in COLUMN_ORDER if c not in drop})
        df.to_csv(folder / f"{stem}.csv", index=False, float_format="%.6g", lineterminator="\n")
        (folder / f"{stem}.toml").write_text(sidecar_text(camp, j, nom))
    return sorted(drop)


def noise_description(sigma):
    s = sensors
    return {"sample_period_s": PERIOD, "sample_jitter_s": H,
            "sample_jitter_probabilities": list(s.JITTER_P),
            "torque_delay_samples": s.T_DELAY, "torque_quantum_Nm": s.T_LSB,
            "speed_noise_rad_s": round(sigma, 5),
            "speed_noise_engine_sigma_rad_s": s.SIG_WE, "speed_noise_clutch_sigma_rad_s": s.SIG_WC,
            "speed_quantum_rad_s": s.SPEED_LSB, "position_noise_mm": s.SIG_X,
            "position_quantum_mm": s.X_LSB,
            "temperature_sample_hold_s": s.TEMP_PERIOD * PERIOD,
            "facing_temperature_noise_C": s.SIG_TCM, "cushion_temperature_noise_C": s.SIG_TCS,
            "ambient_temperature_noise_C": s.SIG_TA, "temperature_quantum_C": s.TEMP_LSB,
            "sidecar_theta_cm_sigma_C": THETA_EST_SIGMA, "tcu_speed_noise_rad_s": 0.3,
            "mass_sigma_of_nominal": MASS_SIGMA, "grade_sigma_rad": GRADE_SIGMA,
            "integrator": "fixed-step RK4, 0.5 ms", "preroll_s": PREROLL}
