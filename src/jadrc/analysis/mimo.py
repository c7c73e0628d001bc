"""Linear analysis of a disturbance-decoupling (DDC) loop over a square MIMO plant.

The sampled-data loop: the plant ZOH-discretized element by element, ``P_ij(z)`` with its dead
time as ``z^-m_ij`` (whole samples, the delay line the simulation steps), and loop ``i`` of the
:class:`~jadrc.control.DDC` as the SISO controller ``u_pi(i) = -C_i(z) y_i``
(:func:`~jadrc.analysis.controller_polynomials`, reference zero, limits inactive).  With the
controller matrix ``K`` (``K[pi(i), i] = C_i``) and ``L = P K``:

* **multivariable**: the peaks over frequency of the largest singular value of the output
  sensitivity ``S = (I + P K)^-1`` (``ms``), of ``T = I - S`` (``mt``) and of ``K S`` (noise at
  the outputs to the controls, ``noise_gain``); closed-loop stability from the eigenvalues of the
  closed loop's state matrix (the plant's element states and delay lines, every controller's
  states).  ``sigma_max(S)`` depends on the outputs' units (a column whose outputs are a mole
  fraction and a temperature reads a peak of 20 on loops whose own Ms is 1.3), so ``ms_scaled``
  and ``mt_scaled`` are the peaks of ``sigma_max(D S D^-1)`` and ``sigma_max(D T D^-1)`` with
  ``D(w)`` the diagonal Perron scaling of ``|S(w)|`` (``|T(w)|``), or ``D = I`` where that is
  smaller: an upper bound on the smallest peak over diagonal output scalings (the mu bound for
  diagonal perturbations), at most the unscaled peak and the same in any units.  The
  constraints and reports use these;
* **per loop** (loop at a time, the other loops closed): loop ``i`` broken at its control,
  ``l_i = C_i [(I + P K')^-1 P]_(i, pi(i))`` with ``K'`` the controller without loop ``i``;
  its Ms, Mt, gain, phase and delay margins (:func:`~jadrc.analysis.margins.loop_measures`).

Plants: :class:`~jadrc.plants.WoodBerry` (its ``K``, ``T`` and dead times),
:class:`~jadrc.plants.ProcessMatrix` (its elements and dead times) and MIMO
:class:`~jadrc.plants.LTIPlant` (``A``, ``B``, ``C``); every number in float64 on the host.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["MIMOLoopAnalysis", "ddc_loop_analysis", "plant_elements", "worst_case", "report"]


@dataclass(frozen=True)
class MIMOLoopAnalysis:
    """See the module.  ``loops``: per loop ``{ms, mt, noise_gain, gain_margin, phase_margin,
    delay_margin, w_gain_crossover}``."""

    stable: bool
    radius: float  # the largest closed-loop pole modulus
    ms: float  # peak of sigma_max(S)
    mt: float  # peak of sigma_max(T)
    ms_scaled: float  # peak of sigma_max(D S D^-1), D the Perron scaling (see the module)
    mt_scaled: float
    noise_gain: float  # peak of sigma_max(K S)
    loops: list
    omega: np.ndarray = field(repr=False)
    sigma_s: np.ndarray = field(repr=False)  # sigma_max(S) on omega


def _zoh_siso(A, b, c, dt):
    """``(Ad, bd, c)`` of one element, exact ZOH."""
    from ..control._linear import zoh

    Ad, Bd = zoh(np.asarray(A, float), np.asarray(b, float).reshape(-1, 1), dt)
    return Ad, Bd.reshape(-1), np.asarray(c, float).reshape(-1)


def plant_elements(plant, dt):
    """The ZOH elements of a square MIMO plant: ``elems[i][j] = (Ad, bd, c, m)`` (state
    matrix, input vector, output vector, dead time in samples) of ``u_j -> y_i``."""
    from ..plants import LTIPlant, ProcessMatrix, WoodBerry

    if isinstance(plant, ProcessMatrix):
        if plant.dt is not None and abs(plant.dt - dt) > 1e-12 * dt:
            raise ValueError(f"the plant's delay lines run at dt={plant.dt}, the loop at {dt}")
        if plant.n_inputs != plant.n_outputs:
            raise ValueError(f"a DDC loop needs a square plant; this one has {plant.n_inputs} "
                             f"inputs and {plant.n_outputs} outputs")
        return [[(*_zoh_siso(*plant.element_lti(i, j), dt), int(plant.delay_steps[i][j]))
                 for j in range(plant.n_inputs)] for i in range(plant.n_outputs)]
    if isinstance(plant, WoodBerry):
        K, T = (np.asarray(a, float) for a in plant.gains_and_time_constants())
        if plant.dt is not None and abs(plant.dt - dt) > 1e-12 * dt:
            raise ValueError(f"the plant's delay lines run at dt={plant.dt}, the loop at {dt}")
        return [[(*_zoh_siso([[-1.0 / T[i, j]]], [K[i, j] / T[i, j]], [1.0], dt),
                  int(plant.delay_steps[i][j])) for j in range(2)] for i in range(2)]
    if isinstance(plant, LTIPlant):
        A, B, C = (np.asarray(getattr(plant, k), float) for k in "ABC")
        m = B.shape[1]
        if C.shape[0] != m:
            raise ValueError(f"a DDC loop needs a square plant; this one has {m} inputs and "
                             f"{C.shape[0]} outputs")
        return [[(*_zoh_siso(A, B[:, j], C[i], dt), 0) for j in range(m)] for i in range(m)]
    raise ValueError(f"MIMO linear analysis covers WoodBerry, ProcessMatrix and LTIPlant "
                     f"plants, not {type(plant).__name__}")


def _element_tf(el):
    """``(num, den, m)`` of an element (``c (zI - A)^-1 b = det(zI - A + b c) / det(zI - A) -
    1``), or the element itself where its order makes polynomials ill-conditioned (> 4)."""
    Ad, bd, c, m = el
    if Ad.shape[0] > 4:
        return el
    den = np.poly(Ad)
    return np.poly(Ad - np.outer(bd, c)) - den, den, m


def _element_response(el, z):
    """``c (zI - Ad)^-1 bd z^-m`` on the points ``z`` (``el`` an element or its
    :func:`_element_tf`)."""
    if len(el) == 3:
        num, den, m = el
        return np.polyval(num, z) / np.polyval(den, z) * z ** (-m)
    Ad, bd, c, m = el
    if Ad.shape[0] <= 4:
        return _element_response(_element_tf(el), z)
    n = Ad.shape[0]
    zi = z[:, None, None] * np.eye(n)[None] - Ad[None]
    x = np.linalg.solve(zi, np.broadcast_to(bd, (z.size, n))[..., None])[..., 0]
    return (x @ c) * z ** (-m)


def _ss(num, den):
    """The controller canonical realization ``(A, B, C, D)`` of ``num(z) / den(z)`` (proper;
    scipy.signal.tf2ss's form, without importing scipy.signal)."""
    num, den = np.trim_zeros(np.asarray(num, float), "f"), np.trim_zeros(np.asarray(den, float),
                                                                        "f")
    if num.size > den.size:
        raise ValueError("an improper controller has no state-space realization")
    num = np.concatenate([np.zeros(den.size - num.size), num]) / den[0]
    den = den / den[0]
    n = den.size - 1
    D = float(num[0])
    if n == 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), D
    A = np.zeros((n, n))
    A[0] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = (num[1:] - den[1:] * D).reshape(1, n)
    return A, B, C, D


def _plant_ss(plant, elems, dt):
    """``(Ap, Bp, Cp)`` of the sampled plant: an LTIPlant's ZOH as one system (its own modes,
    once); a WoodBerry or ProcessMatrix element by element, each fed by a shared delay line per
    input (its own structure: the element states and the lines of whole samples)."""
    from ..control._linear import zoh
    from ..plants import LTIPlant

    if isinstance(plant, LTIPlant):
        A, B, C = (np.asarray(getattr(plant, k), float) for k in "ABC")
        Ad, Bd = zoh(A, B, dt)
        return Ad, Bd, C
    m = len(elems)
    lines = [max(elems[i][j][3] for i in range(m)) for j in range(m)]
    blocks, n = [], 0
    for i in range(m):
        for j in range(m):
            blocks.append((i, j, n))
            n += elems[i][j][0].shape[0]
    offs = []
    for j in range(m):
        offs.append(n)
        n += lines[j]
    Ap = np.zeros((n, n))
    Bp = np.zeros((n, m))
    Cp = np.zeros((m, n))
    for i, j, o in blocks:
        Ad, bd, c, d = elems[i][j]
        k = Ad.shape[0]
        Ap[o:o + k, o:o + k] = Ad
        if d == 0:
            Bp[o:o + k, j] = bd
        else:  # the element reads u_j(k - d): position lines[j] - d of the line
            Ap[o:o + k, offs[j] + lines[j] - d] = bd
        Cp[i, o:o + k] = c
    for j in range(m):  # the delay lines: [u(k-L), ..., u(k-1)] shifted, u(k) enters last
        L, o = lines[j], offs[j]
        for r in range(L - 1):
            Ap[o + r, o + r + 1] = 1.0
        if L:
            Bp[o + L - 1, j] = 1.0
    return Ap, Bp, Cp


def _closed_loop_radius(plant, elems, ctrls, pairing, dt):
    """The largest pole modulus of the closed loop ``u = -K y`` from state space (the sampled
    plant of :func:`_plant_ss`, each controller realized)."""
    m = len(elems)
    Ap, Bp, Cp = _plant_ss(plant, elems, dt)
    real = [_ss(nc, dc) for nc, dc in ctrls]
    n_c = sum(r[0].shape[0] for r in real)
    Ac = np.zeros((n_c, n_c))
    Bc = np.zeros((n_c, m))
    Cc = np.zeros((m, n_c))
    Dc = np.zeros((m, m))
    o = 0
    for i, (A, B, C, D) in enumerate(real):
        k = A.shape[0]
        Ac[o:o + k, o:o + k] = A
        Bc[o:o + k, i] = B[:, 0]
        Cc[pairing[i], o:o + k] = C[0]
        Dc[pairing[i], i] = D
        o += k
    Acl = np.block([[Ap - Bp @ Dc @ Cp, -Bp @ Cc], [Bc @ Cp, Ac]])
    return float(np.max(np.abs(np.linalg.eigvals(Acl)))) if Acl.size else 0.0


def ddc_loop_analysis(ddc, plant, omega=None, want=None, elements=None) -> MIMOLoopAnalysis:
    """The multivariable and per-loop robustness of a discrete DDC loop (see the module).

    ``want``: the measures to compute, names of :data:`jadrc.analysis.margins.MEASURES`
    (``"Ms"``, ``"Mt"``, ``"noise"``, ``"margins"``; default all): the others are NaN (the
    constraints of a tuning ask for theirs only; each value is the same as when all are).
    ``elements``: the plant's :func:`plant_elements` at ``ddc.dt``, if already computed."""
    from .linear import controller_polynomials
    from .margins import MEASURES, loop_measures, refined_peak

    want = set(MEASURES) - {"bandwidth"} if want is None else set(want)

    dt = ddc.dt
    if dt is None:
        raise ValueError("MIMO linear analysis: the DDC must be discrete (dt set)")
    m = ddc.n_outputs
    if plant.n_inputs != m or plant.n_outputs != m:
        raise ValueError(f"the DDC has {m} loops, the plant {plant.n_inputs} inputs and "
                         f"{plant.n_outputs} outputs")
    elems = plant_elements(plant, dt) if elements is None else elements
    tfs = [[_element_tf(el) for el in row] for row in elems]
    ctrls = [tuple(np.asarray(p, float) for p in controller_polynomials(ddc.loop(i))[0])
             for i in range(m)]
    pairing = ddc.pairing
    wc = float(np.min(np.asarray(ddc.wc, float)))
    if omega is None:
        omega = np.geomspace(1e-4 * max(1e-3, wc), np.pi / dt, 4000)
        omega = omega[omega < np.pi / dt * (1 - 1e-9)]
    omega = np.asarray(omega, float)

    def responses(w):
        z = np.exp(1j * np.asarray(w, float) * dt)
        P = np.empty((z.size, m, m), complex)
        for i in range(m):
            for j in range(m):
                P[:, i, j] = _element_response(tfs[i][j], z)
        Kc = np.zeros((z.size, m, m), complex)
        for i, (nc, dc) in enumerate(ctrls):
            Kc[:, pairing[i], i] = np.polyval(nc, z) / np.polyval(dc, z)
        return P, Kc

    eye = np.eye(m)

    def sigmas(w):
        """``sigma_max`` of S, T, K S, D S D^-1, D T D^-1 on ``w`` (NaN: not wanted)."""
        P, Kc = responses(w)
        S = np.linalg.inv(eye + P @ Kc)
        T = eye - S
        nan = np.full(S.shape[0], np.nan)

        def sv(M):
            return np.linalg.svd(M, compute_uv=False)[:, 0]

        s_, t_ = (sv(S) if "Ms" in want else nan), (sv(T) if "Mt" in want else nan)
        return [s_, t_, sv(Kc @ S) if "noise" in want else nan,
                np.minimum(sv(perron_scaled(S)), s_) if "Ms" in want else nan,
                np.minimum(sv(perron_scaled(T)), t_) if "Mt" in want else nan]

    def peak(k, values, name):
        if name not in want:
            return math.nan
        return refined_peak(lambda w: sigmas(w)[k], values, omega)

    sS, sT, sKS, sSd, sTd = sigmas(omega)
    loops = []
    for i in range(m):
        j = pairing[i]

        def parts(w, i=i, j=j):
            """``(l_i, s_i, t_i, C_i s_i)`` of loop ``i`` at ``w`` (one plant evaluation)."""
            P, Kc = responses(w)
            Kp = Kc.copy()
            Kp[:, j, i] = 0.0
            G = np.linalg.solve(eye + P @ Kp, P)  # (I + P K')^-1 P
            li = Kc[:, j, i] * G[:, i, j]
            s = 1.0 / (1.0 + li)
            return li, s, li * s, Kc[:, j, i] * s

        L, s, t, cs = parts(omega)
        mm = loop_measures(omega, L, lambda w: parts(w)[0], lambda w: parts(w)[1],
                           lambda w: parts(w)[2], lambda w: parts(w)[3], np.abs(s), np.abs(t),
                           np.abs(cs), want=tuple(want & set(MEASURES)))
        loops.append({k: mm.get(v, math.nan) for k, v in (
            ("ms", "Ms"), ("mt", "Mt"), ("noise_gain", "noise"), ("gain_margin", "gain_margin"),
            ("phase_margin", "phase_margin"), ("delay_margin", "delay_margin"),
            ("w_gain_crossover", "wgc"))})
    radius = _closed_loop_radius(plant, elems, ctrls, pairing, dt)
    return MIMOLoopAnalysis(stable=bool(radius < 1 - 1e-9), radius=radius,
                            ms=peak(0, sS, "Ms"), mt=peak(1, sT, "Mt"),
                            ms_scaled=peak(3, sSd, "Ms"), mt_scaled=peak(4, sTd, "Mt"),
                            noise_gain=peak(2, sKS, "noise"), loops=loops, omega=omega,
                            sigma_s=sS)


def perron_scaled(M):
    """``D M D^-1`` for a stack of square matrices ``M`` (..., m, m), ``D = diag(sqrt(u / v))``
    with ``v`` and ``u`` the right and left Perron vectors of ``|M|`` (regularized by 1e-12 of
    its largest entry, so that a reducible ``|M|`` has positive ones): the diagonal scaling that
    brings ``sigma_max`` close to its infimum over diagonal ``D`` (which it bounds from above)."""
    A = np.abs(M)
    A = A + 1e-12 * A.max(axis=(-2, -1), keepdims=True) + 1e-300

    def perron(B):
        ev, V = np.linalg.eig(B)
        k = np.argmax(ev.real, axis=-1)
        v = np.take_along_axis(V, k[..., None, None], axis=-1)[..., 0]
        return np.abs(v)

    v, u = perron(A), perron(np.swapaxes(A, -1, -2))
    d = np.sqrt(u / np.maximum(v, 1e-300))
    return d[..., :, None] * M / d[..., None, :]


def worst_case(a: MIMOLoopAnalysis) -> dict:
    """The quantities of the robustness constraints and reports for a MIMO loop: ``ms`` and
    ``mt`` the larger of the scaled multivariable peak (``ms_scaled``: independent of the
    outputs' units) and every loop's own (loop at a time), ``noise_gain`` the larger of the
    multivariable and every loop's, the margins the smallest loop's; ``stable`` and ``radius``
    of the closed loop."""
    lo = a.loops

    def most(f, *v):  # NaN (not computed) only when every value is
        v = [x for x in v if not math.isnan(x)]
        return f(v) if v else math.nan

    return {"ms": most(max, a.ms_scaled, *(x["ms"] for x in lo)),
            "mt": most(max, a.mt_scaled, *(x["mt"] for x in lo)),
            "noise_gain": most(max, a.noise_gain, *(x["noise_gain"] for x in lo)),
            "gain_margin": most(min, *(x["gain_margin"] for x in lo)),
            "phase_margin": most(min, *(x["phase_margin"] for x in lo)),
            "delay_margin": most(min, *(x["delay_margin"] for x in lo)),
            "w_gain_crossover": most(min, *(x["w_gain_crossover"] for x in lo)),
            "stable": a.stable, "radius": a.radius}


def report(a: MIMOLoopAnalysis, plant_stable: bool) -> dict:
    """The ``robustness`` entry of a report (:func:`jadrc.analysis.robustness`) for a MIMO
    loop: the worst case (see :func:`worst_case`), the multivariable peaks and every loop's."""
    w = worst_case(a)
    out = {"available": True, "mimo": True, "stable": bool(a.stable),
           "plant_stable": plant_stable, "linearized": False, "operating_point": None,
           "ms": float(w["ms"]), "mt": float(w["mt"]), "noise_gain": float(w["noise_gain"]),
           "w_gain_crossover": _finite(w["w_gain_crossover"]),
           "gain_margin": None, "phase_margin": None, "delay_margin": None,
           "multivariable": {"ms": a.ms, "mt": a.mt, "ms_scaled": a.ms_scaled,
                             "mt_scaled": a.mt_scaled, "noise_gain": a.noise_gain},
           "loops": [{k: (_finite(v) if isinstance(v, float) else v) for k, v in x.items()}
                     for x in a.loops], "pole_radius": a.radius}
    if a.stable:
        out.update(gain_margin=_finite(w["gain_margin"]), phase_margin=_finite(w["phase_margin"]),
                   delay_margin=_finite(w["delay_margin"]))
    return out


def _finite(v):
    v = float(v)
    return v if math.isfinite(v) else None
