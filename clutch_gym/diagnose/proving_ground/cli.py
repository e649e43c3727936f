"""``clutch-gym synth-proving-ground``: write a proving-ground campaign to a folder.

=========================  =================================================================
option                     meaning
=========================  =================================================================
--effect NAME[=SIZE]       conceal an effect (repeatable; size 0..1, default 0.6)
--seed N                   campaign seed (same seed: byte-identical files)
--out DIR                  output folder (required)
--launches / --upshifts    number of each manoeuvre (default 6 / 4)
--no-position-sensor       omit x_to_mm (only the command is logged)
--no-temperature-channels  omit the TCU's theta_cm_C / theta_cs_C estimates
--no-tolerances            exact nominal mass, zero grade, no ECU torque tolerance
--format csv|parquet       file format
--sample-period S          logging period, whole ms (default 0.01)
=========================  =================================================================
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def _effect_arg(text: str):
    from .effects import EFFECTS

    name, _, size = text.partition("=")
    if name not in EFFECTS:
        raise argparse.ArgumentTypeError(
            f"unknown effect {name!r}; choose from: {', '.join(EFFECTS)}")
    try:
        value = float(size) if size else 0.6
    except ValueError:
        raise argparse.ArgumentTypeError(f"effect {name}: size {size!r} is not a number") \
            from None
    lo, hi = EFFECTS[name].size_range
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"effect {name}: size {value} outside [{lo}, {hi}]")
    return (name, value)


def _main(args) -> int:
    from .campaign import synthesize

    t0 = time.perf_counter()
    key = synthesize(args.out, args.effect or [], seed=args.seed, n_launch=args.launches,
                     n_upshift=args.upshifts, position_sensor=not args.no_position_sensor,
                     temperature_channels=not args.no_temperature_channels, fmt=args.format,
                     tolerances=not args.no_tolerances, sample_period_s=args.sample_period)
    desc = ", ".join(f"{e['name']}={e['size']:g} (effect/noise {e['effect_to_noise']:.1f})"
                     for e in key["effects"]) or "none (null case)"
    print(f"synth-proving-ground: {len(key['recordings'])} recordings, seed {key['seed']}, "
          f"effects: {desc}, {time.perf_counter() - t0:.1f} s")
    print(Path(args.out) / "answer_key.json")
    return 0


def add_cli(subparsers) -> None:
    """Register ``synth-proving-ground`` on an argparse subparsers object (handler: ``func``)."""
    from .effects import EFFECTS

    p = subparsers.add_parser(
        "synth-proving-ground",
        help="write a proving-ground campaign: independent synthetic recordings with "
             "concealed effects",
        description="Launches and 1st->2nd upshifts from the proving ground's own truth "
                    "plant, driver, TCU and sensor chain, with optional concealed effects, "
                    "plus a blind answer_key.json. Effects: " + ", ".join(EFFECTS))
    p.add_argument("--effect", action="append", type=_effect_arg, metavar="NAME[=SIZE]",
                   help="effect to conceal (repeatable; size 0..1, default 0.6)")
    p.add_argument("--seed", type=int, default=0,
                   help="campaign seed: the same seed writes the same recordings (default 0)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output folder for the recordings, their TOML sidecars and "
                        "answer_key.json (created if missing)")
    p.add_argument("--launches", type=int, default=6,
                   help="number of launch recordings (default 6)")
    p.add_argument("--upshifts", type=int, default=4,
                   help="number of 1st->2nd upshift recordings (default 4)")
    p.add_argument("--no-position-sensor", action="store_true",
                   help="omit x_to_mm (only the command is recorded)")
    p.add_argument("--no-temperature-channels", action="store_true",
                   help="omit the theta_cm_C / theta_cs_C estimate channels")
    p.add_argument("--no-tolerances", action="store_true",
                   help="exact nominal mass, zero grade and no ECU torque tolerance")
    p.add_argument("--format", choices=("csv", "parquet"), default="csv",
                   help="recording file format (default csv)")
    p.add_argument("--sample-period", type=float, default=0.01, metavar="S",
                   help="logging period in s (whole milliseconds, default 0.01)")
    p.set_defaults(func=_main)
