"""Linear analysis of LADRC loops.

:func:`noise_to_control_variance`: the steady-state variance of the control signal per unit
variance of white measurement noise, for the discrete LADRC (ZOH current observer) in closed
loop with its own design model ``b0 / s^n`` (ZOH-sampled), from a discrete Lyapunov equation.
This is the squared H2 norm of the noise-to-control transfer ``-C/(1 + P C)`` and is
differentiable in ``wc``, ``wo`` and ``b0``.

:func:`equivalent_controller` gives them as python-control transfer functions and
:func:`loop_analysis` the margins, sensitivity peaks, bandwidth and noise gain of the loop with an
LTI plant.

:func:`controller_polynomials`: the linear LADRC as the two-degree-of-freedom controller
``u = F r - C y`` (scalar reference without derivatives, no limits), as numerator / denominator
coefficients in ``s`` (continuous) or ``z`` (discrete).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from ..control import _linear
from ..control import gains as _gains
from .margins import MEASURES, loop_measures

if TYPE_CHECKING:
    from ..control.ladrc import LADRC
    from ..plants.lti import LTIPlant

__all__ = ["noise_to_control_variance", "discrete_lyapunov", "controller_polynomials",
           "plant_polynomials", "equivalent_controller", "loop_analysis", "LoopAnalysis",
           "loop_from_polynomials", "loop_quantities", "loop_measures"]


def discrete_lyapunov(F, Q):
    """Solve ``P = F P F^T + Q`` (F stable) by vectorization; differentiable."""
    n = F.shape[0]
    lhs = jnp.eye(n * n, dtype=F.dtype) - jnp.kron(F, F)
    return jnp.linalg.solve(lhs, Q.reshape(-1)).reshape(n, n)


def noise_to_control_variance(ctrl: LADRC) -> jax.Array:
    """``Var(u) / Var(v)`` in steady state for white measurement noise ``v``.

    Loop: plant ``x_(k+1) = Ap x_k + Bp u_k`` (exact ZOH of ``b0 / s^n``), measurement
    ``y_k = x_k,1 + v_k``, ESO ``z_k = (I - L C)(Ad z_(k-1) + Bd b0 u_(k-1)) + L y_k``, control
    ``u_k = -(sum_i k_i z_k,i + z_k,n+1) / b0`` (zero reference; no limits).  With the augmented
    state ``q_k = [x_k, z_(k-1)]``: ``q_(k+1) = F q_k + G v_k``, ``u_k = H q_k + D v_k`` and
    ``Var(u) = H P H^T + D^2`` with ``P = F P F^T + G G^T``.
    """
    if ctrl.dt is None or ctrl.discretization != "zoh":
        raise ValueError("noise_to_control_variance needs a discrete controller with "
                         "discretization='zoh'")
    return _jitted(_noise_to_control_variance)(ctrl)


def _noise_to_control_variance(ctrl):
    n = ctrl.order
    N = n + 1
    dtype = jnp.result_type(float, ctrl.wo)
    Ad, Bd, _ = (jnp.asarray(a, dtype) for a in _gains.zoh_extended_model(n, ctrl.dt))
    L = _gains.discrete_observer_gains(n, ctrl.wo, ctrl.dt).astype(dtype)
    K = jnp.concatenate([_gains.controller_gains(n, ctrl.wc).astype(dtype), jnp.ones(1, dtype)])
    b0 = jnp.asarray(ctrl.b0, dtype)
    e1 = jnp.zeros(N, dtype).at[0].set(1.0)
    M = (jnp.eye(N, dtype=dtype) - jnp.outer(L, e1)) @ (Ad - jnp.outer(Bd, K))
    Ap = Ad[:n, :n]
    Bp = b0 * Bd[:n]
    e1n = jnp.zeros(n, dtype).at[0].set(1.0)
    kl = K @ L / b0  # u_k = -kl (x_k,1 + v_k) - (K M / b0) z_(k-1)
    km = K @ M / b0
    F = jnp.block([[Ap - kl * jnp.outer(Bp, e1n), -jnp.outer(Bp, km)],
                   [jnp.outer(L, e1n), M]])
    G = jnp.concatenate([-kl * Bp, L])
    H = jnp.concatenate([-kl * e1n, -km])
    P = discrete_lyapunov(F, jnp.outer(G, G))
    return H @ P @ H + kl**2


def _concrete(tree) -> bool:
    return not any(isinstance(a, jax.core.Tracer) for a in jax.tree.leaves(tree))


def to_float64(tree):
    """``tree`` with every floating array leaf cast to float64 (call inside
    ``jax.enable_x64(True)``; other leaves unchanged)."""
    return jax.tree.map(lambda a: jnp.asarray(a, jnp.float64) if isinstance(a, jax.Array)
                        and jnp.issubdtype(a.dtype, jnp.floating) else a, tree)


def _in_float64(fn, *objs):
    """``fn(*objs)`` evaluated in float64 on the host (numpy results), whatever the JAX default:
    the polynomial coefficients of a loop are differences of large products (cancellation), and
    float32 loses whole digits (C's constant of order 2, wc = 4.5, wo = 20: 5.7 % off)."""
    with jax.enable_x64(True):
        objs64 = to_float64(objs)
        out = _jitted(fn)(*objs64, jnp.float64)
        return jax.tree.map(lambda a: np.asarray(a, dtype=np.float64), out)


_JITTED = {}


def _jitted(fn):
    """``fn`` compiled once per structure (an eager evaluation dispatches hundreds of small
    ops: 0.2 s per call, which a tuner with robustness constraints pays per step)."""
    import equinox as eqx

    if fn not in _JITTED:
        _JITTED[fn] = eqx.filter_jit(fn)
    return _JITTED[fn]


def controller_polynomials(ctrl: LADRC):
    """``((num_C, den), (num_F, den))``, coefficients highest power first, of the linear
    controller ``u = F r - C y`` (scalar reference without derivatives, limits inactive).

    A concrete controller is analysed in float64 on the host (numpy arrays, exact in the
    default float32 too); under ``jit`` / ``grad`` (traced parameters) in the traced dtype.

    Continuous: with ``M = A - L C - B [k, 1]`` (the ESO closed through the law),
    ``C(s) = K (sI - M)^-1 L = [det(sI - M + L K) - det(sI - M)] / det(sI - M)`` and
    ``F(s) = (k_1 / b0) det(sI - A + L C) / det(sI - M)`` (matrix determinant lemma).
    Discrete (zoh or euler, any form): from the difference equation
    ``a(q) w = n_y(q) y + n_u(q) u`` of :func:`jadrc._linear.difference_equation`,
    ``C = -n_y / (a - n_u)`` and ``F = (k_1 / b0) a / (a - n_u)``, in powers of ``z``.
    A delayed-input ESO (``input_delay``: it sees ``u_(k-d)``) puts ``q^d`` on ``n_u``.
    The error-based form is one-degree-of-freedom: ``F = C``.  The 2-DOF prefilter (``r_tau``)
    multiplies the reference path by its own transfer function
    (:func:`jadrc.control._linear.prefilter_polynomials`): ``F`` then has its own denominator,
    and ``C`` (so S, T and the noise gain) is unchanged.  Nonlinear options (fal, TD) have no
    transfer function and raise.
    """
    if hasattr(ctrl, "transfer_polynomials"):  # e.g. jadrc.control.PID: its own closed form
        return ctrl.transfer_polynomials() if _concrete(ctrl) else ctrl.transfer_polynomials(
            jnp.result_type(float, ctrl.kp))
    if getattr(ctrl, "eso_fal_delta", None) is not None or \
            getattr(ctrl, "sef_fal_delta", None) is not None:
        raise ValueError("controller_polynomials needs a linear controller (no fal options)")
    if getattr(ctrl, "td_speed", None) is not None:
        raise ValueError("controller_polynomials: the tracking differentiator is nonlinear; "
                         "build the controller without td_speed")
    if ctrl.model is not None:
        raise ValueError("controller_polynomials needs model=None")
    if _concrete(ctrl):
        return _in_float64(_controller_polynomials, ctrl)
    return _controller_polynomials(ctrl, jnp.result_type(float, ctrl.wo))


def _controller_polynomials(ctrl, dtype):
    n = ctrl.order
    K = _linear.law_gains(ctrl, dtype)
    b0 = jnp.asarray(ctrl.b0, dtype)
    k1 = ctrl.controller_gains().astype(dtype)[0]
    if ctrl.dt is None:
        A, B, C, _ = (jnp.asarray(a, dtype) for a in _gains.extended_model(n))
        L = ctrl.eso.continuous_gains().astype(dtype)
        ALC = A - jnp.outer(L, C)
        M = ALC - b0 * jnp.outer(B, K)
        den = _linear.charpoly(M)
        num_c = _linear.charpoly(M - jnp.outer(L, K)) - den
        num_f = (k1 / b0) * _linear.charpoly(ALC)
    else:
        a, ny, nu = _linear.difference_equation(ctrl, dtype)
        d = getattr(ctrl, "delay_steps", 0)
        if d:  # the delayed-input ESO sees u_(k-d): nu(q) q^d, all in powers of z^(N + d)
            zeros = jnp.zeros((d,), dtype)
            a, ny, nu = (jnp.concatenate([a, zeros]), jnp.concatenate([ny, zeros]),
                         jnp.concatenate([zeros, nu]))
        den = a - nu
        num_c = -ny
        num_f = (k1 / b0) * a
    den_f = den
    if ctrl.form == "error":
        num_f = num_c
    elif getattr(ctrl, "r_tau", None) is not None:  # the 2-DOF prefilter on the reference
        num_r, den_r = _linear.prefilter_polynomials(ctrl, dtype)
        num_f = jnp.convolve(a, num_r)
        den_f = jnp.convolve(den, den_r)
    return (num_c, den), (num_f, den_f)


# -- transfer functions and loop analysis -------------------------------------------------------

def _np(a):
    return np.asarray(a, dtype=float)


def _trim(p):
    p = np.atleast_1d(_np(p))
    nz = np.flatnonzero(np.abs(p) > 1e-14 * max(1.0, np.abs(p).max()))
    return p[nz[0]:] if nz.size else np.zeros(1)


def plant_polynomials(plant, dt=None):
    """``(num, den)`` of a SISO :class:`~jadrc.plants.LTIPlant` (input ``u`` to ``y``),
    continuous (``dt=None``) or ZOH-discretized with sample time ``dt``, coefficients highest
    power first: ``G = C (sI - A)^-1 B = [det(sI - A + B C) - det(sI - A)] / det(sI - A)``."""
    from ..plants import InputDelay, ProcessPlant

    if isinstance(plant, ProcessPlant):
        # the rational part's ZOH, times the delay line's FIR sum_j h_j z^-j (the model the
        # simulation steps: exact for whole samples, interpolated for a fractional dead time)
        if dt is None:
            if plant.line:
                raise ValueError("plant_polynomials: a dead time has no rational continuous "
                                 "transfer function; analyse the sampled loop (dt set)")
            return plant_polynomials(plant.lti())
        if plant.dt is not None and abs(plant.dt - dt) > 1e-12 * dt:
            raise ValueError(f"plant_polynomials: the delay line runs at dt={plant.dt}, the "
                             f"analysis at dt={dt}")
        num, den = plant_polynomials(plant.lti(), dt)
        if not plant.line:
            return num, den
        if _concrete(plant):
            with jax.enable_x64(True):
                h = np.asarray(to_float64(plant).delay_weights(jnp.float64), dtype=np.float64)
            return np.polymul(num, h), np.polymul(den, np.r_[1.0, np.zeros(plant.line)])
        h = plant.delay_weights(jnp.result_type(num))
        zl = jnp.zeros(plant.line + 1, den.dtype).at[0].set(1.0)
        return jnp.convolve(num, h), jnp.convolve(den, zl)
    if isinstance(plant, InputDelay):
        # the sampled loop: the delay line is exactly z^-d (d whole samples at the line's dt)
        if dt is None:
            raise ValueError("plant_polynomials: a dead time has no rational continuous "
                             "transfer function; analyse the sampled loop (dt set)")
        if abs(plant.dt - dt) > 1e-12 * dt:
            raise ValueError(f"plant_polynomials: the delay line runs at dt={plant.dt}, the "
                             f"analysis at dt={dt}")
        num, den = plant_polynomials(plant.plant, dt)
        return num, np.polymul(np.asarray(den), np.r_[1.0, np.zeros(plant.steps)])
    A, B, C = (getattr(plant, k, None) for k in "ABC")
    if A is None:
        raise ValueError("linear analysis needs an LTIPlant (A, B, C matrices)")
    if B.shape[1] != 1 or C.shape[0] != 1:
        raise ValueError(f"linear analysis of a SISO loop: the plant has {B.shape[1]} inputs "
                         f"and {C.shape[0]} outputs")
    if _concrete((A, B, C)):  # numpy float64 on the host (scipy's expm): no JAX dispatch
        return _plant_polynomials(*(np.asarray(m, dtype=np.float64) for m in (A, B, C)), dt)
    return _plant_polynomials(*(jnp.asarray(m, jnp.result_type(float)) for m in (A, B, C)), dt)


def _plant_polynomials(A, B, C, dt):
    if dt is not None:
        A, B = _linear.zoh(A, B, dt)
    den = _linear.charpoly(A)
    num = _linear.charpoly(A - B @ C) - den
    return num, den


def equivalent_controller(ctrl: LADRC):
    """The LADRC as ``(C, F)`` :class:`control.TransferFunction` objects, continuous for
    ``dt=None`` and discrete with the controller's ``dt`` otherwise, where the loop is
    ``u = F r - C y`` for a scalar reference without derivatives (limits inactive).
    Needs python-control (``pip install control``)."""
    try:
        import control
    except ImportError:  # pragma: no cover - depends on the environment
        raise ImportError("equivalent_controller needs python-control: pip install control") \
            from None
    (nc, den), (nf, df) = controller_polynomials(ctrl)
    args = () if ctrl.dt is None else (ctrl.dt,)
    return (control.TransferFunction(_trim(nc), _trim(den), *args),
            control.TransferFunction(_trim(nf), _trim(df), *args))


@dataclass(frozen=True)
class LoopAnalysis:
    """Linear analysis of the loop ``L = P C`` (see :func:`loop_analysis`)."""

    stable: bool
    poles: np.ndarray  # closed-loop poles (s-plane, or z-plane for discrete loops)
    gain_margin: float  # factor (inf if the phase never crosses -180 deg)
    phase_margin: float  # degrees
    delay_margin: float  # seconds of extra loop delay that destabilizes
    w_gain_crossover: float  # rad/s
    w_phase_crossover: float  # rad/s (nan if none)
    Ms: float  # peak |S| = |1 / (1 + L)|
    Mt: float  # peak |T| = |L / (1 + L)|
    bandwidth: float  # lowest frequency with |T| < 1/sqrt(2), rad/s
    noise_to_control: float  # peak |C S|: gain from measurement noise to u
    omega: np.ndarray = field(repr=False)
    L: np.ndarray = field(repr=False)  # L(j w) on omega


def loop_analysis(ctrl: LADRC, plant: LTIPlant, omega=None) -> LoopAnalysis:
    """Margins, sensitivity peaks, bandwidth and noise gain of the LADRC loop with an LTI plant.

    Continuous controllers give the continuous loop; discrete ones the exact sampled-data loop
    with the ZOH plant, evaluated at ``z = exp(j w dt)`` up to the Nyquist frequency.  Crossover
    frequencies are refined by bisection on the frequency response; the closed-loop poles are
    the roots of ``den_P den_C + num_P num_C``.
    """
    dt = ctrl.dt
    (nc, dc), _ = controller_polynomials(ctrl)
    npl, dpl = plant_polynomials(plant, dt)
    wc, wo = frequency_scale(ctrl)
    return loop_from_polynomials(nc, dc, npl, dpl, dt, wc=wc, wo=wo, omega=omega)


def frequency_scale(ctrl) -> tuple[float, float]:
    """``(low, high)`` rad/s that set the analysis grid: ``(wc, wo)`` of an LADRC, the
    controller's own ``frequency_scale()`` otherwise."""
    if hasattr(ctrl, "frequency_scale"):
        return ctrl.frequency_scale()
    return float(np.ravel(np.asarray(ctrl.wc))[0]), float(np.ravel(np.asarray(ctrl.wo))[0])


def loop_from_polynomials(nc, dc, npl, dpl, dt, *, wc, wo, omega=None) -> LoopAnalysis:
    """:func:`loop_analysis` from the coefficients of ``C = nc / dc`` and ``P = npl / dpl``
    (in ``z`` for ``dt`` set, else in ``s``); ``wc``, ``wo`` set the default frequency grid."""
    m = loop_quantities(nc, dc, npl, dpl, dt, wc=wc, wo=wo, omega=omega)
    return LoopAnalysis(stable=m["stable"], poles=m["poles"], gain_margin=m["gain_margin"],
                        phase_margin=m["phase_margin"], delay_margin=m["delay_margin"],
                        w_gain_crossover=m["wgc"], w_phase_crossover=m["wpc"], Ms=m["Ms"],
                        Mt=m["Mt"], bandwidth=m["bandwidth"], noise_to_control=m["noise"],
                        omega=m["omega"], L=m["L"])


def loop_quantities(nc, dc, npl, dpl, dt, *, wc, wo, omega=None, want=MEASURES,
                    cache=None) -> dict:
    """The measures ``want`` (names of :data:`jadrc.analysis.margins.MEASURES`) of the loop of
    :func:`loop_from_polynomials`, computing only what they need (the robustness constraints of
    a tuning ask for one or two per evaluated point); always ``stable`` and ``poles``, with the
    margins also ``omega`` and ``L`` on it.  Each value is the one the full analysis gives.

    ``cache`` (a dict the caller keeps) remembers the default grid and the plant's response on
    it for the last few grids (the grid's ends are set by ``wc``, and by ``wo`` for a
    continuous loop): a tuner's central differences in ``wo`` or ``b0`` keep ``wc``, so the
    plant is evaluated once for them (the same values)."""
    want = tuple(want)
    nc, dc, npl, dpl = (_trim(p) for p in (nc, dc, npl, dpl))
    key = grid = None  # grid: (omega, z, c, d) from the cache
    if omega is None:
        # the grid's ends: wc, and wo for a continuous loop (a sampled one ends at Nyquist)
        key = (float(wc), float(wo) if dt is None else None, dt, npl.tobytes(), dpl.tobytes())
        grid = cache.get(key) if cache is not None else None
        if grid is not None:
            omega = grid[0]
        else:
            hi = np.pi / dt if dt is not None else 1e4 * max(1.0, wo)
            omega = np.geomspace(1e-4 * max(1e-3, wc), hi, 20000)
            if dt is not None:
                omega = omega[omega < np.pi / dt * (1 - 1e-9)]
    omega = _np(omega)

    def point(w):
        return np.exp(1j * w * dt) if dt is not None else 1j * w

    def values(w, z=None):
        """``(a, b, c, d)``: ``nc, dc, npl, dpl`` at ``z = e^(j w dt)`` (or ``j w``)."""
        z = point(w) if z is None else z
        return np.polyval(nc, z), np.polyval(dc, z), np.polyval(npl, z), np.polyval(dpl, z)

    # the grid's polynomials, evaluated once (the plant's part from the cache where it is)
    if grid is not None:
        _, z, c, d = grid
        v = (np.polyval(nc, z), np.polyval(dc, z), c, d)
    else:
        z = point(omega)
        v = values(omega, z)
        if cache is not None and key is not None:
            if len(cache) >= 8:
                cache.clear()  # (atomic: the tuner's threads share the dict)
            cache[key] = (omega, z, v[2], v[3])
            for a in cache[key]:
                a.flags.writeable = False  # shared by later calls

    def L_of(w, v=None):
        a, b, c, d = values(w) if v is None else v
        return (c / d) * (a / b)  # P C

    def closed(w, v=None):
        """``(S, T, C S)`` from the polynomials (no inf / inf where C or P has a pole on the
        grid or overflows): ``S = dc dp / chi``, ``T = nc np / chi``, ``C S = nc dp / chi``."""
        a, b, c, d = values(w) if v is None else v
        chi = b * d + a * c
        return b * d / chi, a * c / chi, a * d / chi

    # on the grid, only the wanted ones (chi once)
    a, b, c, d = v
    need_t = bool({"Mt", "bandwidth"} & set(want))
    chi = b * d + a * c if {"Ms", "noise"} & set(want) or need_t else None
    L = L_of(omega, v) if "margins" in want else None
    absS = np.abs(b * d / chi) if "Ms" in want else None
    absT = np.abs(a * c / chi) if need_t else None
    absCS = np.abs(a * d / chi) if "noise" in want else None
    char = np.polyadd(np.polymul(dpl, dc), np.polymul(npl, nc))
    poles = np.roots(char)
    stable = bool(np.all(np.abs(poles) < 1 - 1e-9)) if dt is not None else bool(
        np.all(poles.real < -1e-12))
    out = loop_measures(omega, L, L_of, lambda w: closed(w)[0], lambda w: closed(w)[1],
                        lambda w: closed(w)[2], absS, absT, absCS, want=want)
    out.update(stable=stable, poles=poles)
    if "margins" in want:
        out.update(omega=omega, L=L)
    return out

