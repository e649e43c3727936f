"""A test-day log: one long recording of many manoeuvres with idling in between.

A day on a test track is logged as one file at 100 Hz for hours (10^6 rows ~ 2.8 h): the
manoeuvres of this generator (launches, upshifts) separated by the vehicle standing with the
engine idling and the clutch open. :func:`long_drive` builds such a log from a pool of
:func:`~clutch_gym.diagnose.synth.synthesize` manoeuvres, cycled (fresh sensor noise on the
idle, the manoeuvres as recorded):

* idle: the standstill of a launch's first sample (engine on its idle governor, clutch open,
  1st gear, vehicle at rest), held, with the generator's sensor chain (speeds N(0, 0.3 rad/s)
  quantised to 0.1, bearing N(0, 0.01 mm) to 0.005 mm, 10 ms ticks with +-1 ms jitter); the
  temperature estimates ramp from the last manoeuvre's end to the next one's start, updated
  every 0.5 s;
* joins: the state before and after a manoeuvre differ (an upshift starts at speed), so a
  single neutral sample marks each join: the replay restarts its windows at every gear
  change, as it does at a real one, so a join is not a mismatch;
* the bearing is logged as measured (``x_to_mm``), not as the command: the replay's actuator
  model filters the command over the whole log, and the command's jump at a join would be
  a lag no real log shows (the actuator modules, which need the command, do not apply).

Used by ``benchmarks/bench_diagnose.py --long`` and the tests of the long-recording path.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from clutch_gym.recordings import COLUMNS, Recording, read_folder, write_recording

__all__ = ["long_drive"]


def _idle(state: dict, n: int, t0: float, th0: tuple, th1: tuple, rng) -> dict:
    """``n`` samples of the idle ``state`` from time ``t0`` (module docstring)."""
    k = np.arange(1, n + 1)
    out = {"t_s": t0 + 0.01 * k + rng.uniform(-1e-3, 1e-3, n)}
    for c in ("omega_e_rad_s", "omega_c_rad_s"):
        out[c] = np.round((state[c] + rng.normal(0.0, 0.3, n)) / 0.1) * 0.1
    out["omega_c_rad_s"] = np.abs(out["omega_c_rad_s"])
    for c in ("T_e_Nm", "x_to_ref_mm", "T_fc_ref_Nm", "theta_a_C"):
        if c in state:
            out[c] = np.full(n, state[c])
    if "x_to_mm" in state:
        out["x_to_mm"] = np.round((state["x_to_mm"] + rng.normal(0.0, 0.01, n)) / 0.005) * 0.005
    out["gear"] = np.full(n, int(state["gear"]), np.int64)
    held = (k // 50) * 50 / max(n, 1)      # estimates updated every 0.5 s
    for c, a, b in (("theta_cm_C", th0[0], th1[0]), ("theta_cs_C", th0[1], th1[1])):
        if c in state:
            out[c] = a + (b - a) * held
    return out


def long_drive(out_path, n_rows: int, seed: int = 0, n_launch: int = 4, n_upshift: int = 4,
               idle_s: float = 40.0, effects=()) -> Path:
    """Write a ``n_rows``-row test-day log (module docstring) to ``out_path`` (``.csv`` or
    ``.parquet``), with its sidecar and ``vehicle.toml`` beside it; returns the path."""
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng([seed, 11])
    with tempfile.TemporaryDirectory() as tmp:
        from clutch_gym.diagnose.synth import synthesize

        synthesize(Path(tmp), effects=effects, seed=seed, n_launch=n_launch,
                   n_upshift=n_upshift, fmt="parquet")
        pool, _ = read_folder(tmp)
        (out_path.parent / "vehicle.toml").write_text((Path(tmp) / "vehicle.toml").read_text())
    launches = [r for r in pool if r.sidecar.get("manoeuvre") == "launch"] or pool
    rest = {c: float(getattr(launches[0], c)[0]) for c in COLUMNS
            if getattr(launches[0], c) is not None}
    rest["omega_c_rad_s"] = 0.0
    order = [pool[i % len(pool)] for i in rng.permutation(len(pool) * 64)]
    pieces: list[dict] = []
    rows, t_end, k = 0, -0.01, 0
    last_th = (rest.get("theta_cm_C", 25.0), rest.get("theta_cs_C", 25.0))
    first = None
    while rows < n_rows:
        rec = order[k % len(order)]
        k += 1
        first = first or rec
        th_next = (float(rec.theta_cm_C[0]) if rec.theta_cm_C is not None else 25.0,
                   float(rec.theta_cs_C[0]) if rec.theta_cs_C is not None else 25.0)
        n_idle = int(100 * idle_s * rng.uniform(0.5, 1.5)) if pieces else 200
        pieces.append(_idle(rest, n_idle, t_end, last_th, th_next, rng))
        t_end = float(pieces[-1]["t_s"][-1])
        # the join: one neutral sample (a window restart, as at a real gear change)
        marker = {c: v[-1:].copy() for c, v in pieces[-1].items()}
        marker["t_s"] = np.array([t_end + 0.01])
        marker["gear"] = np.zeros(1, np.int64)
        pieces.append(marker)
        cols = rec.columns()
        shift = t_end + 0.02 - float(cols["t_s"][0])
        pieces.append({c: (v + shift if c == "t_s" else v.copy()) for c, v in cols.items()})
        t_end = float(pieces[-1]["t_s"][-1])
        last_th = (float(rec.theta_cm_C[-1]) if rec.theta_cm_C is not None else 25.0,
                   float(rec.theta_cs_C[-1]) if rec.theta_cs_C is not None else 25.0)
        after = {c: v[-1:].copy() for c, v in cols.items()}
        after["t_s"] = np.array([t_end + 0.01])
        after["gear"] = np.zeros(1, np.int64)
        pieces.append(after)
        t_end += 0.01
        rows = sum(len(p["t_s"]) for p in pieces)
    names = [c for c in COLUMNS if all(c in p for p in pieces) and c != "x_to_ref_mm"]
    data = {c: np.concatenate([p[c] for p in pieces])[:n_rows] for c in names}
    side = {k: v for k, v in first.sidecar.items() if k != "params"}
    side["manoeuvre"] = "test_day"
    side["initial"] = {"theta_a_C": rest.get("theta_a_C", 25.0)}
    if "theta_cm_C" in data:
        side["initial"]["theta_cm_C"] = float(data["theta_cm_C"][0])
    rec = Recording(name=out_path.stem, path=None, sidecar=side,
                    params_path=out_path.parent / "vehicle.toml", **data)
    write_recording(rec, out_path)
    return out_path
