"""The continuous-time closed loop as one ODE (or SDE) solved by diffrax.

State ``z = (x, xhat, q)``: plant state, the ESO of a continuous :class:`jadrc.LADRC`
(``dt=None``) and three running integrals ``q = (ISE, IAE, effort)``:

    x'    = f(t, x, u, w(t)),                      u = sat(law(xhat, [r, ..., r^(n)](t)))
    xhat' = ESO(xhat, y + v, u),                   y = output(x)
    q'    = (e^2, |e|, u^2),                       e = r - y

With ``measurement_psd`` (two-sided PSD ``S`` of white measurement noise ``v``) and/or
``process_psd`` (white noise of PSD ``Q`` added to the plant's disturbance input), the loop is the
Ito SDE ``dz = F dt + G dW`` with ``G = [E sqrt(Q); L sqrt(S)]`` (additive noise), solved by a
fixed-step SDE solver on a :class:`diffrax.VirtualBrownianTree` (the same key gives the same path).

Fixed-step (``adaptive=False``) and adaptive (PID step-size control) solvers are available; the
solve is differentiable (``diffrax.RecursiveCheckpointAdjoint``: memory O(sqrt(steps))).  A run
whose state leaves the plant's ``divergence_bound`` ``B`` stops there (a diffrax event) and is
flagged ``diverged``; the saved values after it repeat the last finite sample (never NaN), and
its ``ise`` / ``iae`` are those of the worst error ``|r| + B`` over the horizon plus over the
time after the stop (worse than any run within the bound; zero gradient), as in
:mod:`jadrc.sim.metrics`.

This is the reference the sampled-data ``lax.scan`` path is cross-validated against (see
``tests/test_theory.py``): the scan with the continuous controller converges to it at order 4
(RK4), the discrete ZOH controller at order 1 in ``dt``.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from .._guard import guard_tree
from .._validate import check_dt
from ..signals import Constant, Signal

__all__ = ["simulate_ode", "ODEResult", "SOLVERS"]

SOLVERS = {"tsit5": diffrax.Tsit5, "dopri5": diffrax.Dopri5, "dopri8": diffrax.Dopri8,
           "heun": diffrax.Heun, "euler": diffrax.Euler, "kvaerno5": diffrax.Kvaerno5}
SDE_SOLVERS = ("euler", "heun")


class ODEResult(eqx.Module):
    """Samples at ``t`` of the output ``y``, reference ``r``, control ``u``, plant state ``x`` and
    estimate ``xhat``; exact integrals ``ise``, ``iae``, ``effort`` over ``[0, t_final]``;
    ``diverged`` / ``t_diverged``; ``steps`` (accepted solver steps)."""

    t: jax.Array
    y: jax.Array
    r: jax.Array
    u: jax.Array
    x: jax.Array
    xhat: jax.Array
    ise: jax.Array
    iae: jax.Array
    effort: jax.Array
    diverged: jax.Array
    t_diverged: jax.Array
    steps: jax.Array


def _signal(s):
    if s is None:
        return None
    return s if isinstance(s, Signal) else Constant(s)


def simulate_ode(plant, controller, *, t_final, reference=0.0, disturbance=None, x0=None,
                 solver="tsit5", adaptive=True, rtol=1e-7, atol=1e-9, dt0=None, n_save=501,
                 measurement_psd=None, process_psd=None, key=None, max_steps=1_000_000,
                 divergence_bound=None):
    """Solve the continuous closed loop ``plant`` + continuous ``controller`` (see module).

    ``solver``: one of :data:`SOLVERS` (SDEs: ``euler`` or ``heun``); ``adaptive=False`` uses the
    constant step ``dt0``; ``n_save`` equally spaced output samples over ``[0, t_final]``.
    """
    if controller.dt is not None:
        raise ValueError("simulate_ode needs a continuous controller (dt=None); the sampled "
                         "controller runs in jadrc.simulate")
    t_final = check_dt("t_final", t_final, allow_none=False)
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {', '.join(map(repr, SOLVERS))}, got {solver!r}")
    sde = measurement_psd is not None or process_psd is not None
    if sde:
        if solver not in SDE_SOLVERS:
            raise ValueError(f"with noise (an SDE) solver must be one of {SDE_SOLVERS}, "
                             f"got {solver!r}")
        if adaptive:
            raise ValueError("with noise (an SDE) use adaptive=False and a fixed dt0")
    if not adaptive and dt0 is None:
        raise ValueError("adaptive=False needs dt0 (the fixed step)")
    if dt0 is not None:
        dt0 = check_dt("dt0", dt0)
    n_save = int(n_save)
    if n_save < 2:
        raise ValueError(f"n_save must be >= 2, got {n_save}")
    bound = plant.divergence_bound if divergence_bound is None else float(divergence_bound)
    return _solve(plant, controller, _signal(reference), _signal(disturbance), x0,
                  measurement_psd, process_psd,
                  jax.random.PRNGKey(0) if key is None else key, t_final=t_final,
                  solver=solver, adaptive=bool(adaptive), rtol=float(rtol), atol=float(atol),
                  dt0=dt0, n_save=n_save, max_steps=int(max_steps), bound=float(bound),
                  sde=sde)


@eqx.filter_jit
def _solve(plant, controller, reference, disturbance, x0, mpsd, ppsd, key, *, t_final, solver,
           adaptive, rtol, atol, dt0, n_save, max_steps, bound, sde):
    # the gradient guard on every input (as in jadrc.sim.closed_loop): the adjoint of a run that
    # diverged multiplies zero cotangents by huge Jacobians, and 0 * inf must not reach them
    plant, controller, reference, disturbance, x0 = guard_tree(
        (plant, controller, reference, disturbance, x0))
    dtype = jnp.result_type(float)
    R = controller.reference_order
    q = plant.n_disturbances
    if x0 is None:
        x0 = plant.initial_state()
    x0 = jnp.asarray(x0, dtype).reshape((plant.n_states,))
    y0 = plant.output(x0)
    c0 = controller.init(y0[0], r0=jnp.asarray(reference.derivatives(0.0, R), dtype).reshape(-1))
    xh0 = c0.xhat
    nx, ne = x0.shape[0], xh0.shape[0]

    def r_at(t):
        return jnp.asarray(reference.derivatives(t, R), dtype).reshape((1, R + 1))

    def w_at(t):
        if disturbance is None:
            return jnp.zeros((q,), dtype)
        return jnp.broadcast_to(jnp.asarray(disturbance(t), dtype), (q,))

    def split(z):
        return z[:nx], z[nx:nx + ne]

    def control(t, xh):
        state = eqx.tree_at(lambda s: s.xhat, c0, xh)
        return controller.sim_output(state, r_at(t))

    def drift(t, z, args):
        z = guard_tree(z)
        x, xh = split(z)
        u = control(t, xh)
        y = plant.output(x)
        state = eqx.tree_at(lambda s: s.xhat, c0, xh)
        dxh = controller.sim_derivative(state, y, u, t, r_at(t)).xhat
        e = r_at(t)[0, 0] - y[0]
        dq = jnp.stack([e * e, jnp.abs(e), u[0] * u[0]])
        return jnp.concatenate([plant.dynamics(t, x, u, w_at(t)), dxh, dq])

    z0 = jnp.concatenate([x0, xh0, jnp.zeros(3, dtype)])
    terms = diffrax.ODETerm(drift)
    if sde:
        cols = []
        if ppsd is not None:
            E = plant.disturbance_matrix
            if E is None:
                raise ValueError("process_psd needs a plant with a disturbance matrix E "
                                 "(e.g. LTIPlant)")
            G = jnp.zeros((z0.shape[0], q), dtype).at[:nx].set(
                jnp.asarray(E, dtype) * jnp.sqrt(jnp.asarray(ppsd, dtype)))
            cols.append(G)
        if mpsd is not None:
            L = controller.eso.continuous_gains().astype(dtype)
            Gm = jnp.zeros((z0.shape[0], 1), dtype).at[nx:nx + ne, 0].set(
                L * jnp.sqrt(jnp.asarray(mpsd, dtype)))
            cols.append(Gm)
        G = jnp.concatenate(cols, axis=1)
        bm = diffrax.VirtualBrownianTree(0.0, t_final, tol=dt0 / 4, shape=(G.shape[1],),
                                         key=key)
        terms = diffrax.MultiTerm(terms, diffrax.ControlTerm(
            lambda t, z, args: G, bm))
    ts = jnp.linspace(0.0, t_final, n_save, dtype=dtype)
    controller_ = (diffrax.PIDController(rtol=rtol, atol=atol) if adaptive
                   else diffrax.ConstantStepSize())

    def escaped(t, z, args, **kwargs):
        x, _ = split(z)
        return ~(jnp.all(jnp.abs(x) <= bound) & jnp.all(jnp.abs(plant.output(x)) <= bound))

    sol = diffrax.diffeqsolve(
        terms, SOLVERS[solver](), 0.0, t_final, dt0, z0, saveat=diffrax.SaveAt(ts=ts, t1=True),
        stepsize_controller=controller_, adjoint=diffrax.RecursiveCheckpointAdjoint(),
        max_steps=max_steps, throw=False, event=diffrax.Event(escaped))
    ys = sol.ys[:-1]
    ok_rows = jnp.all(jnp.isfinite(ys), axis=1)
    # forward-fill the rows after a stop with the last finite one
    idx = jax.lax.cummax(jnp.where(ok_rows, jnp.arange(ys.shape[0]), 0), axis=0)
    ys = jnp.where(ok_rows[:, None], ys, ys[idx])
    ys = jnp.nan_to_num(ys)
    stopped = sol.result != diffrax.RESULTS.successful
    zT = jnp.where(stopped, ys[-1], jnp.nan_to_num(sol.ys[-1]))
    t_div = jnp.where(stopped, ts[jnp.clip(jnp.sum(ok_rows), 0, n_save - 1)], jnp.nan)
    x, xh = ys[:, :nx], ys[:, nx:nx + ne]
    u = jax.vmap(control)(ts, xh)
    y = jax.vmap(plant.output)(x)
    r = jax.vmap(lambda t: r_at(t)[:, 0])(ts)
    # a stopped (diverged) run scores worse than any run that stays within the bound B, as in
    # jadrc.sim.metrics: the worst error |r| + B integrated over the horizon, plus over the time
    # after the stop (constant in the parameters: zero gradient)
    trap = jax.scipy.integrate.trapezoid
    worst = jax.lax.stop_gradient(jnp.abs(r[:, 0]) + bound)
    after = ts >= jnp.where(stopped, t_div, jnp.inf)
    pen_ise = trap(worst**2, ts) + trap(jnp.where(after, worst**2, 0.0), ts)
    pen_iae = trap(worst, ts) + trap(jnp.where(after, worst, 0.0), ts)
    ise = jnp.where(stopped, pen_ise, zT[-3])
    iae = jnp.where(stopped, pen_iae, zT[-2])
    return ODEResult(t=ts, y=y, r=r, u=u, x=x, xhat=xh, ise=ise, iae=iae, effort=zT[-1],
                     diverged=stopped, t_diverged=t_div, steps=sol.stats["num_accepted_steps"])
