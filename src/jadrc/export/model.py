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
        raise ExportError("a gain-scheduled controller ([controller.schedule]) is not exported "
                          "yet: its gains change with the operating point, and an export of "
                          "one frozen point would not be the tuned loop (export "
                          "ctrl.at(operating_point) deliberately for one point)")
    if isinstance(ctrl, DDC):
        raise ExportError("a DDC (MIMO) controller: export each loop's LADRC separately "
                          "(ctrl.loops[i]); a multi-loop export is not supported yet")
    if isinstance(ctrl, PID):
        d = _pid(ctrl)
    elif isinstance(ctrl, LADRC):
        d = _ladrc(ctrl)
    else:
        raise ExportError(f"cannot export a {type(ctrl).__name__}: LADRC and PID are supported")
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
