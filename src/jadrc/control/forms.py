"""The LADRC's state and the per-form sample updates of :class:`jadrc.LADRC` (the class holds
the parameters and the law; the forms' bookkeeping lives here)."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from . import _linear

__all__ = ["LADRCState", "as_reference", "make_state", "transfer_function_step", "observer_step",
           "prefilter_step", "check_prefilter"]


class LADRCState(eqx.Module):
    """State of :class:`LADRC`.

    ``xhat``: the ESO estimate ``[yhat, ..., yhat^(n-1), fhat]`` (``form="error"``: of the error
    ``y - r``; ``"incremental"``: only the first ``n`` entries, the extended state is implied by
    the accumulator ``v``; ``"transfer_function"``: unused zeros).  ``u``: last applied control.
    ``t``: time of the last update.  Optional parts (``None`` when the option is off): ``td``
    the reference shaper's state, Han's TD ``[v1, v2]`` or the prefilter's stages
    ``[s_1, ..., s_n]`` (``r_tau``); ``ubuf`` the applied controls
    ``[u_(k-1-m), ..., u_(k-2)]`` of a delayed-input ESO; ``v`` and ``rprev`` the incremental
    form's accumulated (unclipped) law and previous reference vector; ``hist`` the
    transfer-function form's past ``w``, ``y`` and ``u`` (rows; column ``j`` is sample
    ``k-1-j``).
    """

    xhat: jax.Array
    u: jax.Array
    t: jax.Array
    td: jax.Array | None = None
    ubuf: jax.Array | None = None
    v: jax.Array | None = None
    rprev: jax.Array | None = None
    hist: jax.Array | None = None


def as_reference(r, order, dtype):
    """``r`` as the vector ``[r, r', ..., r^(n)]``; a scalar means zero derivatives."""
    r = jnp.asarray(r, dtype)
    if r.ndim == 0:
        return jnp.zeros((order + 1,), dtype).at[0].set(r)
    r = r.reshape(-1)
    if r.shape[0] > order + 1:
        raise ValueError(f"reference must be a scalar or [r, r', ..., r^({order})] "
                         f"(at most {order + 1} values), got {r.shape[0]} values")
    return jnp.zeros((order + 1,), dtype).at[: r.shape[0]].set(r)


def transfer_function_step(ctrl, state, y, rho, td, t_new, dtype):
    """One sample of ``form="transfer_function"``: the linear controller as a difference
    equation in ``y``, the applied ``u`` and the law's reference terms (``_linear``)."""
    n = ctrl.order
    a, ny, nu = _linear.difference_equation(ctrl, dtype)
    w_h, y_h, u_h = state.hist
    w = ny[0] * y + sum(ny[j] * y_h[j - 1] + nu[j] * u_h[j - 1] - a[j] * w_h[j - 1]
                        for j in range(1, n + 2))
    kref = _linear.law_gains(ctrl, dtype)
    u = ctrl._limit(w + kref @ rho, state.u)
    _, u_next, buf = ctrl._plant_inputs(state, u)
    hist = jnp.stack([jnp.concatenate([w.reshape(1), w_h[:-1]]),
                      jnp.concatenate([y.reshape(1), y_h[:-1]]),
                      jnp.concatenate([u_next.reshape(1), u_h[:-1]])])
    return u, LADRCState(xhat=state.xhat, u=u, t=t_new, td=td, ubuf=buf, hist=hist)


def observer_step(ctrl, state, y, rho, td, t_new, u_last, dtype):
    """One sample of the observer forms (positional, incremental, error): ESO update (zoh:
    predict and correct before the law; euler: after it), law, limits, delayed-input buffer."""
    n = ctrl.order
    eso = ctrl.eso
    if ctrl.form == "incremental":
        full = ctrl._full(state)
    else:
        full = state.xhat
    ym = y - rho[0] if ctrl.form == "error" else y
    if ctrl.discretization == "zoh":
        new = eso.correct(eso.predict(full, u_last, state.t), ym)
        law_at = new
    else:
        law_at = full
    if ctrl.form == "incremental":
        # the increment of the law, from the change of the estimate and of the reference
        dv = (ctrl._sef(rho[:n] - law_at[:n]) - ctrl._sef(state.rprev[:n] - full[:n])
              + rho[n] - state.rprev[n] - (law_at[n] - full[n])) / ctrl.b0
        v = state.v + dv
    else:
        v = ctrl.control(law_at, rho)
    u = ctrl._limit(v, state.u)
    _, u_next, buf = ctrl._plant_inputs(state, u)
    if ctrl.discretization == "euler":
        new = eso.euler_update(full, ym, u_next, state.t)
    if ctrl.form == "incremental":
        # keep v = law(new estimate, rho): for zoh law_at is the new estimate already
        if ctrl.discretization == "euler":
            v = v + (ctrl._sef(rho[:n] - new[:n]) - ctrl._sef(rho[:n] - full[:n])
                     - (new[n] - full[n])) / ctrl.b0
        return u, LADRCState(xhat=new[:n], u=u, t=t_new, td=td, ubuf=buf, v=v, rprev=rho)
    return u, LADRCState(xhat=new, u=u, t=t_new, td=td, ubuf=buf)


def make_state(ctrl, xhat, y0, u0, t0, rho0, dy0):
    """The :class:`LADRCState` of ``ctrl`` for the estimate ``xhat`` (TD, delay buffer and the
    incremental / transfer-function forms' extra state at rest)."""
    dtype = xhat.dtype
    n = ctrl.order
    td = None
    if ctrl.td_speed is not None:
        td = jnp.stack([y0, dy0[0] if dy0.ndim and dy0.shape[0] else jnp.zeros((), dtype)])
    if getattr(ctrl, "r_tau", None) is not None:  # the prefilter's stages, at rest at y0
        td = jnp.full((n,), y0, dtype)
    ubuf = jnp.full((ctrl.delay_steps,), u0, dtype) if ctrl.delay_steps else None
    if ctrl.form == "incremental":
        v = ctrl.control(xhat, rho0)
        return LADRCState(xhat=xhat[:n], u=u0, t=t0, td=td, ubuf=ubuf, v=v, rprev=rho0)
    if ctrl.form == "transfer_function":
        K = _linear.law_gains(ctrl, dtype)
        xfp = jnp.zeros((n + 1,), dtype).at[0].set(y0).at[n].set(-ctrl.b0 * u0)
        N = n + 1
        hist = jnp.stack([jnp.full((N,), -K @ xfp), jnp.full((N,), y0), jnp.full((N,), u0)])
        return LADRCState(xhat=jnp.zeros((n + 1,), dtype), u=u0, t=t0, td=td, ubuf=ubuf,
                          hist=hist)
    return LADRCState(xhat=xhat, u=u0, t=t0, td=td, ubuf=ubuf)


def prefilter_step(ctrl, s_prev, r0, dtype):
    """One sample of the 2-DOF reference prefilter of ``ctrl`` (``r_tau``, see
    :class:`jadrc.LADRC`): the new stages ``s_1..s_n`` from the previous ones and the reference
    ``r0`` (``s_j = a s_j + (1 - a) s_(j-1)``, ``s_0 = r0``, ``a = exp(-dt / r_tau)``), and the
    law's reference vector ``[s_n, s_n', ..., s_n^(n)]``, the cascade's exact derivatives
    ``s_n^(i) = r_tau^-i sum_j (-1)^j C(i, j) s_(n-i+j)``."""
    n = ctrl.order
    T = ctrl.r_tau.astype(dtype)
    a = jnp.exp(-ctrl.dt / T)
    stages = [r0]
    for j in range(n):
        stages.append(a * s_prev[j] + (1 - a) * stages[-1])
    rho = [sum((-1) ** j * math.comb(i, j) * stages[n - i + j] for j in range(i + 1)) / T**i
           for i in range(n + 1)]
    return jnp.stack(stages[1:]), jnp.stack(rho)


def check_prefilter(ctrl, r_tau, td_speed):
    """``r_tau`` as a leaf, or a ValueError naming why this controller cannot take it."""
    from .._validate import as_param

    if ctrl.dt is None:
        raise ValueError("the reference prefilter (r_tau) needs a discrete controller (give dt)")
    if td_speed is not None:
        raise ValueError("r_tau (the linear reference prefilter) and td_speed (Han's tracking "
                         "differentiator) both shape the reference: give one")
    if ctrl.form == "error":
        raise ValueError("r_tau needs a two-degree-of-freedom form: the error form feeds the "
                         "observer y - r (use form = 'positional')")
    return as_param("r_tau", r_tau, positive=True)
