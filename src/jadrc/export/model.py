"""The exact discrete controller of a jadrc :class:`~jadrc.LADRC` or :class:`~jadrc.control.PID`
as plain float64 numbers: the description that the C, JSON and Python exports are written from.

Schema ``jadrc.controller/1`` (``controller.json``; every matrix row-major, ``null`` for an
absent limit):

``type = "ladrc"``, ``order`` ``n``, ``N = n + 1`` observer states ``x = [yhat, ..., fhat]``:

* ``Ad`` (N x N), ``Bd`` (N), ``L`` (N): the observer update;
* ``k`` (n): the feedback gains (half-gain included), ``b0``: the input gain;
* ``observer``: ``"current"`` (zoh) or ``"prediction"`` (euler), ``error_form`` (bool),
  ``delay_steps`` ``m``, ``u_min`` / ``u_max`` / ``rate_limit`` (``null``: none), ``dt``.

One sample with the measurement ``y`` and the reference ``r`` (``ym = y - r`` for the error
form, else ``y``; ``u_prev`` the last applied control; ``u_d`` the control the observer sees,
``u_prev`` or, with ``m > 0``, the one applied ``m`` samples before it):

* current observer: ``xbar = Ad x + Bd u_d``; ``x = xbar + L (ym - xbar_1)``; the law uses
  the new ``x``;
* prediction observer: the law uses ``x``; afterwards ``x = Ad x + Bd u_d' + L (ym - x_1)``
  with ``u_d'`` the delayed control including this sample's ``u`` (``u`` itself when ``m = 0``);
* law: ``v = (k_1 (r - x_1) - sum_(i=2..n) k_i x_i - x_(n+1)) / b0`` (error form:
  ``v = (-sum_i k_i x_i - x_(n+1)) / b0``);
* limits: ``v`` clipped to ``u_prev +- rate_limit dt``, then to ``[u_min, u_max]``: ``u``.
* ``prefilter`` (``null``: none), the 2-DOF setpoint path (``r_tau``): ``{a, gain, weights,
  r_tau}``; its stages ``s_1..s_n`` (at rest at ``y0``, or at ``r`` for a bumpless start;
  ``s_0 = r``) are updated first,
  ``s_j = a s_j + gain s_(j-1)``, and the law's reference term ``k_1 r`` becomes
  ``sum_(m=0..n) weights_m s_m`` (the law's ``k . rho[:n] + rho[n]``).

``type = "pid"``: ``kp``, ``kidt`` (``ki dt``), ``b``, ``c``, ``ad``, ``bd`` (the filtered
derivative), ``sign``, ``aw`` (``dt / T_t``, back-calculation), ``anti_windup``, limits;
the step of :class:`jadrc.control.PID`.

``type = "ddc"``: ``loops`` (one ``ladrc`` description per loop, output ``i``), ``pairing``
(the plant input loop ``i`` drives), ``n_loops``.  ``type = "scheduled"``: the same fields
(``base``: ``"ladrc"`` or ``"ddc"``; ``loops`` the base's loops at its own values) and
``schedule = {variable, tau, filter_gain, scheduled, loops}``: per loop the ``knots``, for each
of ``wc``, ``wo``, ``b0`` either ``{scheduled: false, value}`` or ``{scheduled: true, values,
log_abs, sign}``, and the closed forms of its gains ``kc``, ``lc``, ``g``, ``bd1``
(:func:`evaluate_gains`; :mod:`jadrc.export.multi` has the sample's order of operations).

The incremental and transfer-function forms of LADRC are exact changes of coordinates of the
positional one (limits included): they are exported as the positional realization, which gives
the same ``u`` to rounding (the tests check it against jadrc's own step of each form).
"""

from __future__ import annotations

import math

import jax
import numpy as np

__all__ = ["SCHEMA", "ExportError", "describe"]

SCHEMA = "jadrc.controller/1"


class ExportError(ValueError):
    """A controller (or option) that cannot be exported, with the reason."""


def _f(a) -> float:
    v = np.asarray(a, dtype=np.float64).reshape(-1)
    if v.size != 1:
        raise ExportError(f"expected one value per parameter (a single controller, not a batch), "
                          f"got shape {np.shape(a)}")
    return float(v[0])


def _limit(v: float):
    return None if math.isinf(v) else v


def describe(ctrl, *, tuning: dict | None = None, source: str = "") -> dict:
    """The ``jadrc.controller/1`` description of ``ctrl`` (see the module), computed in float64
    whatever the JAX default.  ``tuning`` / ``source`` are recorded for the generated comments.
    Raises :class:`ExportError` for what has no exact linear export."""
    from ..control import DDC, LADRC, PID
    from ..control.schedule import Scheduled

    if isinstance(ctrl, Scheduled):
        d = _scheduled(ctrl)
    elif isinstance(ctrl, DDC):
        d = _ddc(ctrl)
    elif isinstance(ctrl, PID):
        d = _pid(ctrl)
    elif isinstance(ctrl, LADRC):
        d = _ladrc(ctrl)
    else:
        raise ExportError(f"cannot export a {type(ctrl).__name__}: LADRC, DDC, their gain "
                          f"schedules and PID are supported")
    d["tuning"] = dict(tuning or {})
    d["source"] = str(source)
    from .. import __version__

    d["jadrc_version"] = __version__
    return d


def _ladrc(ctrl) -> dict:
    from ..analysis.linear import to_float64
    from ..control import gains as _gains

    if ctrl.dt is None:
        raise ExportError("a continuous controller (dt = None) has no discrete step to export; "
                          "give [controller] dt (continuous = false)")
    nonlinear = [name for name, on in (
        ("a nonlinear (fal) ESO (eso_fal_delta)", ctrl.eso_fal_delta is not None),
        ("nonlinear error feedback (sef_fal_delta)", ctrl.sef_fal_delta is not None),
        ("Han's tracking differentiator (td_speed)", ctrl.td_speed is not None),
        ("known model information in the ESO (model_info)", ctrl.model is not None))
        if on]
    if nonlinear:
        raise ExportError(f"{nonlinear[0]} is not exported: the export writes the linear "
                          f"controller as constant matrices and gains, and this option is a "
                          f"nonlinear function of the state (remove it for an exact export)")
    n = ctrl.order
    N = n + 1
    with jax.enable_x64(True):
        c64 = to_float64(ctrl)
        b0 = _f(c64.b0)
        k = np.asarray(c64.controller_gains(), dtype=np.float64).reshape(n)
        L = np.asarray(c64.eso.gains(), dtype=np.float64).reshape(N)
        wc, wo = _f(c64.wc), _f(c64.wo)
        u_min, u_max = _f(c64.u_min), _f(c64.u_max)
        rate = None if ctrl.rate_limit is None else _f(c64.rate_limit)
    dt = float(ctrl.dt)
    if ctrl.discretization == "zoh":
        Ad, Bd, _ = _gains.zoh_extended_model(n, dt)
        Ad = np.asarray(Ad, dtype=np.float64)
        Bd = np.asarray(Bd, dtype=np.float64) * b0
        observer = "current"
    else:
        Ad = np.eye(N) + dt * np.eye(N, k=1)
        Bd = np.zeros(N)
        Bd[n - 1] = dt * b0
        L = dt * L
        observer = "prediction"
    if rate is not None and math.isinf(rate):
        rate = None
    prefilter = None if ctrl.r_tau is None else _prefilter(c64, n, dt)
    return {"schema": SCHEMA, "type": "ladrc", "order": n, "dt": dt, "prefilter": prefilter,
            "observer": observer, "discretization": ctrl.discretization,
            "error_form": ctrl.form == "error", "form": ctrl.form,
            "exported_as": "error" if ctrl.form == "error" else "positional",
            "b0": b0, "k": k.tolist(), "Ad": Ad.tolist(), "Bd": Bd.tolist(), "L": L.tolist(),
            "delay_steps": int(ctrl.delay_steps), "u_min": _limit(u_min),
            "u_max": _limit(u_max), "rate_limit": rate,
            "parameters": {"order": n, "b0": b0, "wc": wc, "wo": wo, "dt": dt,
                           "half_gain": list(ctrl.half_gain), "form": ctrl.form,
                           "discretization": ctrl.discretization,
                           "input_delay": ctrl.delay_steps * dt,
                           "r_tau": None if prefilter is None else prefilter["r_tau"]}}


def _prefilter(c64, n, dt) -> dict:
    """The prefilter's stage update and the weights of its stages in the law's reference
    term (see the module; the class doc of :class:`jadrc.LADRC` has the derivatives)."""
    T = _f(c64.r_tau)
    a = math.exp(-dt / T)
    with jax.enable_x64(True):
        k = [float(v) for v in np.asarray(c64.controller_gains(), dtype=np.float64)] + [1.0]
    w = [0.0] * (n + 1)  # w_m: the weight of stage m (s_0 = r)
    for i in range(n + 1):
        for j in range(i + 1):
            w[n - i + j] += k[i] * (-1) ** j * math.comb(i, j) / T**i
    return {"r_tau": T, "a": a, "gain": 1.0 - a, "weights": w}


def _ddc(ctrl) -> dict:
    if ctrl.dt is None:
        raise ExportError("a continuous DDC (dt = None) has no discrete step to export; give "
                          "[controller] dt (continuous = false)")
    with jax.enable_x64(True):  # the loops keep the leaves' float64
        loops = [_ladrc(ctrl.loop(i)) for i in range(ctrl.n_outputs)]
    return {"schema": SCHEMA, "type": "ddc", "base": "ddc", "dt": float(ctrl.dt),
            "n_loops": len(loops), "pairing": list(ctrl.pairing), "loops": loops,
            "parameters": {"orders": list(ctrl.orders), "pairing": list(ctrl.pairing),
                           **{k: [lp["parameters"][k] for lp in loops]
                              for k in ("b0", "wc", "wo", "input_delay")}}}


def _scheduled(ctrl) -> dict:
    from ..analysis.linear import to_float64
    from ..control import LADRC

    base = ctrl.base
    siso = isinstance(base, LADRC)
    if siso and base.form == "incremental":
        raise ExportError("a gain-scheduled incremental-form LADRC is not exported: with gains "
                          "that change every sample its increments are not those of the "
                          "positional law, so no positional realization replays it; schedule "
                          "the positional form (form = \"positional\")")
    d = {"schema": SCHEMA, "type": "ladrc", "dt": float(base.dt), "n_loops": 1,
         "pairing": [0], "loops": [_ladrc(base)]} if siso else _ddc(base)
    m = d["n_loops"]
    with jax.enable_x64(True):
        c64 = to_float64(ctrl)
        knots = np.asarray(c64.knots, np.float64).reshape(m, -1)
        vals = {k: np.asarray(getattr(c64, k), np.float64).reshape(m, -1)
                for k in ("wc", "wo", "b0")}
        tau = _f(c64.tau)
    entries = []
    for i, dl in enumerate(d["loops"]):
        e = {"knots": knots[i].tolist(), **_gain_forms(dl)}
        for k in ("wc", "wo", "b0"):
            v = vals[k][i]
            e[k] = ({"scheduled": True, "values": v.tolist(),
                     "log_abs": np.log(np.abs(v)).tolist(), "sign": float(np.sign(v[0]))}
                    if k in ctrl.scheduled else {"scheduled": False, "value": float(v[0])})
        entries.append(e)
    params = dict(d.get("parameters") or d["loops"][0]["parameters"])
    for k in ctrl.scheduled:  # the base's own value is not used
        params[k] = "scheduled"
    params.update(variable=ctrl.variable, tau=tau,
                  knots=[e["knots"] for e in entries] if m > 1 else entries[0]["knots"],
                  **{f"{k}_knots": [e[k]["values"] for e in entries] if m > 1
                     else entries[0][k]["values"] for k in ctrl.scheduled})
    return {**d, "type": "scheduled", "base": "ladrc" if siso else "ddc",
            "parameters": params,
            "schedule": {"variable": ctrl.variable, "tau": tau,
                         "filter_gain": -math.expm1(-d["dt"] / tau) if tau > 0 else 1.0,
                         "scheduled": list(ctrl.scheduled), "loops": entries}}


def _gain_forms(dl: dict) -> dict:
    """The closed forms of one loop's gains in its ``wc``, ``wo`` and ``b0`` (see the module):
    ``k_i = kc_i wc^(n+1-i)``, ``L_j = sum_p lc_(j,p) g^p`` (``g = 1 - exp(-wo dt)`` for the zoh
    observer, ``wo`` for euler), ``Bd = bd1 b0``; checked against the loop's own gains."""
    from ..control import gains as _gains

    n, dt = dl["order"], dl["dt"]
    N = n + 1
    hk, hl = (0.5 if h else 1.0 for h in dl["parameters"]["half_gain"])
    kc = [hk * math.comb(n, i) for i in range(n)]
    if dl["discretization"] == "zoh":
        basis = _gains._current_observer_basis(n)
        lc = [[hl * dt ** -j * math.comb(N, N - p) * float(basis[N - p][j])
               for p in range(1, N + 1)] for j in range(N)]
        bd1 = np.asarray(_gains.zoh_extended_model(n, dt)[1], np.float64).tolist()
        g = "zoh"
    else:
        lc = [[dt * hl * math.comb(N, p) if p == j + 1 else 0.0 for p in range(1, N + 1)]
              for j in range(N)]
        bd1 = [dt if j == n - 1 else 0.0 for j in range(N)]
        g = "euler"
    out = {"kc": kc, "lc": lc, "g": g, "bd1": bd1}
    k, L, bd = evaluate_gains(out, dl["parameters"]["wc"], dl["parameters"]["wo"], dl["b0"],
                              dt)
    for mine, ref in ((k, dl["k"]), (L, dl["L"]), (bd, dl["Bd"])):
        if not np.allclose(mine, ref, rtol=1e-10, atol=0.0):
            raise ExportError(f"internal: the schedule's gain forms give {mine}, the loop's own "
                              f"gains are {ref}")
    return out


def evaluate_gains(forms: dict, wc: float, wo: float, b0: float, dt: float):
    """``(k, L, Bd)`` of :func:`_gain_forms` at ``wc``, ``wo``, ``b0`` (the generated code's
    arithmetic, in Python floats)."""
    n = len(forms["kc"])
    k, w = [0.0] * n, 1.0
    for i in range(n - 1, -1, -1):
        w *= wc
        k[i] = forms["kc"][i] * w
    g = -math.expm1(-wo * dt) if forms["g"] == "zoh" else wo
    L = []
    for row in forms["lc"]:
        a = 0.0
        for c in reversed(row):
            a = (a + c) * g
        L.append(a)
    return k, L, [v * b0 for v in forms["bd1"]]


def _pid(ctrl) -> dict:
    from ..analysis.linear import to_float64

    with jax.enable_x64(True):
        c64 = to_float64(ctrl)
        kp, ki, kd = _f(c64.kp), _f(c64.ki), _f(c64.kd)
        ad, bd = (_f(v) for v in c64._ad_bd())
        tt = _f(c64.tracking_time())
        b, c = _f(c64.b), _f(c64.c)
        u_min, u_max = _f(c64.u_min), _f(c64.u_max)
    dt = float(ctrl.dt)
    return {"schema": SCHEMA, "type": "pid", "dt": dt, "kp": kp, "ki": ki, "kd": kd,
            "kidt": ki * dt, "b": b, "c": c, "ad": ad, "bd": bd, "sign": float(ctrl.sign),
            "anti_windup": ctrl.anti_windup, "aw": dt / tt, "tracking_time": tt,
            "u_min": _limit(u_min), "u_max": _limit(u_max),
            "parameters": {"kp": kp, "ki": ki, "kd": kd, "n_filter": _f(c64.n_filter),
                           "b": b, "c": c, "dt": dt, "anti_windup": ctrl.anti_windup,
                           "sign": float(ctrl.sign)}}
