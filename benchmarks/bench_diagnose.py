"""Diagnosis runtime on a 10-recording x 10 s test drive, against a reference in the same run.

Target (issue 5): a 10-recording x 10 s diagnosis in <= 60 s on 2 cores. The machines are
shared and noisy, so the script also times a fixed reference workload -- one nominal replay of
every recording, the unit the fitting loop repeats -- and prints the diagnosis time in
replays, which does not drift with the machine's load the way seconds do.

    python benchmarks/bench_diagnose.py [--reps 3] [--effect fade_exponential=0.6]
                                        [--generator synth|proving_ground]

Both generators' cases carry per-run tolerances (mass, grade, ECU bias), so the timing
includes the per-run nuisance estimation.

Long recordings (issue 11; target: a 10^6-row test-day log in <= 5 min on 2 cores and
<= 1 GB peak memory):

    python benchmarks/bench_diagnose.py --long [--rows 100000 1000000] [--format csv]

builds a test-day log of each size (``clutch_gym.diagnose.synth.long``: launches and
upshifts with idling between, ~1 manoeuvre per 48 s) and diagnoses each in a fresh child
process, printing its wall time and peak resident memory (that process's own high-water
mark, ``VmHWM``), beside a 10-recording campaign diagnosed the same way as the reference.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from clutch_gym.diagnose import diagnose
from clutch_gym.diagnose.characterise import characterise
from clutch_gym.diagnose.data import prepare
from clutch_gym.diagnose.synth import synthesize
from clutch_gym.recordings import read_folder

# The child reports its own peak: VmHWM is the high-water mark of its own address space,
# which starts fresh at exec; ru_maxrss (wait4) would also count the parent's peak at fork,
# and the parent held the whole log while building it.
_CHILD = ("import sys, json, resource; from clutch_gym.diagnose import diagnose; "
          "r = diagnose(sys.argv[1], sys.argv[2], progress=False, plots=True); "
          "hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')]; "
          "peak = int(hwm[0].split()[1]) if hwm else "
          "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; "
          "print(json.dumps({'verdict': r['verdict'], 'long': r['recordings']['long'], "
          "'peak_kib': peak, "
          "'n': len(r['recordings']['train']) + len(r['recordings']['heldout'])}))")


def _child(rec_dir: Path, out_dir: Path) -> tuple[float, float, dict]:
    """Diagnose in a fresh process: (wall s, its peak RSS MiB, summary)."""
    import json

    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _CHILD, str(rec_dir), str(out_dir)],
                          stdout=subprocess.PIPE, check=False)
    wall = time.perf_counter() - t0
    if done.returncode:
        raise SystemExit(f"diagnosis of {rec_dir} failed (exit {done.returncode})")
    summary = json.loads(done.stdout.decode().strip().splitlines()[-1])
    return wall, summary["peak_kib"] / 1024.0, summary


def long_main(args) -> None:
    from clutch_gym.diagnose.synth.long import long_drive

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ref = tmp / "campaign"
        synthesize(ref, effects=(), seed=7, n_launch=6, n_upshift=4)
        _child(ref, tmp / "warm")                 # numba's on-disk cache, the page cache
        wall, rss, _ = _child(ref, tmp / "ref_out")
        print(f"reference: 10-recording campaign (~8 s each): {wall:6.1f} s, "
              f"peak RSS {rss:6.0f} MiB")
        for rows in args.rows:
            folder = tmp / f"day{rows}"
            t0 = time.perf_counter()
            path = long_drive(folder / f"day.{args.format}", rows, seed=3, n_launch=12,
                              n_upshift=12, idle_s=40.0)
            build = time.perf_counter() - t0
            size = path.stat().st_size / 2 ** 20
            wall_l, rss_l, summary = _child(folder, tmp / f"out{rows}")
            info = summary["long"].get("day", {})
            print(f"{rows:>8} rows ({args.format}, {size:.0f} MiB, built in {build:.0f} s): "
                  f"{wall_l:6.1f} s, peak RSS {rss_l:6.0f} MiB; {info.get('events', 0)} events, "
                  f"{info.get('used_samples', 0)} of {info.get('event_samples', 0)} event "
                  f"samples used in {summary['n']} pieces; verdict {summary['verdict']} "
                  f"(target <= 300 s, <= 1024 MiB at 10^6 rows on 2 cores)")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--long", action="store_true",
                        help="time and peak memory of test-day logs (see the docstring)")
    parser.add_argument("--rows", type=int, nargs="+", default=[100_000, 1_000_000])
    parser.add_argument("--format", choices=("csv", "parquet"), default="csv")
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--effect", default=None,
                        help="concealed effect NAME=SIZE, or 'none' (default: a fade of "
                             "the chosen generator at 0.6)")
    parser.add_argument("--generator", choices=("synth", "proving_ground"), default="synth")
    args = parser.parse_args(argv)
    if args.long:
        return long_main(args)
    if args.effect is None:
        args.effect = ("fade_exponential=0.6" if args.generator == "synth"
                       else "fade_logistic=0.6")
    effects = () if args.effect == "none" else (
        (args.effect.split("=")[0], float(args.effect.split("=")[1])),)
    with tempfile.TemporaryDirectory() as tmp:
        rec_dir = Path(tmp) / "rec"
        if args.generator == "synth":
            synthesize(rec_dir, effects=effects, seed=7, n_launch=6, n_upshift=4,
                       tolerances=True)
        else:
            from clutch_gym.diagnose.proving_ground import synthesize as synthesize_pg

            synthesize_pg(rec_dir, effects=effects, seed=7, n_launch=6, n_upshift=4)
        recordings, _ = read_folder(rec_dir)
        durations = [r.duration_s for r in recordings]
        recs = [prepare(r) for r in recordings]
        diagnose(rec_dir, Path(tmp) / "warm", progress=False, plots=False)  # compile
        times, replays, char_replays = [], [], []
        for rep in range(args.reps):
            t0 = time.perf_counter()
            for _ in range(20):
                for d in recs:
                    d.run(d.pv, d.cv)
            replay_s = (time.perf_counter() - t0) / 20
            t0 = time.perf_counter()
            result = diagnose(rec_dir, Path(tmp) / f"out{rep}", progress=False, plots=True)
            times.append(time.perf_counter() - t0)
            replays.append(times[-1] / replay_s)
            # the out-of-library characterisation alone, on the nominal model's residuals
            # (it runs once per diagnosis, twice when a stand-in is withdrawn)
            outs = [d.run(d.pv, d.cv) for d in recs]
            res = [d.residuals(o) for d, o in zip(recs, outs, strict=True)]
            t0 = time.perf_counter()
            characterise(recs, outs, res)
            char_replays.append((time.perf_counter() - t0) / replay_s)
    print(f"{len(recordings)} recordings, {np.mean(durations):.1f} s each on average "
          f"({sum(r.n for r in recordings)} samples); {args.generator}, effect {args.effect}; "
          f"verdict {result['verdict']}, accepted "
          f"{[a['module'] for a in result['accepted']]}")
    print(f"diagnosis wall time: median {np.median(times):.1f} s [{min(times):.1f} - "
          f"{max(times):.1f}] over {args.reps} runs (target <= 60 s on 2 cores)")
    print(f"in nominal replays of all recordings (reference measured in the same run): "
          f"median {np.median(replays):.0f} [{min(replays):.0f} - {max(replays):.0f}]")
    print(f"characterisation of the nominal residuals (out-of-library candidates): median "
          f"{np.median(char_replays):.1f} replays (the whole diagnosis: the line above)")


if __name__ == "__main__":
    main()
