"""Driver + TCU, a sampled-data controller at 10 ms (vectorised over vehicles).

Launch: the driver's pedal sets the engine torque; the TCU holds the engine at a launch speed
with the clutch (slip-speed PI with torque feed-forward, inverted through the TCU's nominal
mu_0 / cold cushion model), then shapes the slip to zero along s1 (1 - tau)^2 and closes.
Upshift: torque cut, clutch open, gear out, synchroniser (plant), gear in, re-close with the
same slip controller while the torque is restored.
"""
from __future__ import annotations

import numpy as np

DT = 0.01
KP, KI = 1.6, 6.0          # slip-speed PI, N m per rad/s and N m per rad
LOCK_SLIP, LOCK_COUNT = 2.5, 4

# phases
L_WAIT, L_HOLD, L_CLOSE, L_LOCKED = 0, 1, 2, 3
U_CRUISE, U_CUT, U_OPEN, U_CLOSE, U_LOCKED = 10, 11, 12, 13, 14


def smooth(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def dsmooth(u):
    inside = (u > 0.0) & (u < 1.0)
    return np.where(inside, 6.0 * u * (1.0 - u), 0.0)


class TCU:
    def __init__(self, nom, drv):
        """``drv``: dict of per-vehicle driver arrays (plant time, s)."""
        self.nom, self.d = nom, drv
        N = len(drv["man"])
        self.upshift = drv["man"] == 1
        self.phase = np.where(self.upshift, U_CRUISE, L_WAIT)
        self.I = np.zeros(N)
        self.Iidle = np.full(N, 0.5)
        self.t0 = np.zeros(N)
        self.s1 = np.zeros(N)
        self.cnt = np.zeros(N, int)
        self.xlock = np.zeros(N)
        self.xdes_prev = np.zeros(N)
        self.gear_out = np.zeros(N, bool)
        self.wc_f = None
        self.dwc = np.zeros(N)
        self.req = np.where(self.upshift, drv["T_p1"], 0.5)
        self.xref = np.where(self.upshift, nom.x_max, 0.0)
        self.Tfc_ref = np.where(self.upshift, nom.tcu_torque(nom.x_max), 0.0)

    def _position(self, T):
        """TCU inversion with a soft approach to 0.5 mm below the kiss point at T -> 0."""
        T = np.maximum(T, 0.0)
        return np.minimum(self.nom.tcu_position(T) - 0.5 * np.exp(-T / 5.0), self.nom.x_max)

    def step(self, t, we, wc, Test, xm, gear):
        nom, d, ph = self.nom, self.d, self.phase
        # clutch-speed derivative estimate (filtered difference, 50 ms)
        if self.wc_f is None:
            self.wc_f = wc.copy()
        wc_prev = self.wc_f.copy()
        self.wc_f += (wc - self.wc_f) * (DT / 0.05)
        self.dwc = (self.wc_f - wc_prev) / DT
        slip = we - wc

        # idle governor (anti-stall), acts below idle only
        e_idle = nom.w_idle - we
        self.Iidle = np.clip(self.Iidle + 8.0 * e_idle * DT, 0.0, 20.0)
        T_idle = np.clip(1.5 * e_idle + self.Iidle, 0.0, 40.0)

        req = np.zeros_like(we)
        xref = self.xref.copy()
        Tfc = np.zeros_like(we)
        ctrl = np.zeros_like(we, dtype=bool)       # vehicles under slip control
        wref = np.zeros_like(we)
        dwref = np.zeros_like(we)

        # ---------------- launch ----------------
        m = ph == L_WAIT
        go = m & (t >= d["t_go"])
        ph[go] = L_HOLD
        m = ph == L_WAIT
        xref[m] = np.where(t >= d["t_go"][m] - 0.3, nom.tcu_position(0.0) - 0.6, 0.0)
        req[m] = 0.0

        m = ph == L_HOLD
        if m.any():
            u = (t - d["t_go"][m]) / 0.5
            req[m] = d["T_L"][m] * smooth(u)
            v = (t - d["t_go"][m]) / 0.4
            wref[m] = nom.w_idle + (d["wL"][m] - nom.w_idle) * smooth(v)
            dwref[m] = (d["wL"][m] - nom.w_idle) * dsmooth(v) / 0.4
            ctrl |= m
            trig = m & (slip < d["s_close"]) & (t > d["t_go"] + 0.4)
            ph[trig] = L_CLOSE
            self.t0[trig] = t
            self.s1[trig] = np.maximum(slip[trig], 5.0)

        for close_phase, lock_phase, Tc, Treq in ((L_CLOSE, L_LOCKED, d["Tc"], None),
                                                  (U_CLOSE, U_LOCKED, d["Tc2"], "up")):
            m = ph == close_phase
            if not m.any():
                continue
            tau = (t - self.t0[m]) / Tc[m]
            tc = np.clip(tau, 0.0, 1.0)
            # shaped slip, aiming 3 rad/s below zero at the end so the slip surely crosses
            sref = self.s1[m] * (1.0 - tc) ** 2 - 3.0 * tc ** 2
            dsref = np.where(tau < 1.0, (-2.0 * self.s1[m] * (1.0 - tc) - 6.0 * tc) / Tc[m], 0.0)
            wref[m] = wc[m] + sref
            dwref[m] = self.dwc[m] + dsref
            ctrl |= m
            if Treq is None:
                req[m] = d["T_L"][m]
            else:
                req[m] = d["T_p2"][m] * smooth((t - self.t0[m]) / 0.35)
            small = m & (np.abs(slip) < LOCK_SLIP)
            self.cnt = np.where(m, np.where(small, self.cnt + 1, 0), self.cnt)
            lock = m & ((self.cnt >= LOCK_COUNT) | (t - self.t0 > 1.6 * Tc))
            ph[lock] = lock_phase
            self.t0[lock] = t
            self.xlock[lock] = self.xref[lock]

        m = ph == L_LOCKED
        if m.any():
            xref[m] = np.minimum(nom.x_max, self.xlock[m] + 10.0 * (t - self.t0[m]))
            req[m] = d["T_L"][m] + (d["T_after"][m] - d["T_L"][m]) * smooth((t - self.t0[m]) / 0.6)
            Tfc[m] = nom.tcu_torque(xref[m])

        # ---------------- upshift ----------------
        m = ph == U_CRUISE
        cut = m & (t >= d["t_req"])
        ph[cut] = U_CUT
        m = ph == U_CRUISE
        req[m] = d["T_p1"][m]
        xref[m] = nom.x_max
        Tfc[m] = nom.tcu_torque(nom.x_max)

        m = ph == U_CUT
        if m.any():
            u = (t - d["t_req"][m]) / 0.12
            req[m] = d["T_p1"][m] * (1.0 - np.clip(u, 0.0, 1.0))
            Tfc[m] = 1.25 * np.maximum(Test[m], 0.0) + 15.0
            xref[m] = self._position(Tfc[m])
            done = m & (t >= d["t_req"] + 0.12)
            ph[done] = U_OPEN
        m = ph == U_OPEN
        if m.any():
            req[m] = nom.Tmin                     # fuel cut: the engine gives its drag
            xref[m] = 1.5
            Tfc[m] = 0.0
            self.gear_out |= m & (xm < nom.tcu_position(0.0) - 0.4)
            ingear2 = m & (gear == 2)
            ph[ingear2] = U_CLOSE
            self.t0[ingear2] = t
            self.s1[ingear2] = np.maximum(slip[ingear2], 5.0)
            self.I[ingear2] = 0.0
            self.cnt[ingear2] = 0
            req[ingear2] = 0.0
        m = ph == U_LOCKED
        if m.any():
            xref[m] = np.minimum(nom.x_max, self.xlock[m] + 10.0 * (t - self.t0[m]))
            req[m] = d["T_p2"][m]
            Tfc[m] = nom.tcu_torque(xref[m])

        # ---------------- slip-speed PI (launch hold/close, upshift close) -----------
        if ctrl.any():
            e = we[ctrl] - wref[ctrl]
            ff = Test[ctrl] - nom.Je * dwref[ctrl]
            T = ff + KP * e + self.I[ctrl]
            lo, hi = 0.0, nom.Tfc_max
            sat = ((T <= lo) & (e < 0)) | ((T >= hi) & (e > 0))
            self.I[ctrl] = np.where(sat, self.I[ctrl], self.I[ctrl] + KI * e * DT)
            T = np.clip(T, lo, hi)
            Tfc[ctrl] = T
            xdes = self._position(T)
            # lead compensation of the actuator's nominal lag (70 % of tau)
            lead = np.where(self.xdes_prev[ctrl] > 0.0,
                            0.7 * nom.tau_act * (xdes - self.xdes_prev[ctrl]) / DT, 0.0)
            self.xdes_prev[ctrl] = xdes
            xref[ctrl] = xdes + np.clip(lead, -2.0, 2.0)
        self.xdes_prev[~ctrl] = 0.0

        # engine request: driver + anti-stall governor, speed limiter
        req = req + T_idle
        req = np.where(we > 520.0, np.minimum(req, 20.0), req)
        self.req, self.xref, self.Tfc_ref = req, np.clip(xref, nom.x_min, nom.x_max), Tfc
        return self.req, self.xref, self.gear_out, self.Tfc_ref
