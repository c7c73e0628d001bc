"""The inputs of a tuning problem's compiled programs that are fixed at run time, not at
trace time: each scenario's tracking divisor ``T_s`` and the diverged penalty (new values
never recompile; :class:`ProgramInputs`, a part of :class:`jadrc.tune.Problem`)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .terms import start_divisors

__all__ = ["ProgramInputs"]


class ProgramInputs:
    """The programs' ``scale`` argument: ``[T_1, ..., T_S, penalty]`` (see
    :mod:`jadrc.tune.objective`).  Needs the problem's ``scenarios``, ``block``, ``z0``,
    ``project``, ``_value_batch``, ``robustness``, ``cfg`` and the attributes ``_scale``,
    ``_scale_note``, ``_scale_lock`` and ``_diverged_cost`` its ``__init__`` sets."""

    def _scale_arg(self):
        """The divisors ``T_s`` (fixed at the first call) and the diverged penalty, as the
        programs' argument."""
        return jnp.asarray(np.append(self.tracking_scale(), self.penalty))

    def scale_struct(self):
        """The shape and type of the programs' ``scale`` argument (for a trace)."""
        return jax.ShapeDtypeStruct((len(self.scenarios) + 1,), jnp.result_type(float))

    @property
    def penalty(self) -> float:
        """The cost of a diverged run: ``tune.cost.diverged_penalty``, or what
        :meth:`raise_penalty_above` raised it to."""
        return self._diverged_cost

    def raise_penalty_above(self, cost) -> str:
        """Make a diverged run cost more than a healthy run of cost ``cost`` (the start's):
        where the penalty is not above it, raise it to the power of ten above ``10 cost`` (and
        the robustness constraints' weight with it, unless given).  Returns a note saying so,
        or "" where nothing changed.  A program input: nothing is compiled again."""
        pen = self._diverged_cost
        if not (math.isfinite(cost) and cost >= pen):
            return ""
        new = 10.0 ** math.ceil(math.log10(10.0 * cost))
        self._diverged_cost = new
        if self.robustness is not None and self.cfg.robustness.penalty is None:
            self.robustness.rho = 10.0 * new
        return (f"tune.cost.diverged_penalty = {pen:g} is not above the start's cost "
                f"{cost:.6g}, so a diverged run would have scored better than a healthy one: "
                f"raised to {new:g} for this run (set it in [tune.cost] to choose)")

    def tracking_scale(self):
        """``T_s`` of each scenario (numpy; see the module and
        :func:`jadrc.tune.terms.start_divisors`), computed once, by the block program."""
        if self._scale is not None:
            return self._scale
        with self._scale_lock:
            if self._scale is None:
                one = np.append(np.ones(len(self.scenarios)), self.penalty)  # divisors 1
                Z = np.repeat(self.project(self.z0)[None], self.block, axis=0)
                _, aux = jax.tree.map(np.asarray,
                                      self._value_batch(jnp.asarray(Z), jnp.asarray(one)))
                self._scale, self._scale_note = start_divisors(
                    aux, [sc.name for sc in self.scenarios])
        return self._scale

    def set_tracking_scale(self, scale, note="given"):
        """Use ``scale`` as ``T_s`` (e.g. the ADRC problem's, for a PID reference on the same
        objective); before the first evaluation."""
        scale = np.asarray(scale, dtype=float)
        if scale.shape != (len(self.scenarios),) or not np.all(np.isfinite(scale) & (scale > 0)):
            raise ValueError(f"tracking scale: {len(self.scenarios)} positive finite numbers "
                             f"needed, got {scale.tolist()}")
        self._scale, self._scale_note = scale, note

    @property
    def tracking_scale_note(self):
        """How :meth:`tracking_scale` was set: ``"raw"``, ``"start"`` or ``"given"``."""
        return self._scale_note

