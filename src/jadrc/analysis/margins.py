"""Margins and peaks of one loop from its frequency response (float64, on the host):
:func:`loop_measures` reads the gain, phase and delay margins at every crossover and the
peaks of ``|S|``, ``|T|`` and ``|C S|``, refined around the grid's maximum
(:func:`refined_peak`).  Used by :func:`jadrc.analysis.loop_analysis` and by the MIMO loop
analysis (:mod:`jadrc.analysis.mimo`)."""

from __future__ import annotations

import numpy as np

__all__ = ["MEASURES", "loop_measures", "refined_peak"]

#: what :func:`loop_measures` computes: the margins (gain, phase and delay, with their
#: crossovers; from ``L``), the peaks of ``|S|``, ``|T|`` and ``|C S|``, the bandwidth (from
#: ``|T|``)
MEASURES = ("margins", "Ms", "Mt", "noise", "bandwidth")


def loop_measures(omega, L, L_of, S_of, T_of, CS_of, absS, absT, absCS,
                  want=MEASURES) -> dict:
    """Margins and peaks of one loop from its frequency response: ``L`` (``L_of(w)``,
    vectorized) on the grid ``omega``, and ``|S|``, ``|T|``, ``|C S|`` there with their callables
    (for refinement).  Crossovers are refined by a 16-point log bisection and a secant step,
    peaks by two 33-point rounds around the grid's argmax.  Returns ``{gain_margin,
    phase_margin, delay_margin, wgc, wpc, Ms, Mt, noise, bandwidth}``: only those of ``want``
    (names of :data:`MEASURES`; the inputs that only the others read may be None), each the
    same value as when all are computed."""
    bad = set(want) - set(MEASURES)
    if bad:
        raise ValueError(f"loop_measures: unknown measures {sorted(bad)}; known: {MEASURES}")
    out = {}
    if "margins" in want:
        out.update(_margins(omega, L, L_of))
    for name, g, values in (("Ms", S_of, absS), ("Mt", T_of, absT), ("noise", CS_of, absCS)):
        if name in want:
            out[name] = refined_peak(g, values, omega)
    if "bandwidth" in want:
        below = np.flatnonzero(absT < 1 / np.sqrt(2))
        out["bandwidth"] = float(omega[below[0]]) if below.size else np.inf
    return out


def _refine(f, omega, i):
    """The zero of ``f`` (vectorized) between ``omega[i]`` and ``omega[i + 1]``: four rounds of
    a 16-point log grid (bracket / 65536), then a secant step."""
    a, b = omega[i], omega[i + 1]
    for _ in range(4):
        w = np.geomspace(a, b, 17)
        sg = np.sign(f(w))
        k = np.flatnonzero(sg[:-1] * sg[1:] <= 0)
        k = int(k[0]) if k.size else 0
        a, b = w[k], w[k + 1]
    fa, fb = float(f(np.array([a]))[0]), float(f(np.array([b]))[0])
    return a - fa * (b - a) / (fb - fa) if fb != fa else np.sqrt(a * b)


def _margins(omega, L, L_of) -> dict:
    """The gain, phase and delay margins of the loop ``L`` on ``omega`` (see loop_measures)."""
    mag = np.abs(L)
    gc = np.flatnonzero((mag[:-1] - 1) * (mag[1:] - 1) <= 0)
    if gc.size:
        # every gain crossover counts: a delayed-input ESO's loop can rise above |L| = 1 again
        # near its resonance, with L close to +1 there; the last crossover alone read such a
        # loop (Ms 1.59, PM 58 deg at its first crossover) as PM -175 deg, delay margin 0.
        # As python-control: each crossover's 180 + arg L in [-180, 180), the one smallest in
        # magnitude; the delay margin is the smallest phase lag that takes a crossover to -1,
        # over its frequency (0 where the phase margin is not positive).
        ws = np.array([_refine(lambda w: np.abs(L_of(w)) - 1, omega, i) for i in gc])
        ang = np.degrees(np.angle(L_of(ws)))
        pms = np.mod(ang, 360.0) - 180.0
        j = int(np.argmin(np.abs(pms)))
        wgc, pm = float(ws[j]), float(pms[j])
        lag = np.radians(np.mod(ang + 180.0, 360.0)) / ws
        delay_margin = float(np.min(lag)) if pm > 0 else 0.0
    else:
        wgc, pm, delay_margin = np.nan, np.inf, np.inf
    im = np.imag(L)
    pc = np.flatnonzero((im[:-1] * im[1:] <= 0) & (np.real(L[:-1]) < 0))
    if pc.size:
        wpcs = [_refine(lambda w: np.imag(L_of(w)), omega, i) for i in pc]
        gms = [1.0 / abs(L_of(np.array([w]))[0]) for w in wpcs]
        j = int(np.argmin(gms))
        gm, wpc = gms[j], wpcs[j]
    else:
        gm, wpc = np.inf, np.nan
    return {"gain_margin": float(gm), "phase_margin": float(pm),
            "delay_margin": float(delay_margin), "wgc": float(wgc), "wpc": float(wpc)}


def refined_peak(g, values, omega) -> float:
    """The maximum of ``|g(w)|`` (``g`` vectorized) given its ``values`` on the grid ``omega``,
    refined around the grid's argmax (two 33-point rounds)."""
    k = int(np.argmax(values))
    a, b = omega[max(k - 1, 0)], omega[min(k + 1, omega.size - 1)]
    best = float(values[k])
    for _ in range(2):
        w = np.geomspace(a, b, 33)
        v = np.abs(g(w))
        j = int(np.argmax(v))
        best = max(best, float(v[j]))
        a, b = w[max(j - 1, 0)], w[min(j + 1, w.size - 1)]
    return best
