import math

import numpy as np
import pytest

from jadrc import ESO
from jadrc.control import gains


def _poly_from_gains(g):
    return np.concatenate([[1.0], np.asarray(g)])


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_observer_polynomial_is_binomial(n):
    wo = 7.5
    L = gains.observer_gains(n, wo)
    # s^(n+1) + l1 s^n + ... + l_(n+1) == (s + wo)^(n+1)
    np.testing.assert_allclose(_poly_from_gains(L), np.poly([-wo] * (n + 1)), rtol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_controller_polynomial_is_binomial(n):
    wc = 3.25
    k = np.asarray(gains.controller_gains(n, wc))
    # s^n + k_n s^(n-1) + ... + k_1 == (s + wc)^n  (k is ordered k_1..k_n)
    np.testing.assert_allclose(_poly_from_gains(k[::-1]), np.poly([-wc] * n), rtol=1e-12)


def test_second_order_gains_match_dissertation():
    np.testing.assert_allclose(gains.observer_gains(2, 20.0), [60.0, 1200.0, 8000.0])
    np.testing.assert_allclose(gains.controller_gains(2, 4.5), [4.5**2, 9.0])


@pytest.mark.parametrize("n", [1, 2, 3, 4])
@pytest.mark.parametrize("wo,dt", [(50.0, 1e-3), (300.0, 1e-3), (20.0, 1e-2)])
def test_discrete_current_observer_poles(n, wo, dt):
    eso = ESO(n, wo, b0=1.0, dt=dt, discretization="zoh")
    Phi = np.asarray(eso.error_matrix())
    beta = math.exp(-wo * dt)
    # characteristic polynomial (z - beta)^(n+1) ...
    np.testing.assert_allclose(np.poly(Phi), np.poly([beta] * (n + 1)), atol=1e-9)
    # ... and (Phi - beta I)^(n+1) == 0: every eigenvalue is beta (a repeated root is
    # ill-conditioned for eigvals, so check the nilpotency instead).
    N = np.linalg.matrix_power(Phi - beta * np.eye(n + 1), n + 1)
    assert np.abs(N).max() < 1e-9 * max(1.0, np.abs(Phi).max() ** (n + 1))
    ev = np.linalg.eigvals(Phi)
    assert np.abs(ev - beta).max() < 1e-9 ** (1.0 / (n + 1)) * 10


def test_discrete_gains_match_miklosovic_closed_forms():
    wo, dt = 80.0, 1e-3
    b = math.exp(-wo * dt)
    np.testing.assert_allclose(gains.discrete_observer_gains(1, wo, dt),
                               [1 - b**2, (1 - b) ** 2 / dt], rtol=1e-12)
    np.testing.assert_allclose(
        gains.discrete_observer_gains(2, wo, dt),
        [1 - b**3, 1.5 / dt * (1 - b) ** 2 * (1 + b), (1 - b) ** 3 / dt**2], rtol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_euler_and_continuous_error_poles(n):
    wo, dt = 40.0, 1e-3
    ev_c = np.linalg.eigvals(np.asarray(ESO(n, wo, 1.0).error_matrix()))
    np.testing.assert_allclose(np.poly(np.asarray(ESO(n, wo, 1.0).error_matrix())),
                               np.poly([-wo] * (n + 1)), rtol=1e-9)
    assert np.all(ev_c.real < 0)
    Phi = np.asarray(ESO(n, wo, 1.0, dt=dt, discretization="euler").error_matrix())
    np.testing.assert_allclose(np.poly(Phi), np.poly([1 - wo * dt] * (n + 1)), atol=1e-12)


def test_discrete_gains_tend_to_continuous_as_dt_shrinks():
    # L_d / dt -> continuous gains as dt -> 0 (first component: l_1 dt ...).
    n, wo = 2, 30.0
    Lc = np.asarray(gains.observer_gains(n, wo))
    for dt in (1e-4, 1e-5):
        Ld = np.asarray(gains.discrete_observer_gains(n, wo, dt))
        np.testing.assert_allclose(Ld[0] / dt, Lc[0], rtol=5 * wo * dt * n)
        np.testing.assert_allclose(Ld[-1] / dt, Lc[-1], rtol=5 * wo * dt * n)
