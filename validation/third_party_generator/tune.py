"""Size tuning (run once; the result is FROZEN into gen/cases.py).  Secant on log(e2n) vs
log(size) per effect, the effects grouped in batches by ``gen.cases.batch_of`` as in
make_suite.py: a case appended later (c31) is simulated alone with its twin, exactly as in the
suite, so its e2n here is the one the suite reports.  The original cases share batch 0 (as
before without the null campaigns, or only the ``--only`` ones), so theirs can differ slightly.

    python tune.py [ITERS] [--only N,N,...]     (N: 1-based case numbers; default all)"""
import json, sys, time
import numpy as np
from gen.nominal import Nominal
from gen.effects import CATALOGUE
from gen.campaign import draw_campaign, simulate_batched, log_campaign, effect_to_noise
from gen.cases import CASES, START, INVERSE, batch_of, case_seed


def gains(c, effs):
    ge, gc = np.ones(c["n"]), np.ones(c["n"])
    for e, s in effs:
        p = e.params(s)
        ge, gc = ge * p.get("gain_e", 1.0), gc * p.get("gain_c", 1.0)
    return ge, gc


def e2n_all(nom, sizes, twins=None):
    idx = sorted(sizes)
    camps = {i: draw_campaign(case_seed(i), nom) for i in idx}
    jobs = [(camps[i], [(CATALOGUE[CASES[i][0]], sizes[i])]) for i in idx]
    keys = [batch_of(i) for i in idx]
    if twins is None:
        jobs += [(camps[i], []) for i in idx]
        keys += keys
    recs = simulate_batched(nom, jobs, keys)
    logs = [log_campaign(c, r, *gains(c, e)) for (c, e), r in zip(jobs, recs)]
    if twins is None:
        twins = dict(zip(idx, logs[len(idx):]))
    return {i: effect_to_noise(logs[k], twins[i])[0] for k, i in enumerate(idx)}, twins


def main(iters=4, only=None):
    nom = Nominal()
    sizes = {i: START[c[0]] for i, c in enumerate(CASES)
             if c[0] is not None and (only is None or i + 1 in only)}
    hist = {i: [] for i in sizes}
    twins = None
    for it in range(iters):
        t = time.time()
        e2n, twins = e2n_all(nom, sizes, twins)
        for i in sizes:
            hist[i].append((sizes[i], e2n[i]))
            tgt = CASES[i][2]
            if len(hist[i]) >= 2 and hist[i][-1][0] != hist[i][-2][0]:
                (s0, y0), (s1, y1) = hist[i][-2], hist[i][-1]
                b = np.log(y1 / y0) / np.log(abs(s1) / abs(s0))
                b = b if np.isfinite(b) and abs(b) > 0.2 else (-1.0 if CASES[i][0] in INVERSE else 1.0)
            else:
                b = -1.0 if CASES[i][0] in INVERSE else 1.0
            if abs(np.log(e2n[i] / tgt)) > np.log(1.08):
                fac = np.clip((tgt / e2n[i]) ** (1.0 / b), 0.25, 4.0)
                sizes[i] = float(sizes[i] * fac)
        print(f"iter {it} ({time.time() - t:.0f} s)")
        for i in sorted(hist):
            print(f"  {i:2d} {CASES[i][0]:32s} size {hist[i][-1][0]:.5g} e2n {hist[i][-1][1]:.2f} "
                  f"(target {CASES[i][2]}) -> next {sizes[i]:.5g}")
        sys.stdout.flush()
    best = {}
    for i in hist:   # the tried size closest to target (log distance)
        best[i] = min(hist[i], key=lambda p: abs(np.log(p[1] / CASES[i][2])))
    json.dump({CASES[i][0]: {"size": float(f"{best[i][0]:.3g}"), "e2n": best[i][1]} for i in best},
              open("tuned_sizes.json", "w"), indent=1)
    print(json.dumps({CASES[i][0]: float(f"{best[i][0]:.3g}") for i in best}, indent=1))


if __name__ == "__main__":
    args = sys.argv[1:]
    only = None
    if "--only" in args:
        k = args.index("--only")
        only = {int(x) for x in args[k + 1].split(",")}
        del args[k:k + 2]
    main(int(args[0]) if args else 4, only)
