"""Loop robustness of a tuning: sensitivity peaks, margins and noise gain, as a control engineer
reads them, for the reports of ``autotune`` (computed in float64 on the host).

:func:`linearize` gives the LTI model of a plant at the equilibrium where its output equals a
reference (Newton on ``dynamics = 0``, ``output = r``, with ``jax.jacfwd`` Jacobians, disturbance
0); an :class:`~jadrc.plants.InputDelay` keeps its dead time (``z^-d`` in the sampled loop).
:func:`robustness_report` is :func:`jadrc.analysis.loop_analysis` of the controller with the
plant (LTI plants exactly, nonlinear plants at that operating point, stated in the result).

The module itself stays callable as the function it was named for (``robustness(ctrl, plant)``,
deprecated: a ``DeprecationWarning``; call :func:`robustness_report`), so that
``import jadrc.analysis.robustness`` gives this module, not a function.
"""

from __future__ import annotations

import math
import sys
import types
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from .._deprecated import aliases
from .linear import loop_analysis, to_float64

__all__ = ["linearize", "robustness_report", "analyse", "ROBUSTNESS_UNITS"]

#: the quantities of :func:`robustness_report`, with their units
ROBUSTNESS_UNITS = {"ms": "peak |S|", "mt": "peak |T|", "gain_margin": "factor",
                   "phase_margin": "deg", "delay_margin": "s", "noise_gain": "peak |C S|",
                   "w_gain_crossover": "rad/s", "stable": "closed-loop poles"}


def linearize(plant, r=0.0, *, iters: int = 50):
    """``(lti, x_op, u_op)``: the plant linearized at the equilibrium with output ``r``
    (disturbance 0): SISO, or a square MIMO plant with ``r`` one value per output (Newton from
    the plant's ``operating_guess(r)`` where it has one).  Raises ValueError when Newton finds
    no such equilibrium."""
    from ..plants import InputDelay, LTIPlant, ProcessMatrix, ProcessPlant, WoodBerry

    if isinstance(plant, (LTIPlant, ProcessPlant, ProcessMatrix, WoodBerry)):
        return plant, None, None
    if isinstance(plant, InputDelay):
        lti, x_op, u_op = linearize(plant.plant, r, iters=iters)
        return InputDelay(lti, plant.delay, plant.dt), x_op, u_op
    m = plant.n_outputs
    if plant.n_inputs != m:
        raise ValueError(f"linearize: a SISO or square plant is needed, this one has "
                         f"{plant.n_inputs} inputs and {m} outputs")
    rv = np.broadcast_to(np.asarray(r, np.float64).reshape(-1), (m,)).copy()
    with jax.enable_x64(True):
        p = to_float64(plant)
        guess = getattr(p, "operating_guess", None)
        if guess is not None:
            v = np.concatenate([np.asarray(a, np.float64).reshape(-1) for a in guess(rv)])
        else:
            v = jnp.concatenate([jnp.asarray(p.initial_state(), jnp.float64), jnp.zeros(m)])
            v = np.asarray(v.at[0].set(rv[0]) if p.n_states and m == 1 else v)
        v, F = _newton(p, rv if m > 1 else np.float64(rv[0]), v, iters)
        A, B, C = (np.asarray(a) for a in _jacobians(p, v))
    n = plant.n_states
    scale = max(1.0, float(np.max(np.abs(rv))))
    if not np.all(np.isfinite(F)) or float(np.max(np.abs(F))) > 1e-8 * scale:
        rs = f"{rv[0]:g}" if m == 1 else "[" + ", ".join(f"{x:g}" for x in rv) + "]"
        raise ValueError(f"linearize: no equilibrium with output {rs} found (residual "
                         f"{float(np.max(np.abs(F))):.3g})")
    x_op, u_op = v[:n], v[n:]
    lti = LTIPlant(A, B.reshape(n, m), C.reshape(m, n))
    return lti, x_op, u_op


def _newton(p, r, v, iters):
    """Newton (least squares) on ``[dynamics(x, u, 0), output(x) - r] = 0`` from ``v = [x, u]``
    until the residual is below ``1e-12 max(1, |r|)`` or ``iters`` steps: ``(v, residual)``.
    The residual and its Jacobian are one compiled program per step; the least-squares step is
    numpy's (LAPACK inside a compiled program would import scipy.linalg to lower it: 0.5 s of
    every tuning run with robustness constraints, on its critical path)."""
    tol = 1e-12 * max(1.0, float(np.max(np.abs(r))))
    F, Jm = (np.asarray(a) for a in _residual(p, r, v))
    for _ in range(iters):
        if np.max(np.abs(F)) < tol:
            break
        with np.errstate(all="ignore"):
            try:
                v = v - np.linalg.lstsq(Jm, F, rcond=None)[0]
            except np.linalg.LinAlgError:  # a Jacobian that is not finite: no equilibrium
                break
        F, Jm = (np.asarray(a) for a in _residual(p, r, v))
    return v, F


@jax.jit
def _residual(p, r, v):
    """The equilibrium's residual at ``v = [x, u]`` and its Jacobian (one program: eagerly,
    the ``jacfwd`` steps dispatched some hundred small programs, 7 s per plant)."""
    n = p.n_states
    w0 = jnp.zeros((p.n_disturbances,), v.dtype)

    def resid(v):
        x, u = v[:n], v[n:]
        return jnp.concatenate([p.dynamics(0.0, x, u, w0), p.output(x) - r])

    return resid(v), jax.jacfwd(resid)(v)


@jax.jit
def _jacobians(p, v):
    """``(A, B, C)`` of the plant at ``v = [x_op, u_op]`` (disturbance 0)."""
    n = p.n_states
    x_op, u_op = v[:n], v[n:]
    w0 = jnp.zeros((p.n_disturbances,), v.dtype)
    A = jax.jacfwd(lambda x: p.dynamics(0.0, x, u_op, w0))(x_op)
    B = jax.jacfwd(lambda u: p.dynamics(0.0, x_op, u, w0))(u_op)
    C = jax.jacfwd(lambda x: p.output(x))(x_op)
    return A, B, C


def _finite(v):
    v = float(v)
    return v if math.isfinite(v) else None  # JSON: an infinite margin is null ("none")


def input_gain_sign(plant, r_op: float = 0.0):
    """The sign (+1 or -1) that an ADRC's ``b0`` must have for ``plant`` (SISO; linearized at
    the equilibrium with output ``r_op``), or None where no sign is clear.  It is the sign of
    the high-frequency gain (the leading coefficients of the transfer function) for a
    minimum-phase plant, stable or not; with a right-half-plane zero, the sign of the DC gain of
    a stable plant (the gain a loop slower than the zero sees); None otherwise (unstable and
    non-minimum-phase, no gain, no equilibrium)."""
    from ..plants import InputDelay, ProcessPlant
    from .linear import plant_polynomials

    try:
        lti = linearize(plant, r_op)[0]
        inner = lti.plant if isinstance(lti, InputDelay) else lti
        inner = inner.lti() if isinstance(inner, ProcessPlant) else inner
        num, den = (np.trim_zeros(np.atleast_1d(np.asarray(a, float)), "f")
                    for a in plant_polynomials(inner))
    except (ValueError, AttributeError, TypeError):
        return None
    scale = max(float(np.max(np.abs(num), initial=0.0)), 1e-300)
    num = np.trim_zeros(np.where(np.abs(num) > 1e-12 * scale, num, 0.0), "f")
    if num.size == 0 or den.size == 0:
        return None
    zeros = np.roots(num) if num.size > 1 else np.zeros(0)
    if not np.any(zeros.real > 0):
        return int(np.sign(num[0] * den[0]))
    poles = np.roots(den) if den.size > 1 else np.zeros(0)
    if np.all(poles.real < 0) and den[-1] != 0 and num[-1] != 0:
        return int(np.sign(num[-1] * den[-1]))
    return None


def b0_sign_problem(ctrl, plant, r_op: float = 0.0):
    """One sentence when the ``b0`` of ``ctrl`` (an LADRC; SISO) has the opposite sign of
    :func:`input_gain_sign` of ``plant``, else None."""
    b0 = getattr(ctrl, "b0", None)
    if b0 is None or getattr(ctrl, "n_loops", 1) != 1:
        return None
    b = np.ravel(np.asarray(b0, dtype=float))
    if b.size != 1:
        return None
    sign = input_gain_sign(plant, r_op)
    if sign is None or np.sign(b[0]) == sign:
        return None
    return (f"b0 = {b[0]:g} has the opposite sign of the plant's input gain "
            f"({'+' if sign > 0 else '-'}, linearized at r = {r_op:g}): the observer then "
            f"pushes the wrong way and the loop is unstable; give b0 the plant's sign")


def robustness_report(ctrl, plant, r_op: float = 0.0) -> dict:
    """See :func:`analyse` (this is its dict)."""
    return analyse(ctrl, plant, r_op)[1]


def robustness(ctrl, plant, r_op: float = 0.0) -> dict:
    """Deprecated name of :func:`robustness_report` (kept for one minor version)."""
    warnings.warn("jadrc.analysis.robustness(...) is deprecated: call "
                  "jadrc.analysis.robustness_report(...) (the name robustness is the module)",
                  DeprecationWarning, stacklevel=2)
    return robustness_report(ctrl, plant, r_op)


class _CallableModule(types.ModuleType):
    """This module, callable as the deprecated function :func:`robustness`."""

    def __call__(self, ctrl, plant, r_op: float = 0.0) -> dict:
        warnings.warn("jadrc.analysis.robustness(...) is deprecated: call "
                      "jadrc.analysis.robustness_report(...) (the name robustness is the "
                      "module)", DeprecationWarning, stacklevel=2)
        return robustness_report(ctrl, plant, r_op)


sys.modules[__name__].__class__ = _CallableModule
# the name before: it meant units here and spec keys in jadrc.tune (one minor version)
__getattr__ = aliases(globals(), {"ROBUSTNESS_KEYS": "ROBUSTNESS_UNITS"})


def analyse(ctrl, plant, r_op: float = 0.0):
    """``(loop, info)``: the :class:`~jadrc.analysis.LoopAnalysis` (None where unavailable) and
    ``info = {ms, mt, gain_margin, phase_margin, delay_margin, noise_gain, w_gain_crossover,
    stable, plant_stable, linearized, operating_point, wo_over_wc}`` of the loop, or
    ``{"available": False, "reason": ...}`` where the linear analysis does not apply (MIMO,
    nonlinear controller options, no equilibrium).  Margins that do not exist (the phase never
    crosses -180 deg) are None; a margin of an unstable loop is meaningless and also None."""
    from ..control.ddc import DDC
    from ..control.schedule import Scheduled
    from ..plants import InputDelay, ProcessPlant
    from .linear import plant_polynomials

    if isinstance(ctrl, Scheduled):  # the frozen-parameter view at the operating point
        loop, info = analyse(ctrl.at(np.asarray(r_op, float)), plant, r_op)
        if info.get("available", True):
            info = {**info, "scheduled": True, "frozen_at": np.asarray(r_op, float).tolist()}
        return loop, info
    if isinstance(ctrl, DDC):  # the MIMO loop (jadrc.analysis.mimo); no figure of L
        from . import mimo

        try:
            lti = linearize(plant, r_op)[0]  # a nonlinear plant at the operating point
            a = mimo.ddc_loop_analysis(ctrl, lti)  # float64 on the host
            Ap = mimo._plant_ss(lti, mimo.plant_elements(lti, ctrl.dt), ctrl.dt)[0]
        except (ValueError, AttributeError, TypeError) as e:
            return None, {"available": False, "reason": str(e)}
        plant_stable = bool(np.all(np.abs(np.linalg.eigvals(Ap)) < 1)) if Ap.size else True
        rep = mimo.report(a, plant_stable)
        if lti is not plant:
            rep.update(linearized=True,
                       operating_point={"r": np.asarray(r_op, float).reshape(-1).tolist()})
        return None, rep
    try:
        lti, x_op, u_op = linearize(plant, r_op)
        inner = lti.plant if isinstance(lti, InputDelay) else lti
        inner = inner.lti() if isinstance(inner, ProcessPlant) else inner
        num, _ = plant_polynomials(inner)
        if not np.any(np.abs(np.asarray(num)) > 1e-12):
            return None, {"available": False, "reason": "the linearization has no gain from u "
                          f"to y at the operating point r = {r_op:g} (a dead zone or a friction "
                          "break there?)"}
        la = loop_analysis(ctrl, lti)
    except (ValueError, AttributeError, TypeError) as e:
        return None, {"available": False, "reason": str(e)}
    eig = np.linalg.eigvals(np.asarray(inner.A, dtype=float))
    out = {"available": True, "stable": bool(la.stable),
           "plant_stable": bool(np.all(eig.real < 0)),
           "linearized": x_op is not None,
           "operating_point": None if x_op is None else {
               "r": float(r_op), "x": [float(v) for v in x_op], "u": float(u_op[0])},
           "ms": float(la.Ms), "mt": float(la.Mt), "noise_gain": float(la.noise_to_control),
           "w_gain_crossover": _finite(la.w_gain_crossover),
           "gain_margin": None, "phase_margin": None, "delay_margin": None}
    if la.stable:
        out.update(gain_margin=_finite(la.gain_margin), phase_margin=_finite(la.phase_margin),
                   delay_margin=_finite(la.delay_margin))
    wc, wo = getattr(ctrl, "wc", None), getattr(ctrl, "wo", None)
    if wc is not None and wo is not None:
        out["wo_over_wc"] = float(np.ravel(np.asarray(wo))[0] / np.ravel(np.asarray(wc))[0])
    return la, out
