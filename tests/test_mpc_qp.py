"""The condensed MPC QPs of ``baselines.mpc.CondensedMPC``, checked against independent maths.

For MPC1 (1st gear slipping), MPC2 (engaged, T_e only, control horizon 5; 1st and 2nd gear)
and MPC3 (2nd gear slipping), built here from the plant's own ZOH model with the bounds
``SwitchedMPC`` uses:

* the condensed prediction phi x0 + gamma (ones_u u_prev + S dU) + gamma_w w equals a
  step-by-step simulation x+ = a x + b u + e w with the blocked inputs; the QP cost
  0.5 z'Hz + q'z equals the MPC cost of that simulation up to a z-independent constant; the
  constraint rows A z against (l, u) are the input, rate and soft output bounds of the
  simulated trajectory;
* OSQP's solution (``last_solution``) is feasible to OSQP's own termination tolerance, its
  duals satisfy stationarity and complementary slackness, and it matches the exact optimum
  of the same QP from an independent primal active-set solver (below), for random instances
  and for instances with the torque bound, the rate bound or the soft stall bound active.

No cvxpy: numpy / scipy / osqp only.
"""

from __future__ import annotations

import numpy as np
import pytest

from clutch_gym.baselines.mpc import PAPER_TUNING, CondensedMPC, SwitchedMPC
from clutch_gym.params import ClutchParams, pack
from clutch_gym.physics.driveline import discrete_model, road_load_torque, total_ratio

P = ClutchParams()
PV = pack(P)
EPS = 1e-5  # CondensedMPC's default eps_abs = eps_rel
_E, _G = P.engine, P.geometry
RATE = _E.torque_rate_Nm_s * P.scenario.control_period_s  # 100 N m per step
U_MIN = np.array([_E.torque_min_Nm, 0.0])
U_MAX = np.array([_E.torque_max_Nm, _G.max_torque_Nm])
Y_MIN = np.array([_E.stall_speed_rad_s, 0.0])
Y_MAX = np.array([_E.max_speed_rad_s, np.inf])

#: kind -> (gear, engaged, tuning); MPC2 exists for both gears in SwitchedMPC
KINDS = {"MPC1": (1, False, "MPC1"), "MPC2_g1": (1, True, "MPC2"),
         "MPC2_g2": (2, True, "MPC2"), "MPC3": (2, False, "MPC3")}


def build(kind: str) -> tuple[CondensedMPC, tuple]:
    """CondensedMPC of ``kind`` with SwitchedMPC's bounds, and its model (a, b_u, e)."""
    gear, engaged, tuning = KINDS[kind]
    a, b, _ = discrete_model(PV, gear, engaged)
    if engaged:  # T_e only
        b_u, e = b[:, :1], b[:, 2:]
        mpc = CondensedMPC(a, b_u, e, PAPER_TUNING[tuning], U_MIN[:1], U_MAX[:1],
                           np.array([-RATE]), np.array([RATE]), Y_MIN, Y_MAX, EPS, tuning)
    else:
        b_u, e = b[:, :2], b[:, 2:]
        mpc = CondensedMPC(a, b_u, e, PAPER_TUNING[tuning], U_MIN, U_MAX,
                           np.array([-RATE, -np.inf]), np.array([RATE, np.inf]), Y_MIN, Y_MAX,
                           EPS, tuning)
    return mpc, (a, b_u, e)


def capture_results(mpc: CondensedMPC) -> list:
    """Keep every OSQP result object (for the duals y) without changing the solve."""
    results = []
    solve = mpc.solver.solve

    def solve_and_keep(*args, **kwargs):
        res = solve(*args, **kwargs)
        results.append(res)
        return res

    mpc.solver.solve = solve_and_keep
    return results


# ---- an independent exact QP solver ---------------------------------------------------


def active_set_qp(h, c, a_con, lo, hi, z0, max_iter=500):
    """Primal active-set method (Nocedal & Wright, Alg. 16.3) for the strictly convex QP
    min 0.5 z'hz + c'z s.t. lo <= a_con z <= hi, from a feasible z0.

    Returns (z, active) with ``active`` a list of (row, side, multiplier), side +1 for the
    upper bound and -1 for the lower one. Exact up to round-off: each step solves the KKT
    system of the working set directly.
    """
    rows_lo, rows_hi = np.flatnonzero(np.isfinite(lo)), np.flatnonzero(np.isfinite(hi))
    g_mat = np.vstack([a_con[rows_lo], -a_con[rows_hi]])  # g_mat z >= g_vec
    g_vec = np.concatenate([lo[rows_lo], -hi[rows_hi]])
    origin = [(int(r), -1) for r in rows_lo] + [(int(r), 1) for r in rows_hi]
    z = np.asarray(z0, dtype=float).copy()
    assert np.all(g_mat @ z - g_vec >= -1e-9 * (1.0 + np.abs(g_vec))), "infeasible start"
    n = h.shape[0]
    work: list[int] = []
    for _ in range(max_iter):
        grad = h @ z + c
        gw = g_mat[work]
        k = len(work)
        kkt = np.zeros((n + k, n + k))
        kkt[:n, :n] = h
        kkt[:n, n:] = -gw.T
        kkt[n:, :n] = gw
        sol = np.linalg.solve(kkt, np.concatenate([-grad, np.zeros(k)]))
        step, lam = sol[:n], sol[n:]
        if np.abs(step).max() <= 1e-10 * (1.0 + np.abs(z).max()):
            if k == 0 or lam.min() >= -1e-9 * (1.0 + np.abs(lam).max()):
                return z, [(*origin[i], float(m)) for i, m in zip(work, lam, strict=True)]
            work.pop(int(np.argmin(lam)))
            continue
        g_step = g_mat @ step
        alpha, block = 1.0, None
        for i in np.flatnonzero(g_step < -1e-14):
            if i in work:
                continue
            t = (g_vec[i] - g_mat[i] @ z) / g_step[i]
            if t < alpha:
                alpha, block = max(t, 0.0), int(i)
        z = z + alpha * step
        if block is not None:
            work.append(block)
    raise RuntimeError("active-set QP did not converge")


def exact_solution(mpc: CondensedMPC, q, lo, hi):
    """Exact optimum from the feasible start dU = 0 (inside the input and rate bounds since
    u_prev is) with the slack large enough for the output rows."""
    z0 = np.zeros(mpc.n_z)
    with np.errstate(invalid="ignore"):
        need = np.concatenate([(lo - mpc.a_con @ z0)[np.isfinite(lo)],
                               (mpc.a_con @ z0 - hi)[np.isfinite(hi)]])
    z0[-1] = max(0.0, need.max()) + 1.0
    return active_set_qp(mpc.hessian, q, mpc.a_con, lo, hi, z0)


# ---- instances ------------------------------------------------------------------------


def random_instance(rng, kind: str):
    """x0 at realistic speeds, u_prev inside the bounds, a ramp reference, the road load."""
    gear, engaged, _ = KINDS[kind]
    we = rng.uniform(80.0, 400.0)
    wc = we if engaged else rng.uniform(0.1, 1.0) * we
    x0 = np.array([we, wc])
    u_prev = rng.uniform(U_MIN, U_MAX)[: 1 if engaged else 2]
    target = x0 + rng.uniform(-80.0, 80.0, 2)
    if engaged:
        target[1] = target[0]
    ref = np.linspace(x0, target, 11)[1:]
    w = float(road_load_torque(wc / float(total_ratio(gear, PV)), PV))
    return x0, u_prev, ref, w


def active_instances(kind: str) -> dict:
    """name -> (x0, u_prev, reference, w, input row, side): an instance and the hard input
    row (du rows 0..n_du-1, then u rows) that is active at its exact optimum (side +1: at the
    upper bound, -1: at the lower one)."""
    if KINDS[kind][1]:  # MPC2: T_e only, n_du = 5
        return {
            # engine torque at its maximum, the reference asks for far more speed
            "torque_upper": ([300.0, 300.0], [250.0], [[550.0, 550.0]] * 10, 60.0, 5, 1),
            # from 0 N m the rate bound (100 N m per step) limits the first move
            "rate": ([300.0, 300.0], [0.0], [[550.0, 550.0]] * 10, 60.0, 0, 1),
            # just above the stall bound, reference below it: slack > 0, T_e at its minimum
            "stall_soft": ([81.0, 81.0], [-50.0], [[40.0, 40.0]] * 10, 60.0, 5, -1),
        }
    if kind == "MPC1":  # n_du = 4; rows 4, 5: T_e, T_fc of the first move
        return {
            "torque_upper": ([200.0, 100.0], [250.0, 100.0], [[450.0, 150.0]] * 10, 50.0, 4, 1),
            "rate": ([200.0, 100.0], [0.0, 100.0], [[450.0, 100.0]] * 10, 50.0, 0, 1),
            "stall_soft": ([85.0, 40.0], [0.0, 200.0], [[40.0, 60.0]] * 10, 50.0, 4, -1),
        }
    # MPC3 weighs omega_e by 0.1 only (Table III), so the engine torque rarely saturates:
    # the clutch torque does (T_fc at 315 N m), and W_u pulls T_e down at the rate bound
    return {
        "torque_upper": ([300.0, 250.0], [250.0, 315.0], [[600.0, 400.0]] * 10, 50.0, 5, 1),
        "rate": ([400.0, 100.0], [250.0, 100.0], [[600.0, 100.0]] * 10, 50.0, 0, -1),
        "stall_soft": ([85.0, 40.0], [-50.0, 315.0], [[40.0, 300.0]] * 10, 50.0, 5, 1),
    }


# ---- checks ---------------------------------------------------------------------------


def primal_tolerance(az, lo, hi) -> float:
    """OSQP's primal termination tolerance eps_abs + eps_rel max(|Az|, |z_admm|) (unscaled)."""
    z_admm = np.clip(az, lo, hi)
    return 1.01 * (EPS + EPS * max(np.abs(az).max(), np.abs(z_admm).max())) + 1e-12


def check_qp(mpc: CondensedMPC, results: list, x0, u_prev, ref, w, du0_tol: float):
    """Solve one instance; check feasibility, KKT with OSQP's duals, and the exact optimum.

    Returns (OSQP z, exact z, exact active set)."""
    u0 = mpc.solve(np.asarray(x0, float), np.asarray(u_prev, float), np.asarray(ref, float), w)
    assert mpc.last_status == "solved"
    z, y = mpc.last_solution.copy(), results[-1].y.copy()
    q, lo, hi = (v.copy() for v in mpc.qp_vectors(np.asarray(x0, float),
                                                  np.asarray(u_prev, float),
                                                  np.asarray(ref, float), w))
    h, a_con = mpc.hessian, mpc.a_con
    n_u = mpc.n_u
    np.testing.assert_allclose(u0, np.asarray(u_prev) + z[:n_u], rtol=0, atol=1e-12)

    # feasibility to OSQP's own termination tolerance
    az = a_con @ z
    tol_p = primal_tolerance(az, lo, hi)
    assert np.all(az >= lo - tol_p) and np.all(az <= hi + tol_p), (
        f"{mpc.name}: constraint violation {max((lo - az).max(), (az - hi).max()):.3g} "
        f"> {tol_p:.3g}")

    # stationarity H z + q + A'y = 0 to OSQP's dual tolerance
    hz, aty = h @ z, a_con.T @ y
    tol_d = 1.01 * (EPS + EPS * max(np.abs(hz).max(), np.abs(aty).max(), np.abs(q).max()))
    assert np.abs(hz + q + aty).max() <= tol_d
    # complementary slackness: y > 0 only at an upper bound, y < 0 only at a lower bound
    # (multipliers below round-off of the largest one count as zero: ADMM leaves ~1e-17)
    tiny = 1e-9 * (1.0 + np.abs(y).max())
    up, down = y > tiny, y < -tiny
    assert np.all(np.isfinite(hi[up])) and np.all(np.isfinite(lo[down]))
    assert np.all(np.abs(hi[up] - az[up]) <= tol_p)
    assert np.all(np.abs(az[down] - lo[down]) <= tol_p)

    # the exact optimum: feasible, KKT with multipliers >= 0, hard input bounds to 1e-9
    z_star, active = exact_solution(mpc, q, lo, hi)
    az_star = a_con @ z_star
    assert np.all(az_star >= lo - 1e-9) and np.all(az_star <= hi + 1e-9)
    n_in = 2 * mpc.m * n_u  # du rows, then u rows
    assert np.all(a_con[:n_in, -1] == 0.0)  # the slack never enters an input row
    lam = np.zeros(len(lo))
    for row, side, mult in active:
        assert mult >= -1e-9
        lam[row] += side * mult
    np.testing.assert_allclose(h @ z_star + q + a_con.T @ lam, 0.0, atol=1e-8)

    def objective(v):
        return 0.5 * v @ h @ v + q @ v

    f_star = objective(z_star)
    assert abs(objective(z) - f_star) <= 1e-5 * (1.0 + abs(f_star))
    assert np.abs(z[:n_u] - z_star[:n_u]).max() <= du0_tol
    assert abs(z[-1] - z_star[-1]) <= 1e-2 * (1.0 + abs(z_star[-1]))
    return z, z_star, active


#: first-move tolerance against the exact optimum, N m (OSQP stops at eps_abs = eps_rel =
#: 1e-5 of |q| ~ 1e3-1e4, unpolished). Over 300 random instances per controller the largest
#: first-move error was 0.13 N m (MPC1), 0.013 (MPC3) and 1.34 (MPC2: no W_u, no W_du, its
#: Hessian's smallest eigenvalue ~3e-5 of ~1e-2..1); the objective stays within 1e-5.
DU0_TOL = {"MPC1": 0.25, "MPC3": 0.05, "MPC2_g1": 2.5, "MPC2_g2": 2.5}


@pytest.mark.parametrize("kind", list(KINDS))
def test_random_instances_feasible_kkt_and_exact(kind):
    mpc, _ = build(kind)
    results = capture_results(mpc)
    rng = np.random.default_rng(sum(map(ord, kind)))
    for _ in range(20):
        check_qp(mpc, results, *random_instance(rng, kind), du0_tol=DU0_TOL[kind])


def solve_active(kind: str, name: str):
    mpc, _ = build(kind)
    results = capture_results(mpc)
    x0, u_prev, ref, w, row, side = active_instances(kind)[name]
    x0, u_prev, ref = (np.asarray(v, float) for v in (x0, u_prev, ref))
    z, z_star, active = check_qp(mpc, results, x0, u_prev, ref, w, DU0_TOL[kind])
    # the named hard input row is active at the exact optimum, with a positive multiplier
    assert any(r == row and s == side and m > 1e-6 for r, s, m in active), active
    return mpc, x0, u_prev, ref, w, row, side, z, z_star, active


def input_plan(mpc, u_prev, z):
    """(moves (m, n_u), inputs of the m blocked moves (m, n_u)) of the plan z."""
    n_du = mpc.m * mpc.n_u
    du = z[:n_du].reshape(mpc.m, mpc.n_u)
    return du, np.asarray(u_prev) + np.cumsum(du, axis=0)


def assert_inputs_within(mpc, u_prev, z, tol):
    du, u = input_plan(mpc, u_prev, z)
    n_u = mpc.n_u
    assert np.all(u >= U_MIN[:n_u] - tol) and np.all(u <= U_MAX[:n_u] + tol)
    assert np.all(np.abs(du[:, 0]) <= RATE + tol)  # T_e rate; T_fc has none


@pytest.mark.parametrize("kind", list(KINDS))
def test_torque_bound_active(kind):
    mpc, x0, u_prev, ref, w, row, side, z, z_star, _ = solve_active(kind, "torque_upper")
    j = row - mpc.m * mpc.n_u  # input index of the first move's u row
    assert u_prev[j] + z_star[j] == pytest.approx(U_MAX[j], abs=1e-9)
    tol_p = primal_tolerance(mpc.a_con @ z, *mpc.qp_vectors(x0, u_prev, ref, w)[1:])
    assert u_prev[j] + z[j] == pytest.approx(U_MAX[j], abs=tol_p)
    assert z_star[-1] == pytest.approx(0.0, abs=1e-9)  # no output bound involved
    assert_inputs_within(mpc, u_prev, z_star, 1e-9)


@pytest.mark.parametrize("kind", list(KINDS))
def test_rate_bound_active(kind):
    mpc, x0, u_prev, ref, w, row, side, z, z_star, _ = solve_active(kind, "rate")
    assert row == 0  # the first engine-torque move
    assert z_star[0] == pytest.approx(side * RATE, abs=1e-9)
    assert z[0] == pytest.approx(side * RATE, abs=1e-3)
    assert_inputs_within(mpc, u_prev, z_star, 1e-9)


@pytest.mark.parametrize("kind", list(KINDS))
def test_soft_stall_bound_active_slack_positive_inputs_hard(kind):
    mpc, x0, u_prev, ref, w, row, side, z, z_star, active = solve_active(kind, "stall_soft")
    n_u, n_du = mpc.n_u, mpc.m * mpc.n_u
    # the slack is used, by OSQP and exactly
    assert z_star[-1] > 0.1 and z[-1] > 0.1
    # a lower output row (omega_e >= 80 - eps) is active at the exact optimum
    k_lower = 2 * n_du + mpc.p * 2
    assert any(k_lower <= r < k_lower + mpc.p * 2 and s == -1 for r, s, _ in active)
    # the hard input bounds still hold exactly (within 1e-6) with the slack active: the
    # exact optimum of the QP keeps the active input row at its bound ...
    assert_inputs_within(mpc, u_prev, z_star, 1e-6)
    j = row - n_du
    bound = U_MAX[j] if side == 1 else U_MIN[j]
    assert u_prev[j] + z_star[j] == pytest.approx(bound, abs=1e-6)
    # ... OSQP's iterate meets it only to its primal tolerance eps_abs + eps_rel |Az| (not
    # 1e-6: e.g. T_e = -50.0000144 in MPC1's instance); the first move as SwitchedMPC applies
    # it (clipped to the input bounds) is inside them and at the bound to that tolerance
    tol_p = primal_tolerance(mpc.a_con @ z, *mpc.qp_vectors(x0, u_prev, ref, w)[1:])
    assert u_prev[j] + z[j] == pytest.approx(bound, abs=tol_p)
    u_applied = np.clip(u_prev + z[:n_u], U_MIN[:n_u], U_MAX[:n_u])
    assert u_applied[j] == pytest.approx(bound, abs=tol_p)
    assert np.abs(u_applied - (u_prev + z_star[:n_u])).max() <= DU0_TOL[kind]


# ---- the condensed model --------------------------------------------------------------


def simulate(model, x0, u_prev, du, w, p, m):
    """States at steps 1..p and the blocked inputs u_0..u_{p-1}."""
    a, b_u, e = model
    x = np.asarray(x0, float)
    u = np.asarray(u_prev, float).copy()
    states, inputs = [], []
    for j in range(p):
        if j < m:
            u = u + du[j]
        inputs.append(u.copy())
        x = a @ x + b_u @ u + e @ np.atleast_1d(w)
        states.append(x)
    return np.array(states), np.array(inputs)


@pytest.mark.parametrize("kind", list(KINDS))
def test_condensed_prediction_matches_simulation(kind):
    mpc, model = build(kind)
    rng = np.random.default_rng(7)
    n_u, p, m = mpc.n_u, mpc.p, mpc.m
    np.testing.assert_allclose(mpc.g, mpc.gamma @ mpc.s, rtol=1e-12, atol=1e-15)
    for _ in range(10):
        x0, u_prev, _, w = random_instance(rng, kind)
        du = rng.uniform(-RATE, RATE, (m, n_u))
        states, inputs = simulate(model, x0, u_prev, du, w, p, m)
        u_stack = mpc.ones_u @ u_prev + mpc.s @ du.reshape(-1)
        np.testing.assert_allclose(u_stack, inputs.reshape(-1), rtol=1e-12, atol=1e-9)
        pred = mpc.phi @ x0 + mpc.gamma @ u_stack + mpc.gamma_w @ np.atleast_1d(w)
        np.testing.assert_allclose(pred, states.reshape(-1), rtol=1e-10, atol=1e-9)


def mpc_cost(mpc: CondensedMPC, model, x0, u_prev, ref, w, z):
    """sum |W_y (y - r)|^2 + |W_u u|^2 + sum over moves |W_du du|^2 + rho eps^2, simulated."""
    n_u, p, m = mpc.n_u, mpc.p, mpc.m
    du = z[:m * n_u].reshape(m, n_u)
    states, inputs = simulate(model, x0, u_prev, du, w, p, m)
    t = mpc.tuning
    wy, wu = np.asarray(t.output_weight), np.asarray(t.input_weight)[:n_u]
    wdu = np.asarray(t.input_rate_weight)[:n_u]
    return (np.sum((wy * (states - ref)) ** 2) + np.sum((wu * inputs) ** 2)
            + np.sum((wdu * du) ** 2) + t.slack_weight * z[-1] ** 2)


@pytest.mark.parametrize("kind", list(KINDS))
def test_qp_cost_and_rows_match_simulated_mpc(kind):
    mpc, model = build(kind)
    rng = np.random.default_rng(11)
    n_u, p, m = mpc.n_u, mpc.p, mpc.m
    n_du = m * n_u
    for _ in range(5):
        x0, u_prev, ref, w = random_instance(rng, kind)
        q, lo, hi = (v.copy() for v in mpc.qp_vectors(x0, u_prev, ref, w))
        z_a = np.append(rng.uniform(-RATE, RATE, n_du), rng.uniform(0, 5))
        z_b = np.append(rng.uniform(-RATE, RATE, n_du), rng.uniform(0, 5))

        def qp(v, q=q):  # without the 1e-9 ridge CondensedMPC adds
            return 0.5 * v @ (mpc.hessian - 1e-9 * np.eye(mpc.n_z)) @ v + q @ v

        diff_qp = qp(z_a) - qp(z_b)
        diff_cost = (mpc_cost(mpc, model, x0, u_prev, ref, w, z_a)
                     - mpc_cost(mpc, model, x0, u_prev, ref, w, z_b))
        assert diff_qp == pytest.approx(diff_cost, rel=1e-9, abs=1e-6)
        # constraint rows: A z - bound is the simulated trajectory's margin to each bound
        az = mpc.a_con @ z_a
        du = z_a[:n_du].reshape(m, n_u)
        states, inputs = simulate(model, x0, u_prev, du, w, p, m)
        eps = z_a[-1]
        np.testing.assert_allclose((az - hi)[:n_du], (du - RATE * np.array([1, np.inf])[:n_u])
                                   .reshape(-1), atol=1e-9)
        np.testing.assert_allclose((az - hi)[n_du:2 * n_du],
                                   (inputs[:m] - U_MAX[:n_u]).reshape(-1), atol=1e-9)
        np.testing.assert_allclose((az - lo)[n_du:2 * n_du],
                                   (inputs[:m] - U_MIN[:n_u]).reshape(-1), atol=1e-9)
        k = 2 * n_du
        y = states.reshape(-1)
        upper = np.tile(Y_MAX, p)
        fin = np.isfinite(upper)
        np.testing.assert_allclose((az - hi)[k:k + 2 * p][fin], (y - eps - upper)[fin],
                                   atol=1e-8)
        assert np.all(np.isinf(hi[k:k + 2 * p][~fin]))
        np.testing.assert_allclose((az - lo)[k + 2 * p:k + 4 * p], y + eps - np.tile(Y_MIN, p),
                                   atol=1e-8)
        assert lo[-1] == 0.0 and np.isinf(hi[-1]) and az[-1] == eps


def test_bounds_and_matrices_are_switched_mpcs():
    """The controllers built here are the ones SwitchedMPC deploys."""
    ctrl = SwitchedMPC()
    deployed = {"MPC1": ctrl.mpc1, "MPC2_g1": ctrl.mpc2[1], "MPC2_g2": ctrl.mpc2[2],
                "MPC3": ctrl.mpc3}
    rng = np.random.default_rng(3)
    for kind, theirs in deployed.items():
        ours, _ = build(kind)
        np.testing.assert_array_equal(ours.hessian, theirs.hessian)
        np.testing.assert_array_equal(ours.a_con, theirs.a_con)
        inst = random_instance(rng, kind)
        for v_ours, v_theirs in zip(ours.qp_vectors(*inst), theirs.qp_vectors(*inst),
                                    strict=True):
            np.testing.assert_array_equal(v_ours, v_theirs)
