"""Regenerate docs/data/step_test.csv: a simulated open-loop step test of a process the tools
do not know, G(s) = 1.5 e^(-2.3 s) / ((8 s + 1)(3 s + 1)) (time in s), sampled at 5 Hz for
150 s, as a logger would record it:

* the valve is at 40 % and is moved to 55 % over 2 s (a ramp, not a clean step) at t = 10 s,
  with 0.1 % actuator jitter, then to 50 % at t = 90 s;
* the level starts at rest at 62.0 % and carries white measurement noise of 0.2 % (about
  1 % of the response);
* columns: time (s), valve (%), level (%), with a comment line and a header.

The response is computed by scipy's lsim on a grid 50 times finer than the samples (the input
held between samples), independent of jadrc's own simulation and identification code.
"""

from pathlib import Path

import numpy as np
from scipy import signal

K, T1, T2, L = 1.5, 8.0, 3.0, 2.3
DT, T_END = 0.2, 150.0


def main():
    rng = np.random.default_rng(2026)
    t = np.arange(0.0, T_END, DT)
    u = 40.0 + 15.0 * np.clip((t - 10.0) / 2.0, 0.0, 1.0) - np.where(t >= 90.0, 5.0, 0.0)
    u = u + 0.1 * rng.standard_normal(t.size)
    fine = 50
    tf = np.arange(0.0, t[-1] + DT / 2, DT / fine)
    k = np.floor((tf - L) / DT + 1e-9).astype(int)
    uf = np.where(k >= 0, u[np.clip(k, 0, t.size - 1)], u[0]) - u[0]
    _, yf, _ = signal.lsim(([K], np.polymul([T1, 1.0], [T2, 1.0])), uf, tf)
    y = 62.0 + yf[::fine][: t.size] + 0.2 * rng.standard_normal(t.size)
    out = Path(__file__).with_name("step_test.csv")
    rows = "".join(f"{a:.1f},{b:.3f},{c:.3f}\n" for a, b, c in zip(t, u, y))
    out.write_text("# simulated step test, see make_step_test.py (truth: K 1.5, T 8 s and 3 s, "
                   "dead time 2.3 s)\ntime,valve,level\n" + rows)
    print(f"wrote {out} ({t.size} samples)")


if __name__ == "__main__":
    main()
