"""Environment throughput, as ratios to CartPole-v1 measured in the same run.

Prints steps/s of the single env (``gymnasium.make``, default wrappers) and env-steps/s of
the native vector env at N = 1, 64, 1024, each next to CartPole-v1 (single: ``gymnasium.make``;
vector: its native ``CartPoleVectorEnv``) timed in alternation with it, repetition by
repetition, so machine noise hits both alike. Actions are pre-drawn from a numpy Generator
(``Box.sample()`` would dominate). The ratios are medians over repetitions, [min - max].

Both fidelities (``fidelity="paper"`` and ``"vehicle"``) are timed in the same alternation.
Targets (issue 2): single env >= 0.25x CartPole-v1; vector env at N = 1024 >= 0.2x CartPole's
native vector env (paper fidelity); issue 10: the vehicle fidelity's step time <= 2x the
paper fidelity's.

Rendering (issue 12): frames/s of ``render_mode="rgb_array"`` over a whole 1000-step
LaunchUpshift episode (step + render every step), next to the full re-plot renderer it
replaced (``clutch_gym.envs.render.episode_figure_rgb``: a new figure of the whole episode per
frame) timed on frames spread evenly over the same episode, in alternation. CartPole's
``rgb_array`` render needs pygame, which is not a dependency, so it is not the reference here.
Target: >= 30 frames/s.

    python benchmarks/bench_env.py [--reps 5] [--id ClutchGym/LaunchUpshift-v0]
    python benchmarks/bench_env.py --render-only [--render-reps 3]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import clutch_gym  # noqa: F401  (registers the environments)


def time_single(env, actions: np.ndarray) -> float:
    """Steps per second over ``actions``, resetting on episode end."""
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - start)


def time_vector(venv, actions: np.ndarray) -> float:
    """Env-steps per second over ``actions`` of shape (calls, N, ...)."""
    venv.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        venv.step(a)
    return actions.shape[0] * actions.shape[1] / (time.perf_counter() - start)


def time_render(env, actions: np.ndarray) -> float:
    """Frames per second of one episode of ``actions``: step, then ``env.render()``."""
    env.reset(seed=0)
    env.render()
    start = time.perf_counter()
    n = 0
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        env.render()
        n += 1
        if terminated or truncated:
            break
    return n / (time.perf_counter() - start)


def time_full_replot(env, actions: np.ndarray, frames: int) -> float:
    """Frames per second of the full re-plot renderer on ``frames`` frames spread evenly over
    the episode of ``actions`` (the per-frame cost grows with the episode so far)."""
    from clutch_gym.envs.render import episode_figure_rgb

    env.reset(seed=0)
    core = env.unwrapped.core
    history = [core.trajectory_row(0)]
    at = set(np.linspace(0, len(actions) - 1, frames).round().astype(int).tolist())
    elapsed, n = 0.0, 0
    for k, a in enumerate(actions):
        _, _, terminated, truncated, _ = env.step(a)
        history.append(core.trajectory_row(0))
        if k in at:
            start = time.perf_counter()
            episode_figure_rgb(np.array(history), core.states[0])
            elapsed += time.perf_counter() - start
            n += 1
        if terminated or truncated:
            break
    return n / elapsed


def bench_render(reps: int, replot_frames: int = 20) -> None:
    env_id, steps = "ClutchGym/LaunchUpshift-v0", 1000
    # the paper MPC's launch + upshift would need the controller in the loop; a fixed
    # action that keeps the episode running its whole 1000 steps is enough for rendering
    actions = np.tile(np.float32([0.3, 0.2]), (steps, 1))
    env = gym.make(env_id, render_mode="rgb_array")
    plain = gym.make(env_id)
    time_render(env, actions[:50])                    # compile / warm up
    time_full_replot(plain, actions[:50], 2)
    new, old = [], []
    for _ in range(reps):
        new.append(time_render(env, actions))
        old.append(time_full_replot(plain, actions, replot_frames))
    ratio = np.asarray(new) / np.asarray(old)
    print(f"render: {env_id}, render_mode='rgb_array', {steps}-step episode, {reps} "
          f"repetitions; reference: the full re-plot renderer on {replot_frames} frames spread "
          f"over the same episode; median [min - max]")
    print("| renderer | frames/s |")
    print("|---|---|")
    print(f"| incremental (env.render, step included) | {summarise(new)} |")
    print(f"| full re-plot (episode_figure_rgb, render only) | {summarise(old)} |")
    print(f"| ratio incremental / full re-plot | {summarise(ratio)} |")
    rate = float(np.median(new))
    print(f"target render >= 30 frames/s over a 1000-step episode: "
          f"{'met' if rate >= 30 else 'NOT met'} ({rate:.3g} frames/s)")


def summarise(values) -> str:
    v = np.asarray(values)
    return f"{np.median(v):.3g} [{v.min():.3g} - {v.max():.3g}]"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--id", default="ClutchGym/LaunchUpshift-v0")
    parser.add_argument("--single-steps", type=int, default=20000)
    parser.add_argument("--render-reps", type=int, default=3,
                        help="repetitions of the render section")
    parser.add_argument("--render-only", action="store_true",
                        help="only the render section (frames/s over a 1000-step episode)")
    args = parser.parse_args(argv)
    if args.render_only:
        bench_render(args.render_reps)
        return
    rng = np.random.default_rng(0)
    fidelities = ("paper", "vehicle")

    clutch = {f: gym.make(args.id, fidelity=f) for f in fidelities}
    cartpole = gym.make("CartPole-v1")
    clutch_actions = rng.uniform(-1, 1, (args.single_steps, 2)).astype(np.float32)
    cart_actions = rng.integers(0, 2, args.single_steps)
    for env in clutch.values():
        time_single(env, clutch_actions[:200])  # compile / warm up
    time_single(cartpole, cart_actions[:200])

    def measure(name, run_clutch, run_cart):
        """Paper, vehicle and CartPole timed in alternation, repetition by repetition."""
        rates = {f: [] for f in fidelities}
        cart = []
        for _ in range(args.reps):
            for f in fidelities:
                rates[f].append(run_clutch(f))
            cart.append(run_cart())
        ratio = {f: np.asarray(rates[f]) / np.asarray(cart) for f in fidelities}
        cost = np.asarray(rates["paper"]) / np.asarray(rates["vehicle"])
        return {"name": name, "rates": rates, "cart": cart, "ratio": ratio, "cost": cost}

    rows = [measure("single (gymnasium.make)",
                    lambda f: time_single(clutch[f], clutch_actions),
                    lambda: time_single(cartpole, cart_actions))]
    calls = {1: 20000, 64: 5000, 1024: 500}
    for n, n_calls in calls.items():
        venv = {f: gym.make_vec(args.id, num_envs=n, vectorization_mode="vector_entry_point",
                                fidelity=f) for f in fidelities}
        cvec = gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point")
        a_clutch = rng.uniform(-1, 1, (n_calls, n, 2)).astype(np.float32)
        a_cart = rng.integers(0, 2, (n_calls, n))
        for v in venv.values():
            time_vector(v, a_clutch[:20])
        time_vector(cvec, a_cart[:20])
        rows.append(measure(f"native vector N={n}",
                            lambda f, venv=venv, a=a_clutch: time_vector(venv[f], a),
                            lambda cvec=cvec, a=a_cart: time_vector(cvec, a)))
        for v in venv.values():
            v.close()
        cvec.close()

    print(f"clutch env: {args.id}; reference: CartPole-v1; {args.reps} repetitions; "
          f"median [min - max]")
    print("| variant | paper steps/s | vehicle steps/s | CartPole steps/s | paper / CartPole "
          "| vehicle / CartPole | vehicle step time / paper |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {summarise(r['rates']['paper'])} | "
              f"{summarise(r['rates']['vehicle'])} | {summarise(r['cart'])} | "
              f"{summarise(r['ratio']['paper'])} | {summarise(r['ratio']['vehicle'])} | "
              f"{summarise(r['cost'])} |")
    single = float(np.median(rows[0]["ratio"]["paper"]))
    vec1024 = float(np.median(rows[-1]["ratio"]["paper"]))
    worst_cost = max(float(np.median(r["cost"])) for r in rows)
    print(f"target single >= 0.25x: {'met' if single >= 0.25 else 'NOT met'} ({single:.3g}x); "
          f"target vector N=1024 >= 0.2x: {'met' if vec1024 >= 0.2 else 'NOT met'} "
          f"({vec1024:.3g}x); target vehicle fidelity <= 2x the paper's step time: "
          f"{'met' if worst_cost <= 2.0 else 'NOT met'} (worst {worst_cost:.3g}x)")
    print()
    bench_render(args.render_reps)


if __name__ == "__main__":
    main()
