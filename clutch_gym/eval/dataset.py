"""Offline datasets: controllers' episodes recorded as Minari datasets (issue 12).

    clutch-gym dataset --controllers mpc_paper,mpc_thermal,pi --episodes 100 \\
        --temperatures random --out datasets/ [--manoeuvre launch_upshift] [--seed 0]

One dataset per controller, id ``clutch_gym/<manoeuvre>/<controller>-v0``, written under
``--out`` (Minari's ``MINARI_DATASETS_PATH`` for the run): observations, actions, rewards,
terminations, truncations and the env's infos (every key of ``clutch_gym.envs.core.INFO_KEYS``
at reset and every step), with the env spec so ``recover_environment()`` rebuilds the env.
Episode k is seeded ``seed + k`` for the env and the controller. Read them back with

    MINARI_DATASETS_PATH=datasets python -c "import minari; \\
        d = minari.load_dataset('clutch_gym/launch_upshift/mpc_paper-v0'); print(d.total_steps)"
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
from pathlib import Path

from clutch_gym.files import temporary_dir

MANOEUVRE_ENV = {"launch": "ClutchGym/Launch-v0", "upshift": "ClutchGym/Upshift-v0",
                 "launch_upshift": "ClutchGym/LaunchUpshift-v0"}


class DatasetError(ValueError):
    """A dataset cannot be written as asked (the message says which and why)."""


def dataset_id(manoeuvre: str, controller: str) -> str:
    return f"clutch_gym/{manoeuvre}/{controller}-v0"


@contextlib.contextmanager
def datasets_path(root: Path):
    """``MINARI_DATASETS_PATH`` set to ``root`` inside the block (restored after)."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def record(out, controller: str, episodes: int, manoeuvre: str = "launch_upshift",
           temperatures="random", seed: int = 0, params=None, progress: bool = True,
           max_episode_steps: int | None = None):
    """Record ``episodes`` episodes of the registered ``controller`` into the Minari dataset
    :func:`dataset_id` under folder ``out``; returns the MinariDataset."""
    import gymnasium as gym
    from minari import DataCollector
    from tqdm import tqdm

    import clutch_gym  # noqa: F401  (registers the environments)
    from clutch_gym.baselines import registry

    if manoeuvre not in MANOEUVRE_ENV:
        raise DatasetError(f"--manoeuvre {manoeuvre!r}: use one of {', '.join(MANOEUVRE_ENV)}")
    if controller not in registry.CONTROLLERS:
        raise DatasetError(f"--controllers: unknown controller {controller!r}; known: "
                           f"{', '.join(registry.CONTROLLERS)}")
    if episodes < 1:
        raise DatasetError(f"--episodes must be >= 1, got {episodes}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"--out {out}: exists and is a file, not a folder")
    ds_id = dataset_id(manoeuvre, controller)
    target = out.joinpath(*ds_id.split("/"))
    if target.exists():
        raise DatasetError(f"--out {out}: dataset {ds_id} already exists ({target}); remove it "
                           f"or choose another --out")
    ctl = registry.make(controller, params)
    kwargs = {"temperatures": temperatures, "action_mode": ctl.action_mode,
              "observe_temperature": ctl.observe_temperature}
    if params is not None:
        kwargs["params"] = params
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    env = DataCollector(gym.make(MANOEUVRE_ENV[manoeuvre], **kwargs), record_infos=True)
    out.mkdir(parents=True, exist_ok=True)
    # Minari writes its dataset files one by one: build it under a temporary root beside
    # the target and rename the finished folder into place, so a kill leaves no half dataset
    staging = temporary_dir(out / f"{controller}-{manoeuvre}")
    with datasets_path(staging):
        for k in tqdm(range(episodes), desc=f"dataset {ds_id}", unit="episode",
                      disable=not progress):
            obs, info = env.reset(seed=seed + k)
            ctl.reset(seed + k)
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(ctl.act(obs, info))
                done = terminated or truncated
        env.create_dataset(
            dataset_id=ds_id, algorithm_name=getattr(ctl, "name", controller),
            author="clutch-gym",
            description=f"{controller} on {MANOEUVRE_ENV[manoeuvre]}, temperatures "
                        f"{temperatures}, {episodes} episodes seeded {seed}..{seed + episodes - 1}"
                        f"; infos: clutch_gym.envs.core.INFO_KEYS")
    env.close()
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.rename(staging.joinpath(*ds_id.split("/")), target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    with datasets_path(out):
        import minari

        return minari.load_dataset(ds_id)


def main(argv=None) -> int:
    from clutch_gym.baselines import registry
    from clutch_gym.cli import Parser  # one-line usage errors, exit 2

    parser = Parser(prog="clutch-gym dataset",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--controllers", default="mpc_paper,mpc_thermal,pi",
                        help=f"comma-separated controllers, one dataset each "
                             f"({', '.join(registry.CONTROLLERS)}; default %(default)s)")
    parser.add_argument("--episodes", type=int, default=10,
                        help="episodes per controller (default 10)")
    parser.add_argument("--manoeuvre", choices=tuple(MANOEUVRE_ENV), default="launch_upshift",
                        help="the environment recorded (default launch_upshift)")
    parser.add_argument("--temperatures", default="random",
                        help="the env's temperatures: random (default), a paper pair such "
                             "as 144_110, ...")
    parser.add_argument("--seed", type=int, default=0,
                        help="episode k is seeded SEED + k (default 0)")
    parser.add_argument("--params", help="parameter file (TOML); default parameters if omitted")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="datasets root (MINARI_DATASETS_PATH): each dataset goes to "
                             "DIR/clutch_gym/<manoeuvre>/<controller>-v0")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    unknown = [c for c in names if c not in registry.CONTROLLERS]
    if unknown or not names:
        raise DatasetError(f"--controllers: unknown controller(s) {unknown or names}; known: "
                           f"{', '.join(registry.CONTROLLERS)}")
    params = None
    if args.params:
        from clutch_gym.params import load_params

        params = load_params(args.params)
    for name in names:
        ds = record(args.out, name, args.episodes, args.manoeuvre, args.temperatures,
                    args.seed, params, progress=not args.quiet)
        print(f"wrote {dataset_id(args.manoeuvre, name)}: {ds.total_episodes} episodes, "
              f"{ds.total_steps} steps", file=sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
