"""Linear time-invariant plants from state-space or transfer-function data (SISO and MIMO)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import is_concrete
from .base import AbstractPlant

__all__ = ["LTIPlant"]


def _mat(name, value, ndim=2):
    arr = jnp.asarray(value)
    if not jnp.issubdtype(arr.dtype, jnp.floating):
        arr = arr.astype(jnp.result_type(float))
    if ndim == 2 and arr.ndim == 1:
        arr = arr[:, None] if name in ("B", "E") else arr[None, :]
    if arr.ndim != ndim:
        raise ValueError(f"{name} must be a {ndim}-D array, got shape {tuple(arr.shape)}")
    if is_concrete(value) and not np.isfinite(np.asarray(arr)).all():
        raise ValueError(f"{name} must be finite")
    return arr


class LTIPlant(AbstractPlant):
    """``x' = A x + B u + E w``, ``y = C x`` (strictly proper: no direct feedthrough).

    MIMO plants are just wider ``B``/``C``.  ``E`` defaults to ``B`` (disturbances at the input).
    All four matrices are array leaves.
    """

    A: jax.Array
    B: jax.Array
    C: jax.Array
    E: jax.Array

    def __init__(self, A, B, C, E=None):
        A = _mat("A", A)
        B = _mat("B", B)
        C = _mat("C", C)
        n = A.shape[0]
        if A.shape != (n, n):
            raise ValueError(f"A must be square, got shape {tuple(A.shape)}")
        if B.shape[0] != n:
            raise ValueError(f"B must have {n} rows (the size of A), got shape {tuple(B.shape)}")
        if C.shape[1] != n:
            raise ValueError(f"C must have {n} columns (the size of A), got shape {tuple(C.shape)}")
        E = B if E is None else _mat("E", E)
        if E.shape[0] != n:
            raise ValueError(f"E must have {n} rows (the size of A), got shape {tuple(E.shape)}")
        self.A, self.B, self.C, self.E = A, B, C, E

    @property
    def n_states(self):
        return self.A.shape[-1]

    @property
    def n_inputs(self):
        return self.B.shape[-1]

    @property
    def n_outputs(self):
        return self.C.shape[-2]

    @property
    def n_disturbances(self):
        return self.E.shape[-1]

    def dynamics(self, t, x, u, w):
        return self.A @ x + self.B @ u + self.E @ w

    def output(self, x):
        return self.C @ x

    def initial_state(self, y0=None):
        if y0 is not None and np.any(np.asarray(y0) != 0):
            raise ValueError("an LTI plant cannot be started from y0 alone: pass x0 to simulate")
        return jnp.zeros((self.n_states,), self.A.dtype)

    @property
    def disturbance_matrix(self):
        return self.E

    def relative_degree(self):
        """Per output: the smallest ``k >= 1`` with ``C_i A^(k-1) B != 0`` (numpy, concrete)."""
        A, B, C = (np.asarray(m, dtype=float) for m in (self.A, self.B, self.C))
        out = []
        for i in range(C.shape[0]):
            row = C[i]
            k = None
            for j in range(1, A.shape[0] + 1):
                if np.any(np.abs(row @ B) > 1e-12 * max(1.0, np.abs(row).max())):
                    k = j
                    break
                row = row @ A
            out.append(k)
        return tuple(out)

    @classmethod
    def from_tf(cls, num, den, disturbance="input"):
        """SISO ``G(s) = num(s)/den(s)`` (coefficients highest power first, strictly proper),
        in controllable canonical form.  ``disturbance``: ``"input"`` (E = B) or ``"none"``."""
        A, B, C = _tf_realization(num, den)
        if disturbance == "input":
            E = B
        elif disturbance == "none":
            E = np.zeros((A.shape[0], 1))
        else:
            raise ValueError(f"disturbance must be 'input' or 'none', got {disturbance!r}")
        return cls(A, B, C, E)

    @classmethod
    def from_tf_matrix(cls, nums, dens, disturbance="input"):
        """MIMO plant from an ``m x p`` matrix of SISO transfer functions (``nums[i][j]``,
        ``dens[i][j]``), each realized in controllable canonical form and stacked (exact, not
        minimal).  ``disturbance="input"`` puts one disturbance at each input (E = B)."""
        m = len(nums)
        if m == 0 or len(dens) != m:
            raise ValueError("nums and dens must be non-empty m x p nested lists of equal shape")
        p = len(nums[0])
        blocks = []
        for i in range(m):
            if len(nums[i]) != p or len(dens[i]) != p:
                raise ValueError("nums and dens must be m x p nested lists (every row of length p)")
            for j in range(p):
                blocks.append((i, j, *_tf_realization(nums[i][j], dens[i][j])))
        n = sum(b[2].shape[0] for b in blocks)
        A = np.zeros((n, n))
        B = np.zeros((n, p))
        C = np.zeros((m, n))
        k = 0
        for i, j, Ai, Bi, Ci in blocks:
            s = Ai.shape[0]
            A[k:k + s, k:k + s] = Ai
            B[k:k + s, j] = Bi[:, 0]
            C[i, k:k + s] = Ci[0]
            k += s
        if disturbance == "input":
            E = B
        elif disturbance == "none":
            E = np.zeros((n, 1))
        else:
            raise ValueError(f"disturbance must be 'input' or 'none', got {disturbance!r}")
        return cls(A, B, C, E)


def _tf_realization(num, den):
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    den = np.trim_zeros(den, "f")
    if den.size < 2:
        raise ValueError(f"den must have degree >= 1, got {den.tolist()}")
    num = np.trim_zeros(num, "f")
    if num.size == 0:
        num = np.zeros(1)
    N = den.size - 1
    if num.size > N:
        raise ValueError(f"transfer function must be strictly proper (deg num < deg den), got "
                         f"num {num.tolist()}, den {den.tolist()}")
    a = den / den[0]
    bnum = num / den[0]
    A = np.zeros((N, N))
    A[:-1, 1:] = np.eye(N - 1)
    A[-1, :] = -a[1:][::-1]
    B = np.zeros((N, 1))
    B[-1, 0] = 1.0
    Cfull = np.zeros(N)
    Cfull[: bnum.size] = bnum[::-1]
    return A, B, Cfull[None, :]
