"""Environment throughput, as ratios to CartPole-v1 measured in the same run.

Prints steps/s of the single env (``gymnasium.make``, default wrappers) and env-steps/s of
the native vector env at N = 1, 64, 1024, each next to CartPole-v1 (single: ``gymnasium.make``;
vector: its native ``CartPoleVectorEnv``) timed in alternation with it, repetition by
repetition, so machine noise hits both alike. Actions are pre-drawn from a numpy Generator
(``Box.sample()`` would dominate). The ratios are medians over repetitions, [min - max].

Targets (issue 2): single env >= 0.25x CartPole-v1; vector env at N = 1024 >= 0.2x CartPole's
native vector env.

    python benchmarks/bench_env.py [--reps 5] [--id ClutchGym/LaunchUpshift-v0]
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


def summarise(values) -> str:
    v = np.asarray(values)
    return f"{np.median(v):.3g} [{v.min():.3g} - {v.max():.3g}]"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--id", default="ClutchGym/LaunchUpshift-v0")
    parser.add_argument("--single-steps", type=int, default=20000)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)

    clutch = gym.make(args.id)
    cartpole = gym.make("CartPole-v1")
    clutch_actions = rng.uniform(-1, 1, (args.single_steps, 2)).astype(np.float32)
    cart_actions = rng.integers(0, 2, args.single_steps)
    time_single(clutch, clutch_actions[:200])  # compile / warm up
    time_single(cartpole, cart_actions[:200])

    rows = []
    ratios, c_rates, p_rates = [], [], []
    for _ in range(args.reps):
        c_rates.append(time_single(clutch, clutch_actions))
        p_rates.append(time_single(cartpole, cart_actions))
        ratios.append(c_rates[-1] / p_rates[-1])
    rows.append(("single (gymnasium.make)", "-", summarise(c_rates), summarise(p_rates),
                 summarise(ratios), np.median(ratios)))

    calls = {1: 20000, 64: 5000, 1024: 500}
    for n, n_calls in calls.items():
        venv = gym.make_vec(args.id, num_envs=n, vectorization_mode="vector_entry_point")
        cvec = gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point")
        a_clutch = rng.uniform(-1, 1, (n_calls, n, 2)).astype(np.float32)
        a_cart = rng.integers(0, 2, (n_calls, n))
        time_vector(venv, a_clutch[:20])
        time_vector(cvec, a_cart[:20])
        ratios, c_rates, p_rates = [], [], []
        for _ in range(args.reps):
            c_rates.append(time_vector(venv, a_clutch))
            p_rates.append(time_vector(cvec, a_cart))
            ratios.append(c_rates[-1] / p_rates[-1])
        rows.append((f"native vector N={n}", n, summarise(c_rates), summarise(p_rates),
                     summarise(ratios), np.median(ratios)))
        venv.close()
        cvec.close()

    print(f"clutch env: {args.id}; reference: CartPole-v1; {args.reps} repetitions; "
          f"median [min - max]")
    print("| variant | clutch steps/s | CartPole steps/s | ratio clutch / CartPole |")
    print("|---|---|---|---|")
    for name, _, c, p, r, _ in rows:
        print(f"| {name} | {c} | {p} | {r} |")
    single, vec1024 = rows[0][5], rows[-1][5]
    print(f"target single >= 0.25x: {'met' if single >= 0.25 else 'NOT met'} ({single:.3g}x); "
          f"target vector N=1024 >= 0.2x: {'met' if vec1024 >= 0.2 else 'NOT met'} "
          f"({vec1024:.3g}x)")


if __name__ == "__main__":
    main()
