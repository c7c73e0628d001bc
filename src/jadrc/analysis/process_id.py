"""Identification that chooses its model: :func:`identify_process` fits process models with
dead time to a recorded test ``(t, u, y)`` and picks one by the Bayesian information criterion.

Candidates (``K`` the gain, ``T`` time constants, ``L`` the dead time, all in the record's
units):

* ``fopdt``: ``K e^(-L s) / (T s + 1)``
* ``sopdt``: ``K e^(-L s) / ((T1 s + 1)(T2 s + 1))``, ``T1 >= T2``
* ``ipdt``: ``K e^(-L s) / (s (T s + 1))`` (integrating: the response ramps)
* ``pt<n>`` (on request): ``K e^(-L s) / (T s + 1)^n``

Each is simulated on the **recorded input** (held between samples, as an actuator holds it),
not on an ideal step, with the dead time as a continuous parameter (the exact sampled response
to the delayed, held input: a fraction of a sample is two input taps), plus a free output
offset.  The fit is ``scipy.optimize.least_squares`` with bounds (``T`` in ``[dt/20, 20 x the
record]``, ``L`` in ``[0, 0.8 x the record]``) from several starts; the parameter standard
errors come from its Jacobian, ``sqrt(diag((J^T J)^-1) SSE / (n - p))``.  The choice:
``BIC = n ln(SSE / n) + p ln n`` (``p`` the fitted parameters with the offset), lowest wins; a
more complex model must lower the BIC, so noise does not buy a second lag.

Out of scope: relay tests (no describing-function analysis) and closed-loop records.  The fit
runs on any record with the recorded ``u`` (it is an output-error fit), but under feedback the
noise is correlated with ``u`` and the estimates are biased: open the loop for the test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["ProcessModel", "ProcessFit", "identify_process", "simulate_model", "MODELS"]

MODELS = ("fopdt", "sopdt", "ipdt")


@dataclass(frozen=True)
class ProcessModel:
    """A fitted process model (see the module) with its fit statistics."""

    kind: str
    K: float
    tau: tuple  # time constants, largest first
    dead_time: float
    integrating: bool
    offset: float  # output level before the test (fitted)
    u0: float  # input level before the test
    std: dict  # standard errors of K, tau.i, dead_time
    sse: float
    n: int
    n_params: int
    fit_fraction: float  # 1 - ||residual|| / ||y - mean(y)||
    bic: float
    rms_residual: float
    noise_std: float = math.nan  # measurement noise estimated from the record (robust)
    response_range: float = math.nan  # peak-to-peak of the fitted model's response

    @property
    def residual_ratio(self) -> float:
        """rms residual / the record's noise level: about 1 when the model explains all but
        the noise, larger when it misses part of the response."""
        return self.rms_residual / self.noise_std if self.noise_std > 0 else math.inf

    def problems(self, min_fit: float = 0.8) -> list:
        """Why this fit should not be used (empty: usable).  A fit is poor when the output
        does not respond above the noise, or when it explains less than ``min_fit`` of the
        response *and* its residual is more than noise (1.25 x the noise level): a noisy
        record of a well-fitted process is not a poor fit."""
        out = []
        if not self.response_range > 5 * self.noise_std:
            out.append(f"the output does not respond to the input above the noise (fitted "
                       f"response {self.response_range:.3g}, noise {self.noise_std:.3g})")
        elif self.fit_fraction < min_fit and self.residual_ratio > 1.25:
            out.append(f"the model explains {self.fit_fraction:.1%} of the response (below "
                       f"{min_fit:.0%}) and its residual is {self.residual_ratio:.2f} x the "
                       f"noise level: it misses part of the response")
        return out

    def warnings(self) -> list:
        """Parameters the record determines poorly (standard error above 50 %)."""
        vals = {"K": self.K, "dead_time": self.dead_time,
                **{f"tau.{i + 1}": v for i, v in enumerate(self.tau)}}
        out = []
        for k, sd in self.std.items():
            v = vals.get(k)
            if v is not None and math.isfinite(sd) and abs(sd) > 0.5 * max(abs(v), 1e-12):
                out.append(f"{k} = {v:.4g} is poorly determined (standard error {sd:.3g}): "
                           f"the record cannot tell it apart from the other parameters")
        return out

    @property
    def relative_degree(self) -> int:
        return len(self.tau) + int(self.integrating)

    def adrc_order(self) -> int:
        """The LADRC order this model suggests: 1, with the dead time in the delayed-input
        ESO and a second lag folded into the first by the half rule (``b0 = K / (T1 + T2/2)``).
        Measured on the example step test (``docs/data/step_test.csv``, SOPDT, Ms <= 1.7):
        order 1 from the SIMC-equivalent start tuned to an IAE of 19.8, order 2 from the
        settling-time start to 67 (L-BFGS stops in a poor local minimum); order 2 stays
        available (``--order 2``)."""
        return 1

    def b0(self, order: int | None = None) -> float:
        """The ADRC input gain of ``y^(order) = b0 u + ...``: ``K / prod(T)`` over the lags
        the order covers (a second lag below a quarter of the first is folded into the first
        by Skogestad's half rule, ``T1 + T2 / 2``)."""
        order = self.adrc_order() if order is None else order
        taus = list(self.tau)
        if self.integrating:
            if order == 1:
                return self.K
            return self.K / float(np.prod(taus[: order - 1]))
        if order == 1:
            t1 = taus[0] + (0.5 * taus[1] if len(taus) > 1 else 0.0)
            return self.K / t1
        return self.K / float(np.prod(taus[:order]))

    def output(self, u, dt: float):
        """The model's output for the recorded input ``u`` (absolute units: the fitted offset
        plus the response to ``u - u0``), sampled like the record."""
        return self.offset + simulate_model(self.K, self.tau, self.dead_time,
                                            np.asarray(u, dtype=float) - self.u0, dt,
                                            integrating=self.integrating)

    def describe(self) -> str:
        lags = "".join(f"({t:.4g} s + 1)" for t in self.tau)
        den = ("s " if self.integrating else "") + lags
        return f"{self.K:.5g} e^(-{self.dead_time:.4g} s) / {den or '1'}"

    def as_dict(self) -> dict:
        return {"kind": self.kind, "K": self.K, "tau": list(self.tau),
                "dead_time": self.dead_time, "integrating": self.integrating,
                "offset": self.offset, "u0": self.u0, "std": self.std, "sse": self.sse,
                "n": self.n, "n_params": self.n_params, "fit_fraction": self.fit_fraction,
                "bic": self.bic, "rms_residual": self.rms_residual,
                "noise_std": self.noise_std, "residual_ratio": self.residual_ratio,
                "response_range": self.response_range, "model": self.describe(),
                "adrc_order": self.adrc_order(), "b0": self.b0()}


@dataclass(frozen=True)
class ProcessFit:
    """Every candidate's fit and the chosen one (lowest BIC)."""

    best: ProcessModel
    candidates: dict = field(default_factory=dict)
    dt: float = 0.0
    criterion: str = "BIC = n ln(SSE/n) + p ln(n), lowest wins"


def _state_space(K, taus, integrating):
    """``(A, B, C)`` of the lag chain ``K / prod(T_i s + 1)`` (``/ s`` when integrating)."""
    m = len(taus) + int(integrating)
    A = np.zeros((m, m))
    B = np.zeros(m)
    C = np.zeros(m)
    for i, T in enumerate(taus):
        A[i, i] = -1.0 / T
        if i:
            A[i, i - 1] = 1.0 / T
    if taus:
        B[0] = K / taus[0]
    if integrating:
        j = len(taus)
        if taus:
            A[j, j - 1] = 1.0
        else:
            B[0] = K
    C[m - 1] = 1.0
    return A, B, C


def simulate_model(K, taus, dead_time, w, dt, *, integrating=False):
    """The sampled response ``y_k`` of the model (at rest at ``k = 0``) to the input ``w``
    held between samples (``w_k`` on ``[k dt, (k+1) dt)``), delayed by ``dead_time`` (any
    value >= 0: ``d + f`` samples give ``x_(k+1) = Phi x_k + G0 w_(k-d) + G1 w_(k-d-1)``)."""
    from scipy.linalg import expm
    from scipy.signal import lfilter

    w = np.asarray(w, dtype=float)
    A, B, C = _state_space(float(K), [float(t) for t in taus], integrating)
    m = A.shape[0]
    q = dead_time / dt
    d = int(math.floor(q))
    f = q - d

    def zoh(h):
        M = np.zeros((m + 1, m + 1))
        M[:m, :m] = A * h
        M[:m, m] = B * h
        E = expm(M)
        return E[:m, :m], E[:m, m]

    Phi, _ = zoh(dt)
    Pa, Ga = zoh((1.0 - f) * dt)  # the interval's last (1 - f) dt: the newer input
    _, Gb = zoh(f * dt)
    G0 = Ga
    G1 = Pa @ Gb
    # transfer function of x_(k+1) = Phi x_k + G0 v_k + G1 v_(k-1), y = C x: y = z^-1 ...
    den = np.poly(Phi)
    adj = _markov_numerator(Phi, C, den)
    num0 = np.array([C @ a @ G0 for a in adj])
    num1 = np.array([C @ a @ G1 for a in adj])
    # y_k = sum over the polynomial: numerator coefficients shifted by one sample (x_(k+1))
    b = np.zeros(m + 2)
    b[1:m + 1] += num0
    b[2:m + 2] += num1
    v = np.concatenate([np.zeros(d), w[: w.size - d]]) if d else w
    return lfilter(b, den, v)


def _markov_numerator(Phi, C, den):
    """Matrices ``N_j`` with ``C adj(zI - Phi) = sum_j N_j z^(m-1-j)`` (Faddeev-LeVerrier)."""
    m = Phi.shape[0]
    out = []
    Nj = np.eye(m)
    for j in range(m):
        out.append(Nj)
        Nj = Phi @ Nj + den[j + 1] * np.eye(m)
    return out


def _detect(t, u, y):
    """``(k0, u0, y0)``: the first sample where the input leaves its starting level (by more
    than 5 % of its range), and the input and output levels before it (the baseline)."""
    rng = float(np.ptp(u))
    if rng <= 1e-12 * max(1.0, float(np.abs(u).max())):
        raise ValueError("u has no change to identify from (it is constant)")
    moved = np.nonzero(np.abs(u - u[0]) > 0.05 * rng)[0]
    k0 = int(moved[0])
    if k0 == 0:
        return 0, float(u[0]), float(y[0])
    u0 = float(np.mean(u[:k0]))
    y0 = float(np.mean(y[:k0]))
    return k0, u0, y0


def _guesses(kind, t, w, y, dt, k0):
    """Starting points ``[K, T..., L]`` from the response's shape (a few per model)."""
    n = y.size
    span = t[-1] - t[0]
    du = float(np.mean(w[k0:])) if np.any(w[k0:]) else float(w.max())
    du = du if abs(du) > 0 else 1.0
    tail = y[-max(3, n // 10):]
    if kind == "ipdt":
        tt = t[-tail.size:]
        slope = np.polyfit(tt, tail, 1)[0]
        K = slope / du if slope != 0 else 1.0 / span
        app = max(t[-1] - (tail.mean() / slope if slope else 0.0) - t[k0], dt)
        app = min(app, 0.5 * span)
        return [[K, max(0.5 * app, dt), 0.5 * app], [K, max(0.2 * app, dt), 0.8 * app]]
    dy = float(np.mean(tail))
    K = dy / du if dy != 0 else 1.0
    resp = y / dy if dy != 0 else y
    def cross(level):
        idx = np.nonzero(resp[k0:] >= level)[0]
        return t[k0 + idx[0]] - t[k0] if idx.size else 0.5 * span
    t10, t63 = cross(0.1), cross(0.63)
    L = max(0.0, t10 - 0.1 * max(t63 - t10, dt))
    T = max(t63 - L, 2 * dt)
    starts = []
    for fl in (1.0, 0.3):
        if kind == "sopdt":
            starts.append([K, 0.7 * T, 0.3 * T, fl * L])
        elif kind.startswith("pt"):
            nn = int(kind[2:])
            starts.append([K, T / nn, fl * L])
        else:
            starts.append([K, T, fl * L])
    return starts


def _unpack(kind, p):
    if kind == "sopdt":
        K, T1, T2, L, off = p
        return K, sorted([T1, T2], reverse=True), L, off
    if kind.startswith("pt"):
        K, T, L, off = p
        return K, [T] * int(kind[2:]), L, off
    K, T, L, off = p
    return K, [T], L, off


def check_record(t, u, y):
    """``(t, u, y)`` as flat float arrays of equal length (at least 10 samples), all finite."""
    t, u, y = (np.asarray(a, dtype=float).reshape(-1) for a in (t, u, y))
    if not (t.size == u.size == y.size) or t.size < 10:
        raise ValueError(f"t, u and y must have equal lengths of at least 10 samples, got "
                         f"{t.size}, {u.size}, {y.size}")
    if not (np.isfinite(t).all() and np.isfinite(u).all() and np.isfinite(y).all()):
        raise ValueError("t, u and y must be finite (no NaN or inf)")
    return t, u, y


def identify_process(t, u, y, *, models=MODELS, delay=True):
    """Fit every model in ``models`` (any of ``fopdt``, ``sopdt``, ``ipdt``, ``pt<n>``) to the
    record and return a :class:`ProcessFit` whose ``best`` has the lowest BIC.  ``t`` must be
    (nearly) uniformly sampled; ``u`` must change at least once (a step, a ramp, a sequence of
    steps: any input, it is simulated as recorded)."""
    from scipy.optimize import least_squares

    t, u, y = check_record(t, u, y)
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.nonzero(steps <= 0)[0][0])
        raise ValueError(f"t must be strictly increasing; sample {k + 2} (t = {t[k + 1]:g}) is "
                         f"not after sample {k + 1} (t = {t[k]:g})")
    dt = float(np.median(steps))
    if np.max(np.abs(steps - dt)) > 0.05 * dt:
        raise ValueError(f"t must be uniformly sampled (the median interval is {dt:g} s, the "
                         f"intervals range {steps.min():g} to {steps.max():g} s); resample the "
                         f"record, or give the sample index with --dt")
    bad = [m for m in models if m not in MODELS and not (
        m.startswith("pt") and m[2:].isdigit() and 1 <= int(m[2:]) <= 6)]
    if bad or not models:
        raise ValueError(f"models: unknown {bad or 'none given'}; allowed: "
                         f"{', '.join(MODELS)}, pt1 ... pt6")
    k0, u0, y0 = _detect(t, u, y)
    w = u - u0
    n = y.size
    span = t[-1] - t[0]
    tot = float(np.linalg.norm(y - y.mean()))
    d2 = np.diff(y, 2)
    noise = float(np.median(np.abs(d2 - np.median(d2))) / 0.6745 / math.sqrt(6.0))
    cands = {}
    for kind in models:
        integ = kind == "ipdt"
        nt = 2 if kind == "sopdt" else 1
        lo = [-np.inf] + [dt / 20] * nt + [0.0, -np.inf]
        hi = [np.inf] + [20 * span] * nt + [0.8 * span if delay else 1e-9 * dt, np.inf]

        def resid(p, kind=kind, integ=integ):
            K, taus, L, off = _unpack(kind, p)
            return simulate_model(K, taus, L, w, dt, integrating=integ) + off - y

        best = None
        for g in _guesses(kind, t, w, y - y0, dt, k0):
            x0 = np.clip(np.array(g + [y0], dtype=float), np.array(lo) + 1e-12,
                         np.array(hi) - 1e-12)
            x0[-2] = min(max(x0[-2], 1e-12 * dt), hi[-2] * (1 - 1e-6))
            try:
                r = least_squares(resid, x0, bounds=(lo, hi), x_scale="jac", max_nfev=400)
            except (ValueError, np.linalg.LinAlgError):
                continue
            if np.isfinite(r.cost) and (best is None or r.cost < best.cost):
                best = r
        if best is None:
            continue
        sse = float(2 * best.cost)
        p = best.x.size
        J = best.jac
        s2 = sse / max(n - p, 1)
        try:
            cov = np.linalg.pinv(J.T @ J) * s2
            sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        except np.linalg.LinAlgError:
            sd = np.full(p, np.nan)
        K, taus, L, off = _unpack(kind, best.x)
        names = ["K"] + [f"tau.{i + 1}" for i in range(nt)] + ["dead_time"]
        std = {nm: float(v) for nm, v in zip(names, sd[:-1])}
        if kind == "sopdt" and best.x[2] > best.x[1]:  # keep the std with the sorted lags
            std["tau.1"], std["tau.2"] = std["tau.2"], std["tau.1"]
        if kind.startswith("pt"):
            std = {"K": std["K"], "tau.1": std["tau.1"], "dead_time": std["dead_time"]}
        bic = n * math.log(max(sse, 1e-300) / n) + p * math.log(n)
        cands[kind] = ProcessModel(
            kind=kind, K=float(K), tau=tuple(float(v) for v in taus), dead_time=float(L),
            integrating=integ, offset=float(off), u0=u0, std=std, sse=sse, n=n, n_params=p,
            fit_fraction=1.0 - math.sqrt(sse) / tot if tot > 0 else 0.0, bic=bic,
            rms_residual=math.sqrt(sse / n), noise_std=noise,
            response_range=float(np.ptp(simulate_model(K, taus, L, w, dt, integrating=integ))))
    if not cands:
        raise ValueError("no model could be fitted to the record (check that y responds to u)")
    best = min(cands.values(), key=lambda m: m.bic)
    return ProcessFit(best=best, candidates=cands, dt=dt)


def suggest_tuning(model: ProcessModel, order: int | None = None, settling_time=None,
                   wo_ratio: float = 5.0, dt: float | None = None):
    """A starting ``[controller]`` for ``model``: the LADRC order (default
    :meth:`ProcessModel.adrc_order`), ``b0`` from the model, ``wc`` from a settling time
    (default ``2 sum(T) + 4 L``, the fitted open loop's scale), ``wo = wo_ratio wc`` and the
    dead time in the delayed-input ESO (``input_delay``, rounded to samples of ``dt``).
    Returns ``(values, toml_block)``."""
    from .design import wc_from_settling_time, wo_from_ratio

    n = model.adrc_order() if order is None else int(order)
    ts = settling_time
    if ts is None:
        ts = 2.0 * sum(model.tau) + 4.0 * model.dead_time
        if dt:
            ts = max(ts, 20.0 * dt)
    wc = wc_from_settling_time(ts, n)
    wo = wo_from_ratio(wc, wo_ratio)
    b0 = model.b0(n)
    vals = {"order": n, "b0": b0, "wc": wc, "wo": wo, "settling_time": ts}
    lines = ["[controller]", f"order = {n}", f"b0 = {b0:.6g}   # from the {model.kind} model",
             f"wc = {wc:.6g}   # settling time {ts:.4g} s (2 % band)",
             f"wo = {wo:.6g}   # {wo_ratio:g} x wc"]
    if dt:
        lines.append(f"dt = {dt:.6g}")
        steps = int(round(model.dead_time / dt))
        if steps:
            vals["input_delay"] = steps * dt
            lines.append(f"input_delay = {steps * dt:.6g}   # the fitted dead time "
                         f"{model.dead_time:.4g} s in whole samples (delayed-input ESO)")
    return vals, "\n".join(lines)
