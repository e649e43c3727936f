"""A false-alarm battery on the third-party generator: N null campaigns (per-run tolerances,
a campaign ECU bias, its logger's sensor chain; every third without a position sensor, every
fourth without temperature channels) on seeds 7000 + 31 i, which its suite does not use,
written in the external-suite shape.

    python validation/third_party_nulls.py DIR [N]      # default N = 12
    clutch-gym evaluate-diagnosis --cases DIR --out OUT
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

GENERATOR = Path(__file__).resolve().parent / "third_party_generator"


def main(out: Path, n: int) -> None:
    sys.path.insert(0, str(GENERATOR))
    import make_suite
    from gen.campaign import (
        draw_campaign,
        effect_to_noise,
        log_campaign,
        noise_description,
        simulate_campaigns,
        write_recordings,
    )
    from gen.nominal import Nominal

    nominal = Nominal()
    campaigns = [draw_campaign(7000 + 31 * i, nominal) for i in range(n)]
    runs, _ = simulate_campaigns(nominal, [(c, []) for c in campaigns])
    suite = []
    for i, (campaign, run) in enumerate(zip(campaigns, runs, strict=True)):
        logged = log_campaign(campaign, run, *make_suite.gains(campaign, []))
        case_id = f"tpnull_{i:02d}"
        write_recordings(out / case_id / "recordings", campaign, logged, nominal,
                         omit_x=i % 3 == 0, omit_temps=i % 4 == 3)
        key = {"generator": "indep3", "seed": int(campaign["seed"]), "tolerances": True,
               "ecu_torque_gain": round(campaign["gain"], 6), "effects": [],
               "total_effect_to_noise": 0.0,
               "noise": noise_description(effect_to_noise(logged, logged)[1])}
        (out / case_id / "answer_key.json").write_text(json.dumps(key, indent=1))
        suite.append({"case_id": case_id, "kind": "null", "dir": f"{case_id}/recordings"})
    (out / "suite.json").write_text(json.dumps(suite, indent=1))
    print(f"wrote {n} null campaigns to {out}")


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    main(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) == 3 else 12)
