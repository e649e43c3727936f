"""The paper's switched constrained MPC (§VII-VIII, Tables I-III) as a baseline agent.

Three linear MPCs switch by gear and phase, exactly one active per step:

| controller | when                                              | model                    |
|------------|---------------------------------------------------|--------------------------|
| MPC1       | 1st gear, slipping (launch)                       | slipping, r_1            |
| MPC2       | engaged: |omega_e - omega_c| < 1 rad/s in gear    | engaged (eq. 8), r of gear|
| MPC3       | from the upshift request to lock-up in 2nd        | slipping, r_2            |

Each is the MathWorks-MPC-Toolbox problem the paper's symbols name (physics_params.md §2.6,
§3): prediction horizon P = 10, control horizon m (move blocking), weights W_u, W_du, W_y
inside the squares, one slack epsilon for all soft output bounds weighted by rho_eps, hard
input bounds (11)-(13), soft output bounds (14)-(15), the wheel load T_w as a measured
disturbance held over the horizon. The model is the ZOH discretisation at Ts = 0.01 s of the
plant's own driveline (``clutch_gym.physics.driveline.discrete_model``), condensed to a QP in
the input moves and solved by OSQP: one workspace per controller, built once; per step only
q, l and u change, warm-started.

**The W_u offset.** W_u = 0.1 on the absolute inputs with the toolbox's default input target
(zero) trades tracking error against torque magnitude: with references that meet exactly,
the slip settles ~8 rad/s short of the 1 rad/s lock criterion and the launch never engages
(physics_params.md §3). We keep the paper's cost as the toolbox states it (W_u on u, target
0) and let the references aim past the meeting point by ``overshoot`` (15 rad/s, the clutch
reference above the engine's at the end of the launch; the engine's below the clutch's at the
end of the upshift): the set-points come from the same ``scenarios.setpoints`` the env shows,
with that single parameter. Why this one and not a feed-forward input target: it is the only
fix that leaves the paper's tuning and cost untouched, and it keeps the mechanism the paper
reports at (350, 250) C - with the clutch weaker than the TCU believes, the W_u trade-off
leaves a slip offset the controller never closes.

**Clutch torque output.** MPC1/MPC3 output T_fc, which the env's TCU inverts with mu_0 and the
cold cushion curve (``action_mode="torque"``), so the controller sees the paper's temperature
mismatch. MPC2's model has no T_fc (it drops out of eq. 8; its Hessian would be singular), so
it holds the clutch request at its maximum and optimises T_e alone. ``thermal_tcu=True`` is the
temperature-aware variant beyond the paper: the controller inverts the temperature-dependent
torque map at the measured temperatures and commands x_to_ref (``action_mode="position"``).

**Bumpless transfer.** All three share the previous applied input u_{k-1}, so the first move
of a newly active controller is a rate-bounded step from what the plant already receives.

**Switching.** By gear and by |omega_e - omega_c| < 1 rad/s as the paper says, with the
engaged phase latched until the next shift request (the paper's sequence MPC1 -> MPC2 ->
MPC3 -> MPC2). Without the latch, MPC2 (Table II: no input weights) takes over while the
clutch is still closing, its first torque moves exceed what the partly closed clutch holds,
the clutch slips again and the controllers chatter at every lock-up.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from clutch_gym import layout as L
from clutch_gym.envs.core import CLOSING, ENGAGED, LAUNCH, OBS_NAMES, OPENING, SYNC
from clutch_gym.params import ClutchParams, load_params, pack
from clutch_gym.physics.driveline import discrete_model, road_load_torque
from clutch_gym.scenarios import ramp_origin, setpoints
from clutch_gym.tcu import position_for_torque_thermal

_I = {name: k for k, name in enumerate(OBS_NAMES)}


@dataclass(frozen=True)
class MPCTuning:
    """One controller of Tables I-III (weights per input (T_e, T_fc) and output (w_e, w_c))."""

    input_weight: tuple[float, float]
    input_rate_weight: tuple[float, float]
    output_weight: tuple[float, float]
    prediction_horizon: int = 10
    control_horizon: int = 2
    slack_weight: float = 0.8


#: Table I (MPC1, 1st slipping), Table II (MPC2, engaged), Table III (MPC3, 2nd slipping).
PAPER_TUNING = {
    "MPC1": MPCTuning((0.1, 0.1), (0.1, 0.1), (1.0, 1.0), 10, 2, 0.8),
    "MPC2": MPCTuning((0.0, 0.0), (0.0, 0.0), (1.0, 1.0), 10, 5, 0.8),
    "MPC3": MPCTuning((0.1, 0.1), (0.1, 0.1), (0.1, 1.0), 10, 2, 0.8),
}


class CondensedMPC:
    """One linear MPC as a condensed OSQP problem in z = [dU (m * n_u); epsilon].

    ``a, b, e`` are the discrete model x+ = a x + b u + e w (b columns: the manipulated
    inputs). Bounds: ``u_min/u_max`` (n_u,), ``du_min/du_max`` (n_u,) per step (inf for none),
    ``y_min/y_max`` (2,) soft with one slack.
    """

    def __init__(self, a, b, e, tuning: MPCTuning, u_min, u_max, du_min, du_max, y_min, y_max,
                 eps: float = 1e-5, name: str = "MPC"):
        self.name = name
        self.tuning = tuning
        n_x, n_u = b.shape
        p, m = tuning.prediction_horizon, tuning.control_horizon
        self.n_u, self.p, self.m = n_u, p, m
        # prediction Y = phi x0 + gamma U + gamma_w w (outputs = states, steps 1..P)
        powers = [np.linalg.matrix_power(a, i) for i in range(p + 1)]
        phi = np.vstack([powers[i] for i in range(1, p + 1)])
        gamma = np.zeros((p * n_x, p * n_u))
        gamma_w = np.zeros((p * n_x, e.shape[1]))
        for i in range(1, p + 1):
            for j in range(i):
                gamma[(i - 1) * n_x:i * n_x, j * n_u:(j + 1) * n_u] = powers[i - 1 - j] @ b
            gamma_w[(i - 1) * n_x:i * n_x] = sum(powers[k] for k in range(i)) @ e
        # blocking: u(k+j) = u_prev + sum_{l <= min(j, m-1)} du_l
        s = np.zeros((p * n_u, m * n_u))
        for j in range(p):
            for l in range(min(j, m - 1) + 1):
                s[j * n_u:(j + 1) * n_u, l * n_u:(l + 1) * n_u] = np.eye(n_u)
        self.phi, self.gamma, self.gamma_w, self.s = phi, gamma, gamma_w, s
        self.g = gamma @ s
        self.ones_u = np.tile(np.eye(n_u), (p, 1))  # U = ones_u u_prev + S dU
        wy = np.asarray(tuning.output_weight)
        wu = np.asarray(tuning.input_weight)[:n_u]
        wdu = np.asarray(tuning.input_rate_weight)[:n_u]
        self.q_y = np.diag(np.tile(wy**2, p))
        self.q_u = np.diag(np.tile(wu**2, p))
        q_du = np.diag(np.tile(wdu**2, m))
        hess = self.g.T @ self.q_y @ self.g + s.T @ self.q_u @ s + q_du
        n_z = m * n_u + 1
        self.n_z = n_z
        h = np.zeros((n_z, n_z))
        h[:-1, :-1] = hess
        h[-1, -1] = tuning.slack_weight
        h = 2.0 * h
        # keep the QP strictly convex where a weight is zero (MPC2 moves without W_du): a
        # 1e-9 ridge changes the optimum by far less than the solver tolerance
        h += 1e-9 * np.eye(n_z)
        self._gq_y = self.g.T @ self.q_y
        self._sq_u = s.T @ self.q_u
        # constraint rows: du bounds (m*n_u), u bounds (m*n_u), outputs upper (P*2), lower (P*2),
        # slack >= 0
        rows = []
        eye_du = np.hstack([np.eye(m * n_u), np.zeros((m * n_u, 1))])
        rows.append(eye_du)
        s_m = s[:m * n_u]
        rows.append(np.hstack([s_m, np.zeros((m * n_u, 1))]))
        ones_y = np.ones((p * n_x, 1))
        rows.append(np.hstack([self.g, -ones_y]))
        rows.append(np.hstack([self.g, ones_y]))
        slack_row = np.zeros((1, n_z))
        slack_row[0, -1] = 1.0
        rows.append(slack_row)
        a_con = np.vstack(rows)
        self._du_lo = np.tile(du_min, m)
        self._du_hi = np.tile(du_max, m)
        self._u_lo = np.tile(u_min, m)
        self._u_hi = np.tile(u_max, m)
        self._y_lo = np.tile(y_min, p)
        self._y_hi = np.tile(y_max, p)
        self._n_du = m * n_u
        self._l = np.zeros(a_con.shape[0])
        self._u = np.zeros(a_con.shape[0])
        self._q = np.zeros(n_z)
        self.a_con = a_con
        self.hessian = h
        self.eps = eps
        self.reset()

    def reset(self) -> None:
        """A fresh OSQP workspace: no warm start or adapted step size from an earlier episode
        (the same seed then repeats an episode exactly)."""
        self.solver = osqp.OSQP()
        # set up with fixed vectors: OSQP's scaling also looks at q, and the step buffers
        # hold the previous episode's last problem
        n_con = self.a_con.shape[0]
        self.solver.setup(sp.csc_matrix(np.triu(self.hessian)), np.zeros(self.n_z),
                          sp.csc_matrix(self.a_con), np.full(n_con, -np.inf),
                          np.full(n_con, np.inf), eps_abs=self.eps,
                          eps_rel=self.eps, warm_starting=True, polishing=False, verbose=False,
                          max_iter=20000)
        self.last_iterations = 0
        self.last_status = ""
        self.last_solution = None

    def qp_vectors(self, x0, u_prev, reference, w, input_offset=None, u_max=None):
        """(q, l, u) of the QP for state x0, previous input u_prev, references (P, 2), load w.

        ``input_offset`` (n_u,), N m: an input disturbance d held over the horizon, the plant
        receiving u + d (offset-free MPC). It enters the prediction and the W_u term (so W_u
        weighs the torques the plant actually gets); the bounds stay on the request u.
        ``u_max`` (n_u,): this step's input upper bound instead of the one built in (an
        adapted clutch capacity). Both None: the paper's problem, computed exactly as before.
        """
        n_du = self._n_du
        u_free = self.ones_u @ u_prev
        if input_offset is None:
            u_model = u_free
        else:
            u_model = u_free + self.ones_u @ np.asarray(input_offset, dtype=float)
        f = self.phi @ x0 + self.gamma @ u_model + self.gamma_w @ np.atleast_1d(w)
        r = np.asarray(reference).reshape(-1)
        q = self._q
        q[:-1] = 2.0 * (self._gq_y @ (f - r) + self._sq_u @ u_model)
        q[-1] = 0.0
        lo, hi = self._l, self._u
        lo[:n_du] = self._du_lo
        hi[:n_du] = self._du_hi
        u_rep = np.tile(u_prev, self.m)
        lo[n_du:2 * n_du] = self._u_lo - u_rep
        u_hi = self._u_hi if u_max is None else np.tile(u_max, self.m)
        hi[n_du:2 * n_du] = u_hi - u_rep
        ny = f.size
        k = 2 * n_du
        lo[k:k + ny] = -np.inf
        hi[k:k + ny] = self._y_hi - f
        lo[k + ny:k + 2 * ny] = self._y_lo - f
        hi[k + ny:k + 2 * ny] = np.inf
        lo[-1] = 0.0
        hi[-1] = np.inf
        return q, lo, hi

    def solve(self, x0, u_prev, reference, w, input_offset=None, u_max=None) -> np.ndarray:
        """First input of the optimal plan, u_prev + du_0 (n_u,); arguments as
        :meth:`qp_vectors`."""
        q, lo, hi = self.qp_vectors(x0, u_prev, reference, w, input_offset, u_max)
        self.solver.update(q=q, l=lo, u=hi)
        result = self.solver.solve(raise_error=False)  # status is checked below
        self.last_iterations = result.info.iter
        self.last_status = result.info.status
        if result.x is None or not np.all(np.isfinite(result.x)):
            raise RuntimeError(f"{self.name}: OSQP returned no solution ({result.info.status})")
        self.last_solution = result.x
        return u_prev + result.x[:self.n_u]


#: how far the slipping controllers' references aim past the speeds' meeting point [rad/s]
#: (module docstring: the W_u offset)
REFERENCE_OVERSHOOT_RAD_S = 15.0


class SwitchedMPC:
    """The paper's three switched MPCs as a controller (``reset(seed)``, ``act(obs, info)``).

    ``overshoot``: rad/s the slipping controllers' references aim past the speeds' meeting
    point (see the module docstring). ``thermal_tcu``: invert the temperature-dependent torque
    map instead of the env's TCU (requires ``observe_temperature=True`` in the env and
    ``action_mode="position"``, which :attr:`action_mode` reports).
    """

    def __init__(self, params: ClutchParams | str | None = None, thermal_tcu: bool = False,
                 overshoot: float = REFERENCE_OVERSHOOT_RAD_S, tuning: dict | None = None,
                 eps: float = 1e-5):
        self.params = load_params(params)
        self.pv = pack(self.params)
        self.thermal_tcu = bool(thermal_tcu)
        self.name = "mpc_thermal" if self.thermal_tcu else "mpc_paper"
        self.action_mode = "position" if self.thermal_tcu else "torque"
        self.observe_temperature = self.thermal_tcu
        self.overshoot = float(overshoot)
        tuning = {**PAPER_TUNING, **(tuning or {})}
        e, d = self.params.engine, self.params.geometry
        dt = self.params.scenario.control_period_s
        self.dt = dt
        rate = e.torque_rate_Nm_s * dt
        self.rate = rate
        y_min = np.array([e.stall_speed_rad_s, 0.0])
        y_max = np.array([e.max_speed_rad_s, np.inf])
        self.u_min = np.array([e.torque_min_Nm, 0.0])
        self.u_max = np.array([e.torque_max_Nm, d.max_torque_Nm])
        pv = self.pv

        def slipping(gear, name):
            a, b, _ = discrete_model(pv, gear, engaged=False, dt=dt)
            return CondensedMPC(a, b[:, :2], b[:, 2:], tuning[name], self.u_min, self.u_max,
                                np.array([-rate, -np.inf]), np.array([rate, np.inf]),
                                y_min, y_max, eps, name)

        self.mpc1 = slipping(1, "MPC1")
        self.mpc3 = slipping(2, "MPC3")
        # MPC2: engaged model of the gear in use, T_e only (T_fc has no effect in eq. 8)
        self.mpc2 = {}
        for gear in (1, 2):
            a, b, _ = discrete_model(pv, gear, engaged=True, dt=dt)
            self.mpc2[gear] = CondensedMPC(a, b[:, :1], b[:, 2:], tuning["MPC2"],
                                           self.u_min[:1], self.u_max[:1], np.array([-rate]),
                                           np.array([rate]), y_min, y_max, eps, "MPC2")
        self.reset()

    # ---- protocol ---------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        for mpc in (self.mpc1, self.mpc3, *self.mpc2.values()):
            mpc.reset()
        self.compute_times: list[float] = []
        self.active_history: list[str] = []
        #: OSQP statuses other than "solved" this episode (the solution is still applied)
        self.inexact_solves: dict[str, int] = {}
        self._u_prev: np.ndarray | None = None
        self._origin: float | None = None
        self._request: tuple[float, float, float] | None = None
        self._engaged_gear = 0  # gear MPC2 holds; latched until the next shift request
        #: (omega_e, omega_c) references the active controller tracked at each step's next
        #: sample (overshoot included while slipping): what the paper's figures draw dashed
        self.tracked_references: list[tuple[float, float]] = []

    def act(self, observation: np.ndarray, info: dict) -> np.ndarray:
        start = time.perf_counter()
        pv, o = self.pv, observation
        t = float(info["time_s"])
        phase = int(round(o[_I["phase"]]))
        gear = int(round(o[_I["gear"]]))
        we, wc, omega_w = self._speeds(o, phase, gear)
        if self._u_prev is None:  # first step: start from what the plant receives
            a_prev = np.array([o[_I["prev_action_engine"]], o[_I["prev_action_clutch"]]])
            self._u_prev = self.u_min + 0.5 * (a_prev + 1.0) * (self.u_max - self.u_min)
            if self.action_mode == "position":  # prev_action_clutch is a position
                self._u_prev[1] = 0.0 if phase == LAUNCH else self.u_max[1]
            self._origin = 0.0 if phase == LAUNCH else float(ramp_origin("upshift", pv))
        if phase in (OPENING, SYNC, CLOSING) and self._request is None:
            self._request = (t, we, omega_w)
        t_w = float(road_load_torque(omega_w, pv))
        if phase == ENGAGED and gear > 0:
            self._engaged_gear = gear
        elif phase in (OPENING, SYNC) or (phase == CLOSING and self._engaged_gear == 1):
            self._engaged_gear = 0  # the shift request ends the engaged phase
        if self._engaged_gear:
            name = "MPC2"
            gear = self._engaged_gear
            mpc = self.mpc2[gear]
            ref = self._references(t, 0.0, mpc.p)
            u_e = self._solve(mpc, np.array([we, we]), self._u_prev[:1], ref, t_w)
            u = np.array([u_e[0], self.u_max[1]])
        else:
            name = "MPC1" if phase == LAUNCH else "MPC3"
            mpc = self.mpc1 if phase == LAUNCH else self.mpc3
            ref = self._references(t, self.overshoot, mpc.p)
            u = self._solve(mpc, np.array([we, wc]), self._u_prev, ref, t_w)
        self.tracked_references.append((float(ref[0, 0]), float(ref[0, 1])))
        if mpc.last_status != "solved":
            self.inexact_solves[mpc.last_status] = self.inexact_solves.get(mpc.last_status, 0) + 1
        # OSQP meets the hard bounds only to its (relative) tolerance: project onto them
        rate = self.rate
        u[0] = min(max(u[0], self._u_prev[0] - rate), self._u_prev[0] + rate)
        u = np.clip(u, self.u_min, self.u_max)
        self._u_prev = u
        self.active_history.append(name)
        self._applied(u, name, gear, t_w)
        action = np.empty(2, dtype=np.float32)
        action[0] = 2.0 * (u[0] - self.u_min[0]) / (self.u_max[0] - self.u_min[0]) - 1.0
        action[1] = self._clutch_action(u[1], o, we, wc)
        np.clip(action, -1.0, 1.0, out=action)
        self.compute_times.append(time.perf_counter() - start)
        return action

    # ---- hooks (the paper's behaviour; baselines.mpc_offset_free overrides them) ----
    def _speeds(self, o: np.ndarray, phase: int, gear: int) -> tuple[float, float, float]:
        """(omega_e, omega_c, omega_w) [rad/s] the controller uses: the measured ones."""
        return (float(o[_I["omega_e_rad_s"]]), float(o[_I["omega_c_rad_s"]]),
                float(o[_I["vehicle_speed_m_s"]]) / self.params.vehicle.wheel_radius_m)

    def _solve(self, mpc: CondensedMPC, x0: np.ndarray, u_prev: np.ndarray,
               reference: np.ndarray, t_w: float) -> np.ndarray:
        """The active controller's input for state x0 (2,), load t_w [N m]."""
        return mpc.solve(x0, u_prev, reference, t_w)

    def _applied(self, u: np.ndarray, name: str, gear: int, t_w: float) -> None:
        """Told the input u (T_e, T_fc) [N m] sent this step and the model it came from."""

    def _clutch_action(self, t_fc: float, o: np.ndarray, we: float, wc: float) -> float:
        """Action element 1 for the clutch torque t_fc [N m]: the request itself (the env's
        TCU inverts it) or, with ``thermal_tcu``, x_to_ref from the temperature-aware map."""
        pv = self.pv
        if self.thermal_tcu:
            x_ref = position_for_torque_thermal(
                t_fc, float(o[_I["theta_cm_C"]]), float(o[_I["theta_cs_C"]]), abs(we - wc), pv)
            lo, hi = pv[L.ACTUATOR_STROKE_MIN_MM], pv[L.ACTUATOR_STROKE_MAX_MM]
            return 2.0 * (x_ref - lo) / (hi - lo) - 1.0
        return 2.0 * t_fc / self.u_max[1] - 1.0

    # ---- references over the horizon ---------------------------------------------------
    def _references(self, t: float, overshoot: float, p: int) -> np.ndarray:
        """(p, 2) set-points at t + dt ... t + p dt from ``scenarios.setpoints``."""
        req_t, req_we, req_ww = self._request if self._request else (np.inf, 0.0, 0.0)
        ref = np.empty((p, 2))
        for i in range(p):
            ref[i] = setpoints(t + (i + 1) * self.dt, self._origin, req_t, req_we, req_ww,
                               overshoot, self.pv)
        return ref

    @staticmethod
    def controller_for_phase(phase: int) -> str:
        """Which controller the paper's switching rule selects in an env phase."""
        return {LAUNCH: "MPC1", ENGAGED: "MPC2"}.get(phase, "MPC3")


__all__ = ["CondensedMPC", "MPCTuning", "PAPER_TUNING", "SwitchedMPC"]
