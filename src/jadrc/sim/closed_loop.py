"""The closed loop as one jitted ``lax.scan`` over controller samples.

Per sample ``k`` (``t_k = k dt``):

1. measure ``y_k = output(x_k) + noise_k``;
2. controller step ``u_k, state = ctrl.step(state, y_k, [r, r', ..., r^(n)](t_k))`` (the
   controller clips ``u`` and feeds the clipped value to its ESO);
3. the plant (its own actuator nonlinearities, e.g. a dead zone, included) is integrated over
   ``[t_k, t_k + dt]`` by fixed-step RK4 with ``substeps`` substeps, ``u_k`` held (ZOH) and the
   disturbance ``w(t)`` evaluated at the RK4 stage times.

A continuous-time controller (``dt=None``) is integrated jointly with the plant by the same RK4,
with ``u`` a continuous function of its state and the measurement held over each step.

A run whose state leaves the plant's ``divergence_bound`` (or turns non-finite) is flagged
``metrics.diverged`` and frozen from then on, so a batch or an optimizer never sees a NaN.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .._guard import guard_tree
from .._resources import check_fits
from .._rk4 import rk4, stage_times
from .._validate import check_choice, check_dt, check_positive_int
from ..control.base import AbstractController
from ..plants.base import AbstractPlant
from ..signals import Constant, Signal, WhiteNoise
from . import metrics as _metrics
from ._loop import benign, block_size, freeze, scan_samples, sqrt_block, state_limit, tree_ok

__all__ = ["simulate", "SimResult", "check_steps", "trajectory_bytes", "MAX_STEPS"]

SAVE_MODES = ("full", "metrics")


class SimResult(eqx.Module):
    """Trajectories (``None`` with ``save="metrics"``) and online metrics of one run.

    Shapes (T samples, m outputs, p inputs, q disturbances): ``t`` (T,), ``y`` and ``y_meas``
    (T, m), ``r`` (T, m) reference values, ``u`` (T, p), ``x`` (T, n_states) plant state at
    ``t_k``, ``xhat`` (T, n_est) the estimate the controller used at ``t_k``, ``f`` (T, m) the
    true total disturbance ``y^(n) - b0 u`` at ``t_k``, ``ext`` (T, n_est) the true extended
    state ``[y, y', ..., y^(n-1), f]`` that ``xhat`` estimates, ``w`` (T, q) the disturbance.
    """

    t: jax.Array | None
    y: jax.Array | None
    y_meas: jax.Array | None
    u: jax.Array | None
    r: jax.Array | None
    x: jax.Array | None
    xhat: jax.Array | None
    f: jax.Array | None
    ext: jax.Array | None
    w: jax.Array | None
    metrics: _metrics.Metrics


def _as_signal(name, s):
    if s is None:
        return None
    if isinstance(s, Signal):
        return s
    if isinstance(s, (int, float)) or hasattr(s, "shape"):
        return Constant(s)
    raise ValueError(f"{name} must be a jadrc.signals.Signal or a number, got {s!r}")


def simulate(plant: AbstractPlant, controller: AbstractController, *, t_final: float,
             reference: Signal | float = 0.0, disturbance: Signal | float | None = None,
             noise: WhiteNoise | None = None, key: jax.Array | None = None,
             dt: float | None = None, substeps: int = 1, x0=None, save: str = "full",
             save_every: int = 1, checkpoint: bool = False,
             divergence_bound: float | None = None, settle_band: float = 0.02,
             window: tuple[float, float] | None = None, noise_twin: bool = False,
             controller_state=None) -> SimResult:
    """Simulate the closed loop ``plant`` + ``controller`` over ``[0, t_final)``.

    Keyword-only options:

    * ``reference``: a :class:`~jadrc.signals.Signal` (vector-valued via ``Stack`` for several
      outputs) or a number; its derivatives up to the controller's order feed the feedforward.
    * ``disturbance``: a Signal for the plant's disturbance input(s) ``w``, or None.
    * ``noise``: a :class:`~jadrc.signals.WhiteNoise` added to the measured output, with PRNG
      ``key`` (default ``PRNGKey(0)``); the same key gives the same noise.
    * ``dt``: the sample time; defaults to ``controller.dt`` (required for a continuous
      controller, where it is the integration step).
    * ``substeps``: RK4 substeps of the plant per sample.
    * ``x0``: initial plant state (default: the plant's rest state).
    * ``save``: ``"full"`` (trajectories) or ``"metrics"`` (online metrics only, O(1) memory).
    * ``save_every``: keep every k-th sample of the trajectories.
    * ``checkpoint``: rematerialize blocks of ~sqrt(T) steps under reverse-mode autodiff
      (``jax.checkpoint``): memory O(sqrt(T)) instead of O(T).
    * ``divergence_bound``: overrides the plant's bound on |x| and |y|.
    * ``settle_band``, ``window``: see :mod:`jadrc.sim.metrics`.
    * ``noise_twin``: run a noise-free loop and, in lockstep, the same loop with the ``noise``
      (common random numbers).  Trajectories and metrics are then those of the noise-free run;
      ``metrics.u_noise_var`` / ``u_noise_tv`` measure the noise-induced control
      ``du = u_noisy - u_clean``, and a divergence of either run is flagged.
    * ``controller_state``: the controller's initial state (default ``controller.init(y0)``),
      e.g. ``controller.init_bumpless(y, u)`` to take over a running loop without a bump.

    Works under ``jit``, ``vmap``, ``grad`` and ``jacfwd`` in float32 and float64.
    """
    t_final = check_dt("t_final", t_final, allow_none=False)
    cdt = controller.dt
    if cdt is None:
        dt = check_dt("dt", dt, allow_none=False)
    elif dt is not None and abs(check_dt("dt", dt) - cdt) > 1e-12 * cdt:
        raise ValueError(f"dt={dt} differs from the controller's sample time {cdt}; leave dt unset")
    else:
        dt = cdt
    substeps = check_positive_int("substeps", substeps)
    save_every = check_positive_int("save_every", save_every)
    check_choice("save", save, SAVE_MODES)
    if noise is not None and not isinstance(noise, WhiteNoise):
        raise ValueError(f"noise must be a jadrc.signals.WhiteNoise or None, got {noise!r}")
    if noise_twin and noise is None:
        raise ValueError("noise_twin=True needs noise (a jadrc.signals.WhiteNoise)")
    if controller.n_outputs != plant.n_outputs or controller.n_inputs != plant.n_inputs:
        raise ValueError(
            f"controller is {controller.n_outputs}-output/{controller.n_inputs}-input but the "
            f"plant is {plant.n_outputs}-output/{plant.n_inputs}-input")
    pdt = plant.dt
    if pdt is not None and abs(pdt - dt) > 1e-12 * dt:
        raise ValueError(f"the plant's input delay line is sampled at dt={pdt} but the loop runs "
                         f"at dt={dt}; build it with the loop's sample time")
    if pdt is not None and controller.dt is None:
        raise ValueError("a plant with an input delay line needs a discrete controller")
    steps = check_steps(t_final, dt)
    if save == "full":
        check_fits(f"save='full' over {steps:,} samples",
                   trajectory_bytes(plant, controller, steps, save_every),
                   "use save='metrics' (online metrics, O(1) memory), save_every=k (every k-th "
                   "sample) or a shorter t_final")
    reference = _as_signal("reference", reference)
    disturbance = _as_signal("disturbance", disturbance)
    if key is None:
        key = jax.random.PRNGKey(0)
    bound = plant.divergence_bound if divergence_bound is None else float(divergence_bound)
    if window is None:
        window = (-jnp.inf, jnp.inf)
    window = tuple(jnp.asarray(v, jnp.result_type(float)) for v in window)
    if len(window) != 2:
        raise ValueError("window must be a pair (t_start, t_end)")
    return _simulate(plant, controller, reference, disturbance, noise, key, x0, window,
                     jnp.asarray(settle_band, jnp.result_type(float)), controller_state,
                     dt=dt, steps=steps, substeps=substeps, save=save, save_every=save_every,
                     checkpoint=bool(checkpoint), bound=float(bound),
                     noise_twin=bool(noise_twin))


def _stored(tree, t):
    """``tree``'s floating leaves divided by a 1.0 that XLA cannot fold (computed from the
    step's time ``t``): the same values bit for bit (``x / 1 == x`` in IEEE arithmetic, inf and
    NaN included; subnormals flush to zero, as in every arithmetic op of XLA's CPU code), but a
    division is an op that XLA's CPU fusion never duplicates.  Without it every carried value
    that reads the new plant state (each state component, the divergence flag, its time) is a
    loop fusion that recomputes the whole plant step (an RK4 each); with it the plant step is
    computed once and stored.  Used by the sweeps' structure-of-arrays path only: on the
    vmapped general loop (the default objective, 8-16 lanes) it measured no faster."""
    one = 1.0 + 0.0 * t
    return jax.tree.map(
        lambda a: a / one.astype(a.dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)


def _signals(reference, disturbance, R, m, q, dtype):
    """``w_at(t)`` (q,) and ``r_at(t)`` (m, R+1): the disturbance and the reference with its
    derivatives."""

    def w_at(t):
        if disturbance is None:
            return jnp.zeros((q,), dtype)
        return jnp.broadcast_to(jnp.asarray(disturbance(t), dtype), (q,))

    def r_at(t):
        d = jnp.asarray(reference.derivatives(t, R), dtype)  # (R+1,) or (R+1, m)
        d = d.reshape((R + 1, -1))
        return jnp.broadcast_to(d, (R + 1, m)).T  # (m, R+1)

    return w_at, r_at


#: the most samples one run may have (the sample index is a 32-bit integer)
MAX_STEPS = 2**31 - 2**16


def check_steps(t_final: float, dt: float) -> int:
    """The number of samples of a run over ``[0, t_final)`` at ``dt``, checked."""
    n = t_final / dt
    if not n < MAX_STEPS:
        raise ValueError(f"t_final={t_final:g} s at dt={dt:g} s is {n:.3g} samples; a run has at "
                         f"most {MAX_STEPS:,} samples: shorten t_final or lengthen dt")
    steps = int(round(n))
    if steps < 1:
        raise ValueError(f"t_final={t_final} is shorter than one sample (dt={dt})")
    return steps


def trajectory_bytes(plant, controller, steps: int, save_every: int = 1) -> int:
    """About the bytes of the trajectories of ``simulate(..., save="full")``."""
    m, p, q = plant.n_outputs, plant.n_inputs, plant.n_disturbances
    n_est = m * (controller.reference_order + 1)
    per_sample = 1 + 4 * m + p + plant.n_states + 2 * n_est + q
    item = jnp.dtype(jnp.result_type(float)).itemsize
    return int(-(-steps // save_every) * per_sample * item)


def _make_loop(plant, controller, reference, disturbance, noise, key, x0, window, band,
               cstate0=None, *, dt, steps, substeps, save, bound, noise_twin,
               materialize=False):
    """The loop of one run as ``(carry0, step, finish)``: ``carry, out = step(carry, k)`` for the
    sample index ``k`` (steps ``k >= steps`` are padding and change nothing) and
    ``metrics = finish(carry)``.  :func:`_simulate` scans it; :mod:`jadrc.sweep` vmaps it.

    ``materialize`` (the sweeps' structure-of-arrays path): the plant's new state is stored
    once per step before the divergence test and the freeze read it (see :func:`_stored`), and
    every step is taken as real: the caller scans exactly ``steps`` steps (no padding)."""
    dtype = jnp.result_type(float)
    m, p, q = plant.n_outputs, plant.n_inputs, plant.n_disturbances
    R = controller.reference_order
    continuous = controller.dt is None

    if x0 is None:
        x0 = plant.initial_state()
    x0 = jnp.asarray(x0, dtype).reshape((plant.n_states,))
    y0 = plant.output(x0)
    t_end = (steps - 1) * dt

    _, r_at = _signals(reference, disturbance, R, m, q, dtype)
    r_end = r_at(jnp.asarray(t_end, dtype))[:, 0]
    r_start = r_at(jnp.zeros((), dtype))
    if cstate0 is None:
        cstate0 = controller.init(y0[0] if m == 1 else y0,
                                  r0=r_start[0] if m == 1 else r_start)
    h = dt / substeps
    big = state_limit(dtype)

    guarded = (plant, controller, reference, disturbance, x0, cstate0, y0, r_end, window, band)

    def step(carry, inp):
        # ``inp`` is the sample index k, or (k, v) with the noise sample v drawn beforehand for
        # a whole block (:func:`noise_block`).  Every input of the step passes the gradient
        # guard: the derivative that leaves a step is finite even where a diverging step
        # overflowed (see jadrc._guard)
        k, v = inp if isinstance(inp, tuple) else (inp, None)
        return _step(*guard_tree(guarded), guard_tree(carry), k, v)

    def _step(plant, controller, reference, disturbance, x0, cstate0, y0, r_end, window, band,
              carry, k, v_drawn):
        w_at, r_at = _signals(reference, disturbance, R, m, q, dtype)
        umin, umax = controller.limits()

        def substep_loop(body, z):
            # a handful of substeps is unrolled (a while loop per sample costs more than it saves)
            if substeps <= 8:
                for i in range(substeps):
                    z = body(i, z)
                return z
            return jax.lax.fori_loop(0, substeps, body, z)

        def plant_step(x, u, k):
            x, u = plant.sample_input(x, u)  # a discrete part of the plant (e.g. a delay line)

            def body(i, xx):
                ti, tm, te = stage_times(k, i, substeps, dt, dtype)
                return rk4(lambda s, z: plant.dynamics(s, z, u, w_at(s)), xx, ti, h, (tm, te))

            return substep_loop(body, x)

        def advance(x, cs, v, k, rk):
            """One sample of the loop from (x, cs) with measurement noise v."""
            y_meas = plant.output(x) + v
            if continuous:
                u = controller.sim_output(cs, rk)

                def joint(s, z):
                    xx, cc = z
                    uu = controller.sim_output(cc, r_at(s))
                    # the ESO sees the continuous output; the noise sample is held over the step
                    return (plant.dynamics(s, xx, uu, w_at(s)),
                            controller.sim_derivative(cc, plant.output(xx) + v, uu, s, r_at(s)))

                def body(i, z):
                    ti, tm, te = stage_times(k, i, substeps, dt, dtype)
                    return rk4(joint, z, ti, h, (tm, te))

                x_new, cs_new = substep_loop(body, (x, cs))
                xhat = controller.estimate(cs)
            else:
                u, cs_new = controller.sim_step(cs, y_meas, rk)
                x_new = plant_step(x, u, k)
                xhat = controller.aligned_estimate(cs, cs_new)
            if materialize:
                x_new = _stored(x_new, t)
            ok = (tree_ok(x_new, bound) & tree_ok(plant.output(x_new), bound)
                  & tree_ok((cs_new, u)))
            return y_meas, u, x_new, cs_new, xhat, ok

        # the divergence time is the divergence flag too (NaN: not diverged): one carried value
        # and one test per step instead of two (each a loop fusion that redoes the test)
        x, cs, twin, acc, t_div = carry
        diverged = ~jnp.isnan(t_div)
        t = k.astype(dtype) * dt
        # every step is real where the caller scans exactly ``steps`` of them (the sweeps'
        # structure-of-arrays loop): one test less in each of the step's loop fusions
        valid = jnp.array(True) if materialize else k < steps
        y_true = plant.output(x)
        v = jnp.zeros((m,), dtype)
        if v_drawn is not None:
            v = v_drawn
        elif noise is not None:
            v = noise.sample(key, k, dt, (m,)).astype(dtype)
        rk = r_at(t)
        active = valid & ~diverged
        in_window = (t >= window[0]) & (t < window[1])
        # a frozen (or padding) step runs from the initial state, whose values are benign: the
        # frozen state may be huge, and inf/NaN in a discarded branch would still poison the
        # gradient (0 * inf); the double-where pattern
        xa, csa = benign(active, x, x0), benign(active, cs, cstate0)
        if noise_twin:
            # the main run is noise-free; the twin gets the noise: du = u_noisy - u_clean
            y_meas, u, x_new, cs_new, xhat, ok = advance(xa, csa, jnp.zeros_like(v), k, rk)
            xn, csn, nacc = twin
            _, un, xn_new, csn_new, _, okn = advance(benign(active, xn, x0),
                                                     benign(active, csn, cstate0), v, k, rk)
            ok = ok & okn
            twin = (freeze(active, xn_new, xn, bound), freeze(active, csn_new, csn, big),
                    _metrics.update_noise_acc(nacc, du=un - u, active=active,
                                              in_window=in_window))
        else:
            y_meas, u, x_new, cs_new, xhat, ok = advance(xa, csa, v, k, rk)
        newly = active & ~ok
        x_next = freeze(active, x_new, x, bound)
        cs_next = freeze(active, cs_new, cs, big)
        t_div_next = jnp.where(newly, t, t_div)
        saturated = (u >= umax) | (u <= umin)
        acc = _metrics.update_acc(acc, t=t, dt=dt, y=y_true, r=rk[:, 0], u=u,
                                  saturated=saturated, active=active, valid=valid,
                                  in_window=in_window, r_end=r_end, y0=y0, band=band,
                                  bound=bound)
        out = None
        if save == "full":
            # after a divergence the trajectories hold the frozen state and the last control
            prev_u = carry[3].u.prev
            u = jnp.where(active, u, prev_u)
            y_meas = jnp.where(active, y_meas, y_true + v)
            xhat = jnp.where(active, xhat, controller.estimate(cs))
            wk = w_at(t)
            ydn = plant.output_derivatives(t, x, u, wk, R)
            f = controller.total_disturbance(ydn, u)
            ext = controller.true_extended_state(ydn, u)
            out = dict(t=t, y=y_true, y_meas=y_meas, u=u, r=rk[:, 0], x=x, xhat=xhat, f=f,
                       ext=ext, w=wk)
        return (x_next, cs_next, twin, acc, t_div_next), out

    acc0 = _metrics.init_acc(m, p, _initial_u(cstate0, p, dtype), dtype)
    twin0 = (x0, cstate0, _metrics.init_noise_acc(p, dtype)) if noise_twin else None
    carry0 = (x0, cstate0, twin0, acc0, jnp.asarray(jnp.nan, dtype))

    def finish(carry):
        _, _, twinT, accT, tdivT = carry
        return _metrics.finalize(accT, r_end=r_end, y0=y0, diverged=~jnp.isnan(tdivT),
                                 t_diverged=tdivT,
                                 t_final=steps * dt, bound=bound,
                                 noise_acc=None if twinT is None else twinT[2])

    return carry0, step, finish


@eqx.filter_jit
def _simulate(plant, controller, reference, disturbance, noise, key, x0, window, band, cstate0,
              *, dt, steps, substeps, save, save_every, checkpoint, bound, noise_twin):
    carry0, step, finish = _make_loop(
        plant, controller, reference, disturbance, noise, key, x0, window, band, cstate0, dt=dt,
        steps=steps, substeps=substeps, save=save, bound=bound, noise_twin=noise_twin)
    g = save_every if save_every > 1 else None
    block = block_size(steps, g or 1, sqrt_block(steps) if checkpoint else NOISE_BLOCK)
    carryT, outs = scan_samples(step, carry0, steps, block=block, group=g,
                                checkpoint=checkpoint,
                                block_inputs=noise_block(noise, key, dt, plant.n_outputs))
    metrics = finish(carryT)
    if outs is None:
        return SimResult(None, None, None, None, None, None, None, None, None, None, metrics)
    return SimResult(t=outs["t"], y=outs["y"], y_meas=outs["y_meas"], u=outs["u"], r=outs["r"],
                     x=outs["x"], xhat=outs["xhat"], f=outs["f"], ext=outs["ext"], w=outs["w"],
                     metrics=metrics)


#: the most samples whose noise is drawn at once.  A block's noise and the hash's intermediates
#: are held per run while the block runs: a vmapped batch with its own key per run pays for
#: them per run (float64, measured: 0.87 KB per run at 16 samples, 10 KB at 256, 200 KB at
#: 5000); 16 is as fast as 256 or 8192 on the default objective
NOISE_BLOCK = 16


def noise_block(noise, key, dt, m):
    """``kb -> v``: the measurement noise ``v`` (len(kb), m) of a block of sample indices,
    drawn at once, vectorized (sample k is still ``noise.sample(key, k)``: the values drawn per
    step); None without noise.  On CPU the PRNG's hash is a loop: once per block instead of
    once per sample makes a noisy loop about twice as fast."""
    if noise is None:
        return None
    dtype = jnp.result_type(float)
    return lambda kb: jax.vmap(lambda k: noise.sample(key, k, dt, (m,)).astype(dtype))(kb)


def _initial_u(cstate, p, dtype):
    u = getattr(cstate, "u", None)
    if u is None:
        return jnp.zeros((p,), dtype)
    return jnp.broadcast_to(jnp.asarray(u, dtype), (p,))
