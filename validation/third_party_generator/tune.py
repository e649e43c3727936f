"""Size tuning (run once; the result is FROZEN into gen/cases.py).  Secant on log(e2n) vs
log(size) per effect, every effect of the suite in one vectorised batch per iteration."""
import json, sys, time
import numpy as np
from gen.nominal import Nominal
from gen.effects import CATALOGUE
from gen.campaign import draw_campaign, simulate_campaigns, log_campaign, effect_to_noise
from gen.cases import CASES, START, INVERSE, case_seed


def gains(c, effs):
    ge, gc = np.ones(c["n"]), np.ones(c["n"])
    for e, s in effs:
        p = e.params(s)
        ge, gc = ge * p.get("gain_e", 1.0), gc * p.get("gain_c", 1.0)
    return ge, gc


def e2n_all(nom, sizes, twins=None):
    idx = [i for i, c in enumerate(CASES) if c[0] is not None]
    camps = {i: draw_campaign(case_seed(i), nom) for i in idx}
    jobs = [(camps[i], [(CATALOGUE[CASES[i][0]], sizes[i])]) for i in idx]
    if twins is None:
        jobs += [(camps[i], []) for i in idx]
    recs, _ = simulate_campaigns(nom, jobs)
    logs = [log_campaign(c, r, *gains(c, e)) for (c, e), r in zip(jobs, recs)]
    if twins is None:
        twins = dict(zip(idx, logs[len(idx):]))
    return {i: effect_to_noise(logs[k], twins[i])[0] for k, i in enumerate(idx)}, twins


def main(iters=4):
    nom = Nominal()
    sizes = {i: START[c[0]] for i, c in enumerate(CASES) if c[0] is not None}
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
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 4)
