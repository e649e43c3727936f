"""Write tests/data/golden_mpc_80_80.npz, the golden trajectory of ``tests/test_mpc.py``.

The file holds the paper MPC's (``SwitchedMPC(thermal_tcu=False)``) closed-loop trajectory on
``ClutchGym/LaunchUpshift-v0`` at the (80, 80) C pair, seed 0, every step: the columns
time, omega_e, omega_c (rad/s), x_to (mm), T_e, T_fc (N m) of
``clutch_gym.eval.rollout.TRAJECTORY_COLUMNS``, plus the metrics engagement_time_s and
upshift_time_s (NaN where not reached).

**Regenerate it only deliberately**, after a physics or controller change that is *meant* to
move this trajectory (never to make a failing regression test pass), and say in the commit
message why the trajectory moved and by how much:

    PYTHONPATH=. python tests/regenerate_golden.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
GOLDEN_PATH = REPO_ROOT / "tests" / "data" / "golden_mpc_80_80.npz"
ENV_ID = "ClutchGym/LaunchUpshift-v0"
TEMPERATURES = "80_80"
SEED = 0
#: the trajectory columns kept (names of clutch_gym.eval.rollout.TRAJECTORY_COLUMNS)
GOLDEN_COLUMNS = ("time", "omega_e", "omega_c", "x_to", "T_e", "T_fc")
GOLDEN_METRICS = ("engagement_time_s", "upshift_time_s")


def golden_arrays(trajectory: np.ndarray, metrics: dict) -> dict:
    """The arrays stored in the golden file, from a run_episode trajectory and its metrics."""
    from clutch_gym.eval.rollout import TRAJECTORY_COLUMNS

    idx = [TRAJECTORY_COLUMNS.index(name) for name in GOLDEN_COLUMNS]
    out = {"columns": np.array(GOLDEN_COLUMNS), "trajectory": np.asarray(trajectory)[:, idx]}
    for name in GOLDEN_METRICS:
        value = metrics[name]
        out[name] = np.float64(np.nan if value is None else value)
    return out


def run_golden_episode():
    """(trajectory, metrics) of the paper MPC at (80, 80) C on LaunchUpshift-v0."""
    import gymnasium

    import clutch_gym  # noqa: F401  (registers the ids)
    from clutch_gym.baselines.mpc import SwitchedMPC
    from clutch_gym.eval.rollout import run_episode

    ctl = SwitchedMPC(thermal_tcu=False)
    env = gymnasium.make(ENV_ID, temperatures=TEMPERATURES, action_mode=ctl.action_mode,
                         observe_temperature=ctl.observe_temperature)
    try:
        trajectory, info, _ = run_episode(env, ctl, seed=SEED)
    finally:
        env.close()
    return trajectory, info["metrics"]


def main() -> None:
    trajectory, metrics = run_golden_episode()
    arrays = golden_arrays(trajectory, metrics)
    GOLDEN_PATH.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(GOLDEN_PATH, **arrays)
    print(f"wrote {GOLDEN_PATH.relative_to(REPO_ROOT)}: {arrays['trajectory'].shape[0]} rows, "
          + ", ".join(f"{k} = {float(arrays[k])!r}" for k in GOLDEN_METRICS))


if __name__ == "__main__":
    if str(REPO_ROOT) not in sys.path:  # run as a script from anywhere
        sys.path.insert(0, str(REPO_ROOT))
    main()
