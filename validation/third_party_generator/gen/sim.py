"""Closed-loop simulation of a batch of runs: TCU every 10 ms, plant every 0.5 ms, and the
true signals kept at the three 0.5-ms grid points around every 10-ms logging instant (the
logger's jitter picks one of them)."""
from __future__ import annotations

import numpy as np

from .plant import H, SUB, Plant, IWP, IWC, ICM, ICS
from .tcu import TCU

TCU_SPEED_NOISE = 0.3     # rad/s, the TCU's own speed signals
TCU_POS_NOISE = 0.01      # mm

SIGNALS = ("we", "wc", "x", "Test", "gear", "thcm", "thcs", "xref", "Tfc_ref", "locked")


def simulate(nom, E, veh, drv, t_end, tcu_rngs):
    """Run every vehicle to plant time ``t_end``; returns {signal: (n_samples, 3, N)}."""
    N = len(veh["man"])
    plant = Plant(nom, E, veh)
    tcu = TCU(nom, drv)
    nsteps = int(round(t_end / H))
    nctrl = nsteps // SUB + 1
    nz = np.stack([r.standard_normal((3, nctrl)) for r in tcu_rngs], axis=-1)  # (3, nctrl, N)
    rec = {s: np.zeros((nctrl, 3, N)) for s in SIGNALS}
    req = xref = gout = Tfc = None
    for k in range(nsteps):
        S = plant.S
        if k % SUB == 0:
            j = k // SUB
            we_m = S[IWP] + TCU_SPEED_NOISE * nz[0, j]
            wc_m = S[IWC] + TCU_SPEED_NOISE * nz[1, j]
            xm = plant.x_out() + TCU_POS_NOISE * nz[2, j]
            req, xref, gout, Tfc = tcu.step(k * H, we_m, wc_m, plant.ecu_torque(), xm,
                                           plant.gear_logged())
            req, xref, gout, Tfc = req.copy(), xref.copy(), gout.copy(), Tfc.copy()
        slot = (k + 1) % SUB
        if slot <= 2:
            j = (k + 1) // SUB
            if j < nctrl:
                r = rec
                r["we"][j, slot] = S[IWP]
                r["wc"][j, slot] = S[IWC]
                r["x"][j, slot] = plant.x_out()
                r["Test"][j, slot] = plant.ecu_torque()
                r["gear"][j, slot] = plant.gear_logged()
                r["thcm"][j, slot] = S[ICM]
                r["thcs"][j, slot] = S[ICS]
                r["xref"][j, slot] = xref
                r["Tfc_ref"][j, slot] = Tfc
                r["locked"][j, slot] = plant.locked
        plant.step(k, req, xref, gout)
    return rec
