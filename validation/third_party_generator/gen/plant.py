"""The vehicle: a 4-body chain integrated by fixed-step RK4 at 0.5 ms, vectorised over vehicles.

Bodies: P engine (+ flywheel primary), S flywheel secondary (merged with P unless a dual-mass
flywheel is concealed), C clutch disc + primary shaft, W wheel side (J_a2 + wheels + m R_w^2,
referred to the wheels).  Links: P-S (rigid or DMF spring), S-C (clutch: stuck = merged, or
slipping friction torque with the slip sign frozen over a step), C-W (gear ratio r: rigid =
merged, compliant shaft at the wheels, or neutral with the synchroniser cone torque).

Each step: the stick test on the stuck clutches (the link torque of the merged solution against
the static capacity), one RK4 step with the modes frozen, then the events: lock-up where the
slip changed sign (momentum-conserving merge), actuator play, gear-box state machine
(release -> selector travel -> synchronise -> engage -> gear 2, merge conserving momentum).
Temperatures: facing heat balance (half the slip power, lumped cooling) and paper eq. (3).
"""
from __future__ import annotations

import numpy as np

H = 0.0005            # integration step, s
SUB = 20              # steps per 10 ms control / logging period
BUF = 512             # ring buffer for transport delays (256 ms)
TAU_ENGINE = 0.05     # engine torque build-up (manifold), s
TAU_SLIDE = 0.02      # sliding-acceleration filter, s

G1, G1_REL, N_SEL, N_SYNC, N_ENG, G2 = 1, 11, 20, 21, 22, 2
IWP, IWS, IWC, IWW, IPD, IPS, IY, ITM, ICM, ICS, IAF, IPSI = range(12)


class _Ctx:
    pass


class Plant:
    def __init__(self, nom, E, veh):
        """``veh``: per-vehicle arrays man, mass, grade, thcm0, tha, gain, w0, T0."""
        self.nom, self.E, self.v = nom, E, veh
        N = len(veh["man"])
        self.N = N
        share = np.where(E["dmf_on"], E["dmf_share"], 0.0)
        self.JP = nom.Je * E["je_scale"] * (1.0 - share)
        self.JS = nom.Je * E["je_scale"] * share
        self.JC = np.full(N, nom.Jca)
        self.mass = veh["mass"] + E["payload"]
        self.JW = nom.Ja2 + nom.Jwheels + self.mass * nom.Rw ** 2
        self.m0 = ~E["dmf_on"]
        self.d_eng = np.rint(E["eng_delay"] / H).astype(int)
        self.d_act = np.rint(E["act_delay"] / H).astype(int)
        self.bufT = np.zeros((BUF, N))
        self.bufX = np.zeros((BUF, N))
        self.idx = np.arange(N)
        self._init_state()

    # ------------------------------------------------------------------ helpers
    def spring(self, phi):
        E = self.E
        half = 0.5 * E["lash"]
        g = np.sign(phi) * np.maximum(np.abs(phi) - half, 0.0)
        ag = np.abs(g)
        t = np.where(ag < E["shaft_phi1"], E["shaft_k1"] * ag,
                     E["shaft_k1"] * E["shaft_phi1"] + E["shaft_k2"] * (ag - E["shaft_phi1"]))
        return np.sign(g) * t, np.abs(phi) > half

    def spring_inv(self, T):
        E = self.E
        t1 = E["shaft_k1"] * E["shaft_phi1"]
        aT = np.abs(T)
        g = np.where(aT < t1, aT / E["shaft_k1"], E["shaft_phi1"] + (aT - t1) / E["shaft_k2"])
        return np.sign(T) * (g + 0.5 * E["lash"])

    def engine_out(self, Tm, w):
        return np.clip(Tm, self.nom.motoring(w), self.nom.full_load(w))

    def engine_true(self, Tout_now, T_delayed, w):
        T = np.where(self.d_eng > 0, T_delayed, Tout_now)
        return T - self.E["eng_loss"] * (0.3 + 0.7 * (w / 300.0) ** 2)

    # ------------------------------------------------------------------ initial state
    def _init_state(self):
        nom, E, v, N = self.nom, self.E, self.v, self.N
        up = v["man"] == 1
        S = np.zeros((12, N))
        w0 = np.where(up, v["w0"], nom.w_idle)
        S[IWP] = S[IWS] = w0
        S[IWC] = np.where(up, v["w0"], 0.0)
        S[IWW] = S[IWC] / nom.r[0]
        S[IY] = np.where(up, nom.x_max, 0.0)
        S[ITM] = np.where(up, v["T0"], 0.5)
        S[ICM] = v["thcm0"]
        S[ICS] = nom.cushion_steady(v["thcm0"], v["tha"])
        self.locked = up.copy()
        self.sgn = np.ones(N)
        self.gs = np.full(N, G1)
        self.gtimer = np.zeros(N)
        self.xoff = np.zeros(N)
        # quasi-static twists for a run that starts in gear at speed (all rigidly merged)
        r = nom.r[0]
        Tact = self.engine_true(self.engine_out(S[ITM], w0), S[ITM], w0)
        Tw = nom.road_load(S[IWW], self.mass, v["grade"], E)
        a = ((Tact - (nom.be + nom.bg) * w0 - Tw / r)
             / (self.JP + self.JS + self.JC + self.JW / r ** 2))
        a = np.where(up, a, 0.0)
        Ts = np.where(up, self.JW * a / r + Tw, 0.0)
        S[IPS] = np.where(E["shaft_on"] & up, self.spring_inv(Ts), 0.0)
        Td = Tact - nom.be * w0 - self.JP * a
        S[IPD] = np.where(E["dmf_on"] & up, Td / E["dmf_k"], 0.0)
        self.S = S
        self.bufT[:] = self.engine_out(S[ITM], w0)
        self.bufX[:] = S[IY]

    # ------------------------------------------------------------------ right-hand side
    def rhs(self, S, c, want_static=False):
        nom, E, v = self.nom, self.E, self.v
        wP, wS, wC, wW, phid, phis, y, Tm, thcm, thcs, af, psi = S
        x = np.clip(y - self.xoff, nom.x_min, nom.x_max)
        Tout = self.engine_out(Tm, wP)
        Tact = self.engine_true(Tout, c.T_delayed, wP)
        # dual-mass flywheel
        Td = np.where(E["dmf_on"], E["dmf_k"] * phid + E["dmf_c"] * (wP - wS), 0.0)
        FP = Tact - nom.be * wP - Td
        FS = Td
        # clutch
        slip = wS - wC
        unl = ~self.locked
        jud = 1.0 + E["judder_a"] * np.sin(E["judder_order"] * psi)
        cap = nom.capacity(x, thcs, c.fade, slip, E, af) * jud
        drag = E["drag_T"] * np.tanh(slip / E["drag_w"])
        Tcl = np.where(unl, c.sgn * cap + drag, 0.0)
        FS = FS - Tcl
        FC = Tcl - nom.bg * wC
        # gear link
        r, r2 = c.r, nom.r[1]
        rel = wC / r - wW
        comp = E["shaft_on"] & c.ingear
        Tspr, contact = self.spring(phis)
        Ts = np.where(comp, Tspr + E["shaft_c"] * rel * contact, 0.0)
        Ty = c.Tsync * np.tanh((wC - r2 * wW) / 0.2)
        FC = FC - Ts / r - Ty
        FW = Ts + r2 * Ty - nom.road_load(wW, self.mass, v["grade"], E)
        # chain solve (ratio 1 on P-S and S-C; 1/r on C-W when merged)
        m0, m1, m2 = self.m0, self.locked, c.ingear & ~E["shaft_on"]
        rho3 = np.where(m2, 1.0 / r, 1.0)
        SN0, SD0 = FP, self.JP
        SN1, SD1 = FS + m0 * SN0, self.JS + m0 * SD0
        SN2, SD2 = FC + m1 * SN1, self.JC + m1 * SD1
        SN3, SD3 = FW * rho3 + m2 * SN2, self.JW * rho3 ** 2 + m2 * SD2
        a3 = SN3 / SD3
        a2 = np.where(m2, a3, SN2 / SD2)
        a1 = np.where(m1, a2, SN1 / SD1)
        a0 = np.where(m0, a1, SN0 / SD0)
        aW = rho3 * a3
        dS = np.empty_like(S)
        dS[IWP], dS[IWS], dS[IWC], dS[IWW] = a0, a1, a2, aW
        dS[IPD] = np.where(E["dmf_on"], wP - wS, 0.0)
        dS[IPS] = np.where(comp, rel, np.where(c.neutral, -phis / 0.02, 0.0))
        dy = (c.xref_d - y) / E["act_tau"]
        dS[IY] = np.clip(dy, -E["act_rate"], E["act_rate"])
        dS[ITM] = (np.clip(c.req, nom.Tmin, nom.Tmax) - Tm) / TAU_ENGINE
        P = np.abs(Tcl * slip)
        dS[ICM] = (nom.share * P - nom.hf * (thcm - v["tha"])) / nom.Cf
        dS[ICS] = (nom.U * thcm + nom.H * v["tha"] - (nom.U + nom.H) * thcs) / nom.Ccs
        dvs = np.where(unl, nom.Rm * c.sgn * (a1 - a2), 0.0)
        dS[IAF] = (dvs - af) / TAU_SLIDE
        dS[IPSI] = np.where(unl, slip, 0.0)
        if not want_static:
            return dS, None
        Tlink = (FS - self.JS * a1) + m0 * (FP - self.JP * a0)
        cap0 = nom.capacity(x, thcs, c.fade, 0.0 * slip, E, 0.0 * af) * jud
        return dS, (Tlink, cap0)

    # ------------------------------------------------------------------ one step
    def step(self, k, req, xref, gear_out):
        nom, E = self.nom, self.E
        S = self.S
        cur = k % BUF
        Tout = self.engine_out(S[ITM], S[IWP])
        self.bufT[cur] = Tout
        self.bufX[cur] = xref
        c = _Ctx()
        c.T_delayed = self.bufT[(cur - self.d_eng) % BUF, self.idx]
        c.xref_d = self.bufX[(cur - self.d_act) % BUF, self.idx]
        c.req = req
        c.fade = nom.fade(S[ICM], E)
        c.ingear = np.isin(self.gs, (G1, G1_REL, G2))
        c.neutral = ~c.ingear
        c.r = np.where(np.isin(self.gs, (G1, G1_REL)), nom.r[0], nom.r[1])
        rise = nom.t_sync_rise + E["sync_rise_extra"]
        c.Tsync = np.where(self.gs == N_SYNC,
                           nom.Tsync * E["sync_scale"] * np.minimum(1.0, self.gtimer / rise), 0.0)
        c.sgn = self.sgn
        # stick test for stuck clutches
        if self.locked.any():
            k1, (Tlink, cap0) = self.rhs(S, c, want_static=True)
            brk = self.locked & (np.abs(Tlink) > cap0)
            if brk.any():
                self.locked = self.locked & ~brk
                self.sgn = np.where(brk, np.sign(Tlink), self.sgn)
                c.sgn = self.sgn
                k1, _ = self.rhs(S, c)
        else:
            k1, _ = self.rhs(S, c)
        k2, _ = self.rhs(S + 0.5 * H * k1, c)
        k3, _ = self.rhs(S + 0.5 * H * k2, c)
        k4, _ = self.rhs(S + H * k3, c)
        Sn = S + (H / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        Sn[ITM] = self.engine_out(Sn[ITM], Sn[IWP])
        Sn[IPSI] = np.mod(Sn[IPSI], 2.0 * np.pi)
        # merged bodies stay merged exactly
        Sn[IWS] = np.where(self.m0, Sn[IWP], Sn[IWS])
        # ---- actuator play (hysteresis) and stroke limits
        xprev = np.clip(S[IY] - self.xoff, nom.x_min, nom.x_max)
        u = Sn[IY]
        half = 0.5 * E["act_play"]
        xn = np.where(u > xprev + half, u - half, np.where(u < xprev - half, u + half, xprev))
        Sn[IY] = np.clip(Sn[IY], nom.x_min - half, nom.x_max + half)
        self.xoff = Sn[IY] - np.clip(xn, nom.x_min, nom.x_max)
        # ---- lock-up where the slip changed sign
        unl = ~self.locked
        newlock = unl & ((Sn[IWS] - Sn[IWC]) * self.sgn <= 0.0)
        if newlock.any():
            m2 = c.ingear & ~E["shaft_on"]
            Jup = self.JS + self.m0 * self.JP
            Lup = self.JS * Sn[IWS] + self.m0 * self.JP * Sn[IWP]
            Jdn = self.JC + m2 * self.JW / c.r ** 2
            Ldn = self.JC * Sn[IWC] + m2 * self.JW * Sn[IWW] / c.r
            wn = (Lup + Ldn) / (Jup + Jdn)
            Sn[IWS] = np.where(newlock, wn, Sn[IWS])
            Sn[IWP] = np.where(newlock & self.m0, wn, Sn[IWP])
            Sn[IWC] = np.where(newlock, wn, Sn[IWC])
            Sn[IWW] = np.where(newlock & m2, wn / c.r, Sn[IWW])
            self.locked = self.locked | newlock
        Sn[IWC] = np.where(self.locked, Sn[IWS], Sn[IWC])
        # ---- gearbox state machine
        gs, tm = self.gs, self.gtimer
        tm += H
        start = (gs == G1) & gear_out
        gs[start], tm[start] = G1_REL, 0.0
        rel = gs == G1_REL
        if rel.any():
            x = np.clip(Sn[IY] - self.xoff, nom.x_min, nom.x_max)
            capx = nom.capacity(x, Sn[ICS], c.fade, Sn[IWS] - Sn[IWC], E)
            held = rel & ((capx > nom.Trelease) | self.locked)
            tm[held] = 0.0
            out = rel & (tm >= 0.04)
            gs[out], tm[out] = N_SEL, 0.0
        m = (gs == N_SEL) & (tm >= nom.t_neutral)
        gs[m], tm[m] = N_SYNC, 0.0
        m = (gs == N_SYNC) & (np.abs(Sn[IWC] - nom.r[1] * Sn[IWW]) < 0.3) & (tm > 0.01)
        gs[m], tm[m] = N_ENG, 0.0
        m = (gs == N_ENG) & (tm >= nom.t_engage)
        if m.any():
            r2 = nom.r[1]
            rig = m & ~E["shaft_on"] & ~self.locked
            wn = (self.JC * Sn[IWC] + self.JW * Sn[IWW] / r2) / (self.JC + self.JW / r2 ** 2)
            Sn[IWC] = np.where(rig, wn, Sn[IWC])
            Sn[IWW] = np.where(rig, wn / r2, Sn[IWW])
            Sn[IPS] = np.where(m, 0.0, Sn[IPS])
            gs[m], tm[m] = G2, 0.0
        # rigid gear: wheel follows the clutch exactly
        rig = np.isin(gs, (G1, G1_REL, G2)) & ~E["shaft_on"]
        rnow = np.where(np.isin(gs, (G1, G1_REL)), nom.r[0], nom.r[1])
        Sn[IWW] = np.where(rig, Sn[IWC] / rnow, Sn[IWW])
        self.S = Sn

    def gear_logged(self):
        return np.where(np.isin(self.gs, (G1, G1_REL)), 1, np.where(self.gs == G2, 2, 0))

    def x_out(self):
        return np.clip(self.S[IY] - self.xoff, self.nom.x_min, self.nom.x_max)

    def ecu_torque(self):
        """The ECU's torque estimate: the engine model's torque / campaign gain bias."""
        return self.engine_out(self.S[ITM], self.S[IWP]) / self.v["gain"]
