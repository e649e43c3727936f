"""The logger: 10-ms samples with +-0.5 ms timing jitter, noisy quantised speeds, position
sensor, ECU torque quantised and one sample late, 1-Hz sample-and-hold temperatures."""
from __future__ import annotations

import numpy as np

from .plant import H, SUB

PERIOD = SUB * H            # 10 ms
JITTER_P = (0.2, 0.6, 0.2)  # sample taken one 0.5-ms step early / on time / late
SIG_WE, SIG_WC, SPEED_LSB = 0.35, 0.45, 0.1     # rad/s
SIG_X, X_LSB = 0.015, 0.01                      # mm
T_LSB, T_DELAY = 0.5, 1                         # N m, samples
TEMP_PERIOD = 100                               # samples (1 s)
SIG_TCM, SIG_TCS, SIG_TA, TEMP_LSB = 3.0, 2.0, 0.3, 0.5


def q(v, lsb):
    return np.round(v / lsb) * lsb


def _sample_hold(v, rng, sigma, lsb):
    n = len(v)
    phase = int(rng.integers(0, TEMP_PERIOD))
    upd = np.zeros(n, bool)
    upd[0] = True
    upd[phase::TEMP_PERIOD] = True
    idx = np.maximum.accumulate(np.where(upd, np.arange(n), 0))
    meas = q(v + sigma * rng.standard_normal(n), lsb)
    return meas[idx]


def log_run(rec, i, k0, n, rng, gains, tha):
    """Samples k0 .. k0+n-1 of vehicle i.  Returns (columns, clean speed readings)."""
    slot = rng.choice(3, size=n, p=JITTER_P)
    k = np.arange(k0, k0 + n)

    def pick(name):
        return rec[name][k, slot, i]

    t = np.round(((k - k0) * SUB + slot - 1) * H, 4)
    t[0] = max(t[0], 0.0)
    ge, gc = gains
    we_c, wc_c = ge * pick("we"), gc * pick("wc")
    ne, nc = rng.standard_normal(n), rng.standard_normal(n)
    we_m, wc_m = q(we_c + SIG_WE * ne, SPEED_LSB), q(wc_c + SIG_WC * nc, SPEED_LSB)
    Te = pick("Test")
    Te_log = q(np.concatenate([Te[:T_DELAY], Te[:-T_DELAY]]), T_LSB)
    cols = {
        "t_s": t,
        "omega_e_rad_s": np.round(we_m, 1),
        "omega_c_rad_s": np.round(wc_m, 1),
        "T_e_Nm": Te_log,
        "x_to_mm": np.round(q(pick("x") + SIG_X * rng.standard_normal(n), X_LSB), 2),
        "x_to_ref_mm": np.round(pick("xref"), 3),
        "gear": pick("gear").astype(int),
        "theta_cm_C": _sample_hold(pick("thcm"), rng, SIG_TCM, TEMP_LSB),
        "theta_cs_C": _sample_hold(pick("thcs"), rng, SIG_TCS, TEMP_LSB),
        "theta_a_C": _sample_hold(np.full(n, tha), rng, SIG_TA, TEMP_LSB),
        "T_fc_ref_Nm": np.round(pick("Tfc_ref"), 1),
    }
    clean = np.stack([we_c, wc_c])
    noise = np.stack([we_m - we_c, wc_m - wc_c])
    return cols, clean, noise, {"locked": pick("locked"), "we_true": pick("we"),
                                "wc_true": pick("wc"), "gear": cols["gear"],
                                "thcm_true": pick("thcm")}
