"""Switched MPC compute time, its QPs against the same QPs through cvxpy, and real-time factor.

Over the paper's launch + upshift (``ClutchGym/LaunchUpshift-v0`` at ``"80_80"``), with the
paper's SwitchedMPC (``action_mode="torque"``):

* **act() per step**: every ``SwitchedMPC.act()`` of a closed-loop episode (its own
  ``compute_times``: references, QP build, OSQP solve, TCU mapping) -> median and p99, us.
* **QP replay**: one closed-loop episode is recorded (which CondensedMPC was active at each
  step, and its x0, u_prev, reference, w; by wrapping ``CondensedMPC.solve`` here only), then
  those exact QPs are replayed in order (a) through ``CondensedMPC.solve`` (the project's
  path: q/l/u build, OSQP ``update``, warm-started solve) and (b) through one cvxpy Problem
  per controller, built once with Parameters for x0, u_prev, the reference and w, from the
  controller's own matrices and bounds (du bounds, u bounds of the m blocked moves, soft
  output bounds with one slack >= 0 weighted by slack_weight), solved with
  ``solve(solver=cp.OSQP, warm_start=True, eps_abs=1e-5, eps_rel=1e-5)``. Time per QP for
  both (cvxpy: parameter assignment + solve + reading the move; its first solve per
  controller, the compilation, is left out and printed separately); ratio cvxpy / project
  (target >= 10x); max |first move (b) - (a)| over the episode's QPs, N m.
* **Real-time factor**: episode_time_s (final ``info["metrics"]``) / wall time of the whole
  ``run_episode`` (env reset and stepping plus controller); target >= 50x.

Each repetition runs one closed-loop episode with a fresh SwitchedMPC and replays the QPs
through the CondensedMPCs of another fresh one: the OSQP workspaces keep their warm start
across ``reset()``, so only fresh solvers repeat the recorded episode exactly (the script
checks that the replayed first moves equal the recorded ones). Each figure: median
[min - max] over repetitions; ratios are formed inside a repetition. The host is shared:
p99 and wall times pick up scheduler preemptions (~4 ms), the medians much less.
cvxpy is an optional, benchmark-only dependency (``pip install cvxpy``); without it the cvxpy
figures are skipped with a message and the rest is still reported.

    python benchmarks/bench_mpc.py [--reps 5] [--temperatures 80_80]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import numpy as np
import osqp

import clutch_gym  # noqa: F401  (registers the environments)
from clutch_gym.baselines.mpc import CondensedMPC, SwitchedMPC
from clutch_gym.eval.rollout import run_episode

try:
    import cvxpy as cp
except ImportError:  # optional: benchmark-only dependency
    cp = None

ENV_ID = "ClutchGym/LaunchUpshift-v0"
TARGET_RATIO = 10.0
TARGET_REALTIME = 50.0


def _num(x: float, fmt: str) -> str:
    return f"{x:.0f}" if fmt == ".3g" and abs(x) >= 1000 else f"{x:{fmt}}"


def summarise(values, fmt: str = ".3g") -> str:
    v = np.asarray(values, dtype=float)
    return f"{_num(np.median(v), fmt)} [{_num(v.min(), fmt)} - {_num(v.max(), fmt)}]"


# ---- recording the QPs of one closed-loop episode -------------------------------------


def controllers(ctrl: SwitchedMPC) -> dict:
    """label -> CondensedMPC of a SwitchedMPC."""
    out = {"MPC1": ctrl.mpc1, "MPC3": ctrl.mpc3}
    out.update({f"MPC2 (gear {gear})": m for gear, m in ctrl.mpc2.items()})
    return out


def record_qps(env, ctrl: SwitchedMPC, seed: int) -> list[tuple]:
    """(label, x0, u_prev, reference, w, first move) of every QP of one episode."""
    label_of = {id(m): label for label, m in controllers(ctrl).items()}
    records = []
    original = CondensedMPC.solve

    def recording_solve(self, x0, u_prev, reference, w):
        u = original(self, x0, u_prev, reference, w)
        records.append((label_of[id(self)], np.array(x0, float), np.array(u_prev, float),
                        np.array(reference, float), float(np.squeeze(w)), u.copy()))
        return u

    CondensedMPC.solve = recording_solve
    try:
        run_episode(env, ctrl, seed=seed)
    finally:
        CondensedMPC.solve = original
    return records


# ---- the same QP in cvxpy -------------------------------------------------------------


class CvxpyMPC:
    """CondensedMPC's QP as a cvxpy Problem with Parameters (x0, u_prev, reference, w)."""

    def __init__(self, mpc: CondensedMPC):
        n_x = mpc.phi.shape[1]
        n_u, p, m = mpc.n_u, mpc.p, mpc.m
        n_du = m * n_u
        t = mpc.tuning
        self.n_u = n_u
        self.x0 = cp.Parameter(n_x)
        self.u_prev = cp.Parameter(n_u)
        self.ref = cp.Parameter(p * n_x)
        self.w = cp.Parameter(mpc.gamma_w.shape[1])
        self.du = cp.Variable(n_du)
        self.eps = cp.Variable()
        # Y = phi x0 + gamma U + gamma_w w, U = ones_u u_prev + S dU
        u_seq = mpc.ones_u @ self.u_prev + mpc.s @ self.du
        y = mpc.phi @ self.x0 + mpc.gamma @ u_seq + mpc.gamma_w @ self.w
        w_y = np.sqrt(np.diag(mpc.q_y))
        w_u = np.sqrt(np.diag(mpc.q_u))
        w_du = np.tile(np.asarray(t.input_rate_weight)[:n_u], m)
        cost = cp.sum_squares(cp.multiply(w_y, y - self.ref))
        if np.any(w_u):
            cost = cost + cp.sum_squares(cp.multiply(w_u, u_seq))
        if np.any(w_du):
            cost = cost + cp.sum_squares(cp.multiply(w_du, self.du))
        cost = cost + t.slack_weight * cp.square(self.eps)
        # the controller's own bounds, CondensedMPC's constraint structure (finite rows only)
        du_lo, du_hi = mpc._du_lo, mpc._du_hi
        u_lo, u_hi = mpc._u_lo, mpc._u_hi
        y_lo, y_hi = mpc._y_lo, mpc._y_hi
        u_moves = cp.hstack([self.u_prev] * m) + mpc.s[:n_du] @ self.du
        cons = [self.eps >= 0]
        for lo, hi, expr in ((du_lo, du_hi, self.du), (u_lo, u_hi, u_moves)):
            fin_lo, fin_hi = np.flatnonzero(np.isfinite(lo)), np.flatnonzero(np.isfinite(hi))
            if fin_lo.size:
                cons.append(expr[fin_lo] >= lo[fin_lo])
            if fin_hi.size:
                cons.append(expr[fin_hi] <= hi[fin_hi])
        fin_hi, fin_lo = np.flatnonzero(np.isfinite(y_hi)), np.flatnonzero(np.isfinite(y_lo))
        if fin_hi.size:
            cons.append(y[fin_hi] <= y_hi[fin_hi] + self.eps)
        if fin_lo.size:
            cons.append(y[fin_lo] >= y_lo[fin_lo] - self.eps)
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        assert self.problem.is_dpp()

    def solve(self, x0, u_prev, reference, w) -> np.ndarray:
        """First input u_prev + du_0, like CondensedMPC.solve."""
        self.x0.value = x0
        self.u_prev.value = u_prev
        self.ref.value = reference.reshape(-1)
        self.w.value = np.atleast_1d(w)
        self.problem.solve(solver=cp.OSQP, warm_start=True, eps_abs=1e-5, eps_rel=1e-5)
        if self.du.value is None:
            raise RuntimeError(f"cvxpy/OSQP: no solution ({self.problem.status})")
        return u_prev + self.du.value[:self.n_u]


# ---- timed parts ----------------------------------------------------------------------


def replay_project(records) -> tuple[np.ndarray, list]:
    """Seconds per QP and first moves, replaying through CondensedMPC.solve of a fresh
    SwitchedMPC: the same solver history as the recorded episode, warm starts included."""
    mpcs = controllers(SwitchedMPC())
    times = np.empty(len(records))
    moves = []
    for k, (label, x0, u_prev, ref, w, _) in enumerate(records):
        mpc = mpcs[label]
        start = time.perf_counter()
        u = mpc.solve(x0, u_prev, ref, w)
        times[k] = time.perf_counter() - start
        moves.append(u.copy())
    return times, moves


def replay_cvxpy(records, problems) -> tuple[np.ndarray, list, int]:
    """Seconds per QP, first moves, and how many QPs cvxpy did not report 'optimal'."""
    times = np.empty(len(records))
    moves = []
    not_optimal = 0
    for k, (label, x0, u_prev, ref, w, _) in enumerate(records):
        prob = problems[label]
        start = time.perf_counter()
        u = prob.solve(x0, u_prev, ref, w)
        times[k] = time.perf_counter() - start
        moves.append(u)
        not_optimal += prob.problem.status != "optimal"
    return times, moves, not_optimal


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--temperatures", default="80_80")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    t_start = time.perf_counter()

    # A fresh SwitchedMPC per episode: its OSQP workspaces keep their warm start across
    # reset(), so a reused controller does not repeat an episode exactly.
    ctrl = SwitchedMPC()
    env = gym.make(ENV_ID, temperatures=args.temperatures, action_mode=ctrl.action_mode,
                   observe_temperature=ctrl.observe_temperature)
    run_episode(env, ctrl, seed=args.seed)  # warm-up (numba kernels, caches)
    ctrl = SwitchedMPC()
    records = record_qps(env, ctrl, args.seed)
    mpcs = controllers(ctrl)
    labels = [r[0] for r in records]
    counts = {name: labels.count(name) for name in dict.fromkeys(labels)}

    problems, compile_s = {}, {}
    if cp is None:
        print("NOTE: cvxpy is not installed (`pip install cvxpy`, a benchmark-only optional "
              "dependency): the cvxpy comparison is skipped; the other figures follow.\n")
    else:
        for rec in records:
            label = rec[0]
            if label not in problems:
                prob = CvxpyMPC(mpcs[label])
                start = time.perf_counter()
                prob.solve(*rec[1:5])  # compilation + first solve, left out of the timing
                compile_s[label] = time.perf_counter() - start
                problems[label] = prob

    act_med, act_p99, wall, realtime = [], [], [], []
    proj_med, proj_p99, cvx_med, cvx_p99 = [], [], [], []
    ratio_med, ratio_mean, max_diff, not_opt = [], [], [], []
    worst_where, replay_dev = [], []
    episode_time = None
    for _ in range(args.reps):
        ctrl = SwitchedMPC()
        start = time.perf_counter()
        _, info, _ = run_episode(env, ctrl, seed=args.seed)
        wall.append(time.perf_counter() - start)
        episode_time = info["metrics"]["episode_time_s"]
        realtime.append(episode_time / wall[-1])
        t_act = np.asarray(ctrl.compute_times) * 1e6
        act_med.append(np.median(t_act))
        act_p99.append(np.percentile(t_act, 99))

        t_proj, u_proj = replay_project(records)
        replay_dev.append(max(np.abs(u - r[5]).max() for u, r in zip(u_proj, records, strict=True)))
        proj_med.append(np.median(t_proj) * 1e6)
        proj_p99.append(np.percentile(t_proj, 99) * 1e6)
        if problems:
            t_cvx, u_cvx, n_bad = replay_cvxpy(records, problems)
            cvx_med.append(np.median(t_cvx) * 1e6)
            cvx_p99.append(np.percentile(t_cvx, 99) * 1e6)
            ratio_med.append(np.median(t_cvx) / np.median(t_proj))
            ratio_mean.append(t_cvx.sum() / t_proj.sum())
            diff = np.array([np.abs(a - b).max() for a, b in zip(u_cvx, u_proj, strict=True)])
            max_diff.append(diff.max())
            worst_where.append(labels[int(diff.argmax())])
            not_opt.append(n_bad)

    n_qp = len(records)
    print(f"{ENV_ID} at {args.temperatures!r}, SwitchedMPC (paper tuning, torque mode); "
          f"{args.reps} repetitions, median [min - max]")
    print(f"episode: {episode_time:.2f} s simulated, {n_qp} QPs "
          f"({', '.join(f'{k}: {v}' for k, v in counts.items())})")
    print()
    print("| figure | value | target | met |")
    print("|---|---|---|---|")
    print(f"| act() per step, median, us | {summarise(act_med)} | - | - |")
    print(f"| act() per step, p99, us | {summarise(act_p99)} | - | - |")
    print(f"| project QP (CondensedMPC.solve) per QP, median, us | {summarise(proj_med)} "
          f"| - | - |")
    print(f"| project QP per QP, p99, us | {summarise(proj_p99)} | - | - |")
    ratio_ok = rt_ok = None
    if problems:
        ratio_ok = np.median(ratio_med) >= TARGET_RATIO
        print(f"| cvxpy + OSQP per QP, median, us | {summarise(cvx_med)} | - | - |")
        print(f"| cvxpy + OSQP per QP, p99, us | {summarise(cvx_p99)} | - | - |")
        print(f"| ratio cvxpy / project, per-QP medians | {summarise(ratio_med)} "
              f"| >= {TARGET_RATIO:g}x | {'yes' if ratio_ok else 'NO'} |")
        print(f"| ratio cvxpy / project, total replay time | {summarise(ratio_mean)} | - | - |")
        print(f"| max abs first-move difference cvxpy vs project, N m | "
              f"{summarise(max_diff)} | small | - |")
    else:
        print("| cvxpy comparison | skipped (cvxpy not installed) | >= 10x | - |")
    rt_ok = np.median(realtime) >= TARGET_REALTIME
    print(f"| episode wall time (env + controller), ms | "
          f"{summarise(np.asarray(wall) * 1e3)} | - | - |")
    print(f"| real-time factor (episode_time_s / wall) | {summarise(realtime)} "
          f"| >= {TARGET_REALTIME:g}x | {'yes' if rt_ok else 'NO'} |")
    print()
    if problems:
        print(f"target cvxpy/project >= {TARGET_RATIO:g}x: "
              f"{'met' if ratio_ok else 'NOT met'} ({np.median(ratio_med):.3g}x)")
    else:
        print(f"target cvxpy/project >= {TARGET_RATIO:g}x: not measured (cvxpy missing)")
    print(f"target real time >= {TARGET_REALTIME:g}x: {'met' if rt_ok else 'NOT met'} "
          f"({np.median(realtime):.3g}x)")
    print(f"project replay vs the recorded closed loop, max |first move difference|: "
          f"{max(replay_dev):.3g} N m (0: the replay solves exactly the recorded QPs)")
    if problems:
        print("cvxpy compile + first solve, ms: "
              + ", ".join(f"{k} {v * 1e3:.1f}" for k, v in compile_s.items())
              + f"; QPs cvxpy did not report 'optimal' per rep: {summarise(not_opt, 'g')}; "
              f"largest first-move difference in: {', '.join(sorted(set(worst_where)))}")
    versions = f"numpy {np.__version__}, osqp {osqp.__version__}"
    if cp is not None:
        versions += f", cvxpy {cp.__version__}"
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}, {versions}; "
          f"benchmark wall {time.perf_counter() - t_start:.1f} s")


if __name__ == "__main__":
    main()
