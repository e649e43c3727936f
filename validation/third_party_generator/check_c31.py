"""Self-excitation check of case c31 (friction_gradient_judder) from its logged CSVs only.

    python check_c31.py [SUITE_DIR]          (default ./suite)

For every launch: the dominant frequency of the logged slip (omega_e - omega_c) over the slip
phase (moving-average high-pass), and the strongest 0.32-s window with the slip, clutch and
engine rotation orders (speed / 2 pi) at that time.  A self-excited judder stays at the
driveline mode (11.4 Hz in 1st for c31) while those orders sweep; a runout judder would follow
an order.  The last 2 s (locked) give the no-judder level for comparison.
"""
import sys
from pathlib import Path

import numpy as np
import pandas as pd

W = 32                                  # window, samples (0.32 s)
F = np.fft.rfftfreq(512, 0.01)


def window_peak(x):
    t = np.arange(len(x))
    x = x - np.polyval(np.polyfit(t, x, 2), t)
    P = np.abs(np.fft.rfft(x * np.hanning(len(x)), 512)) / (len(x) / 4)
    b = (F > 5) & (F < 45)
    k = int(np.argmax(P[b]))
    return float(P[b][k]), float(F[b][k])


def main(suite):
    folder = Path(suite) / "indep3_c31" / "recordings"
    for csv in sorted(folder.glob("run_*.csv")):
        if 'manoeuvre = "launch"' not in csv.with_suffix(".toml").read_text():
            continue
        d = pd.read_csv(csv)
        we, wc, t = d.omega_e_rad_s.to_numpy(), d.omega_c_rad_s.to_numpy(), d.t_s.to_numpy()
        s = we - wc
        idx = np.nonzero((np.abs(s) > 2.5) & (d.gear.to_numpy() > 0) & (wc > 2.0))[0]
        i0, i1 = idx[0], idx[-1]
        x = s[i0:i1 + 1]
        hp = x - np.convolve(np.pad(x, 12, mode="edge"), np.ones(25) / 25, mode="valid")[:len(x)]
        P = np.abs(np.fft.rfft(hp * np.hanning(len(hp)), 2048))
        fr = np.fft.rfftfreq(2048, 0.01)
        b = fr > 5
        wins = [(window_peak(s[a:a + W]), a) for a in range(i0, i1 - W + 1, 4)]
        (amp, f), a = max(wins, key=lambda w: w[0][0])
        o = lambda v: v[a:a + W].mean() / (2 * np.pi)
        locked = max(window_peak(s[-200:][k:k + W])[0] for k in range(0, 200 - W, 8))
        print(f"{csv.stem}: slip-phase dominant {fr[b][np.argmax(P[b])]:.1f} Hz; strongest window "
              f"{amp:.1f} rad/s at {f:.1f} Hz, t = {t[a]:.2f} s (slip order {o(s):.1f} Hz, clutch "
              f"order {o(wc):.1f} Hz, engine order {o(we):.1f} Hz); locked: {locked:.2f} rad/s")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parent / "suite")
