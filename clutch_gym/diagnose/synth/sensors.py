"""The sensor chain: sample timing, noise and quantisation constants, the compiled speed
reading, and the Recording (columns and sidecar) built from a truth run."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numba
import numpy as np

from clutch_gym.diagnose.synth.effects import _P0
from clutch_gym.diagnose.synth.tolerances import _sidecar_tolerance
from clutch_gym.diagnose.synth.truth import O_GEAR, O_TEST, O_THCM, O_THCS, O_WCM, O_WEM, O_X

if TYPE_CHECKING:
    from clutch_gym.diagnose.synth.case import _Run

__all__ = [
    "SAMPLE_PERIOD_S", "JITTER_S", "SPEED_NOISE_RAD_S", "SPEED_QUANTUM_RAD_S",
    "TORQUE_QUANTUM_NM", "ENGINE_TORQUE_DELAY_SAMPLES", "POSITION_NOISE_MM",
    "POSITION_QUANTUM_MM", "TEMPERATURE_NOISE_C", "TEMPERATURE_UPDATE_S", "AMBIENT_C", "NOISE",
]

# --------------------------------------------------------------------------------------
# Sensor chain and timing
# --------------------------------------------------------------------------------------
SAMPLE_PERIOD_S = 0.01        # 100 Hz CAN logging (mismatch_tool.md §2: median 10 ms)
JITTER_S = 0.001              # brief: |jitter| <= 1 ms, uniform
SPEED_NOISE_RAD_S = 0.3       # brief: Gaussian sigma on both speeds
SPEED_QUANTUM_RAD_S = 0.1     # brief: speed quantisation
TORQUE_QUANTUM_NM = 0.5       # brief: ECU torque signal resolution
ENGINE_TORQUE_DELAY_SAMPLES = 1  # brief: the ECU estimate arrives one sample late
POSITION_NOISE_MM = 0.01      # brief: bearing position sensor sigma
POSITION_QUANTUM_MM = 0.005   # brief: bearing position resolution
TEMPERATURE_NOISE_C = 1.0     # brief: TCU temperature estimate sigma
TEMPERATURE_UPDATE_S = 0.5    # brief: slow channel, sample and hold
AMBIENT_C = 25.0              # brief: ambient air, constant

NOISE = {
    "sample_period_s": SAMPLE_PERIOD_S, "jitter_max_s": JITTER_S,
    "speed_sigma_rad_s": SPEED_NOISE_RAD_S, "speed_quantum_rad_s": SPEED_QUANTUM_RAD_S,
    "torque_quantum_Nm": TORQUE_QUANTUM_NM, "torque_delay_samples": ENGINE_TORQUE_DELAY_SAMPLES,
    "position_sigma_mm": POSITION_NOISE_MM, "position_quantum_mm": POSITION_QUANTUM_MM,
    "temperature_sigma_C": TEMPERATURE_NOISE_C, "temperature_update_s": TEMPERATURE_UPDATE_S,
}


@numba.njit(cache=True)
def _meas(v, noise, per_unit):
    """Sensor reading: v + noise rounded to 1/per_unit (division keeps decimals exact)."""
    return math.floor((v + noise) * per_unit + 0.5) / per_unit



def _recording(run: _Run, out_dir: Path, position_sensor: bool, temperature_channels: bool):
    from clutch_gym.recordings import Recording

    m = run.m
    rng = m.rng
    n = m.t.size
    o = run.out
    te = np.empty(n)
    d = ENGINE_TORQUE_DELAY_SAMPLES
    te[d:] = o[:n - d, O_TEST]
    te[:d] = m.init[5]
    te = np.round(te / TORQUE_QUANTUM_NM) * TORQUE_QUANTUM_NM
    cols = {
        "t_s": m.t.copy(),
        "omega_e_rad_s": o[:, O_WEM].copy(),
        "omega_c_rad_s": o[:, O_WCM].copy(),
        "T_e_Nm": te,
        "gear": o[:, O_GEAR].astype(np.int64),
        "x_to_ref_mm": run.xref.copy(),
        "theta_a_C": np.full(n, AMBIENT_C),
        "T_fc_ref_Nm": run.tfcref.copy(),
    }
    if position_sensor:
        x = o[:, O_X] + rng.normal(0.0, POSITION_NOISE_MM, n)
        cols["x_to_mm"] = np.floor(x / POSITION_QUANTUM_MM + 0.5) / (1.0 / POSITION_QUANTUM_MM)
    if temperature_channels:
        every = int(round(TEMPERATURE_UPDATE_S / SAMPLE_PERIOD_S))
        for col, idx in (("theta_cm_C", O_THCM), ("theta_cs_C", O_THCS)):
            upd = np.arange(0, n, every)
            vals = np.round(o[upd, idx] + rng.normal(0.0, TEMPERATURE_NOISE_C, upd.size), 1)
            cols[col] = vals[np.arange(n) // every]
    sidecar = {"params": "vehicle.toml",
               "manoeuvre": "launch" if m.kind == 0 else "upshift",
               "initial": {"theta_cm_C": float(m.init[1]), "theta_cs_C": float(m.init[2]),
                           "theta_a_C": float(m.init[3])},
               "known": {"road_grade_rad": _P0.vehicle.road_grade_rad,
                         "mass_kg": _P0.vehicle.mass_kg}}
    if m.nuisance is not None:  # what the campaign knows of its per-run mass and grade
        sidecar["tolerance"] = _sidecar_tolerance()
    return Recording(name=m.name, path=None, sidecar=sidecar,
                     params_path=out_dir / "vehicle.toml", **cols)


