"""optax's L-BFGS step of a :class:`~jadrc.tune.Problem`: one jitted iteration (value, gradient
and zoom line search) that simulates through host callbacks.

The step calls the simulation through host callbacks into the problem's own compiled
value-and-gradient (``tune.mode``) and value programs, so that the step itself compiles optax's
arithmetic only: the closed loop is compiled once per run, not again inside the line search (and
its trial gradients are taken in the configured mode too).

* The last few simulated points are remembered: the search's accepted trial is the next
  iteration's start, which then costs no second simulation (the same values).
* A stalled iteration (its cost did not improve on the run's best by ``min_delta``: the
  comparison :func:`jadrc.tune.optimize.run_lbfgs` makes, done here on the host from the cost at
  the start before the search) gets a line search of at most :data:`LBFGS_STALLED_TRIALS` trial
  points, the others :data:`LBFGS_LINESEARCH_STEPS`.  Such a search that finds no decrease ends
  the run; at the noise floor it would otherwise try all its points for nothing.  The cap is a
  value the first callback returns into the step (optax only compares it): one compilation.
* The step holds host callbacks, so JAX's persistent cache cannot keep it: every run compiles
  it (0.5-0.9 s).  :meth:`LbfgsStep.prepare` compiles it in a thread while the caller goes on
  (autotune: while the start point is simulated; XLA releases Python's lock while it
  compiles; other compilations wait for it, :func:`jadrc.io.xla_cache.serialize_compiles`);
  the first call simulates its start's value and gradient before it waits for the
  thread (the step's first callback then finds them).
"""

from __future__ import annotations

import math
import threading

import jax
import jax.numpy as jnp
import numpy as np
import optax

__all__ = ["LBFGS_LINESEARCH_STEPS", "LBFGS_STALLED_TRIALS", "LbfgsStep"]

#: the most trial points of one L-BFGS line search (optax's default); a search that uses them
#: all found no decrease: the objective's floating-point noise floor (see run_lbfgs)
LBFGS_LINESEARCH_STEPS = 20
#: the most trial points of a line search from a stalled iteration (see the module)
LBFGS_STALLED_TRIALS = 5


def lbfgs(max_trials):
    """optax's L-BFGS with its zoom line search of at most ``max_trials`` trial points."""
    return optax.lbfgs(linesearch=optax.scale_by_zoom_linesearch(
        max_linesearch_steps=max_trials, initial_guess_strategy="one"))


class LbfgsStep:
    """``step(z, state, stall_at) -> (J, aux, g, z_new, state, n_ls, n_sim)`` for ``problem``:
    the cost, its aux and gradient at ``z``, the next point, the optimizer state (``None``: a
    fresh one), the line search's trial count and the value-and-gradients it simulated
    (``n_sim <= 1 + n_ls``)."""

    #: simulated points remembered
    MEMO = 4

    def __init__(self, problem):
        self.problem = problem
        self.opt = lbfgs(LBFGS_LINESEARCH_STEPS)
        self.step = jax.jit(self._update)
        self.memo = {}
        self.stall_at, self.n_sim = math.inf, 0
        self._compiled = None  # prepare's executable (or the exception it met)
        self._compiling = None  # prepare's thread

    def _fresh(self, z):
        # optax's initial state has weak-typed scalars, the state the step returns has none:
        # strong types from the start, or the step would compile a second time
        return jax.tree.map(lambda a: jnp.asarray(np.asarray(a)), self.opt.init(jnp.asarray(z)))

    def prepare(self, z):
        """Compile the step for points like ``z`` in a thread (see the module); the first call
        waits for it.  Where that fails, the step compiles as usual at its first call."""
        from ..io.xla_cache import serialize_compiles

        serialize_compiles()  # this thread compiles beside the caller's (see the function)
        z = jnp.asarray(z)

        def compile_step():
            try:
                self._compiled = self.step.lower(z, self._fresh(z)).compile()
            except Exception as e:  # e.g. a trace that needs the caller's context
                self._compiled = e

        self._compiling = threading.Thread(target=compile_step, name="jadrc-lbfgs-compile",
                                           daemon=True)
        self._compiling.start()

    def _run(self, z, state):
        if self._compiling is not None:
            self.value_and_grad(np.asarray(z))  # the start's, while the step compiles
            self._compiling.join()
            self._compiling = None
        if isinstance(self._compiled, jax.stages.Compiled):
            try:
                return self._compiled(z, state)
            except TypeError:  # other argument types than prepared: the jit's own
                pass
        return self.step(z, state)

    def __call__(self, z, state, stall_at=math.inf):
        if state is None:
            state = self._fresh(z)
        # the threshold stays on the host (float64: the comparison run_lbfgs makes), read by
        # the step's first callback
        self.stall_at, self.n_sim = float(stall_at), 0
        J, aux, g, z_new, state, n_ls = self._run(jnp.asarray(z), state)
        return (float(J), aux, np.asarray(g), np.asarray(z_new), state, int(n_ls),
                self.n_sim)

    def value_and_grad(self, zz):
        """The problem's ``_value_and_grad(zz)``, remembered for the last :attr:`MEMO` points
        (keyed by their bits), counting the simulated ones."""
        zz = np.asarray(zz)
        k = (zz.dtype.str, zz.tobytes())
        if k not in self.memo:
            if len(self.memo) >= self.MEMO:
                self.memo.pop(next(iter(self.memo)))
            self.memo[k] = self.problem._value_and_grad(zz)
            self.n_sim += 1
        return self.memo[k]

    def _update(self, z, state):
        p = self.problem
        # ((J, aux), g): the jit's own trace or the kept program
        shapes = p._grad.eval_shape(z, p.scale_struct())
        if p.cfg.robustness.active:  # (the problem may still be building its constraints)
            k = len(p.cfg.robustness.active)
            shapes = ((shapes[0][0], {**shapes[0][1],
                                      "robust_g": jax.ShapeDtypeStruct((k,), z.dtype)}),
                      shapes[1])
        cap_shape = jax.ShapeDtypeStruct((), jnp.int32)

        # a callback runs with the device set and its argument on it: as numpy and with no
        # default device, it finds the programs that calls from the host compiled
        def host_vg(zz):
            with jax.default_device(None):
                J, aux, g = self.value_and_grad(zz)
            return (np.asarray(J, z.dtype), aux), np.asarray(g, z.dtype)

        def host_start(zz):  # the start's value and gradient, and its search's cap
            out = host_vg(zz)
            stalled = not float(out[0][0]) < self.stall_at  # as run_lbfgs compares (float64)
            return out, np.int32(LBFGS_STALLED_TRIALS if stalled else LBFGS_LINESEARCH_STEPS)

        def host_value(zz):
            with jax.default_device(None):
                J = p._values(np.asarray(zz)[None])[0][0]
            return np.asarray(J, z.dtype)

        @jax.custom_jvp
        def value_fn(zz):
            return jax.pure_callback(host_value, shapes[0][0], zz)

        @value_fn.defjvp
        def _(primals, tangents):
            (J, _), g = jax.pure_callback(host_vg, shapes, primals[0])
            return J, jnp.vdot(g, tangents[0])

        ((J, aux), g), cap = jax.pure_callback(host_start, (shapes, cap_shape), z)
        opt = lbfgs(cap)  # the same transformation; only the search's length is traced
        upd, state = opt.update(g, state, z, value=J, grad=g, value_fn=value_fn)
        n_ls = optax.tree_utils.tree_get(state, "num_linesearch_steps")
        return J, aux, g, optax.apply_updates(z, upd), state, n_ls
