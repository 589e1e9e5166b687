"""freqresp reuses resolvent solves by content: same numbers, every system its own C, D."""

import control
import numpy as np
import pytest

from rcrid_nodes import lti
from rcrid_nodes.blas_threads import single_blas_thread
from rcrid_nodes.lti import freqresp


def _direct(sys, f):
    """Independent truth: C (zI - A)^-1 B + D with one explicit inverse per frequency."""
    z = np.exp(2j * np.pi * np.asarray(f) * sys.dt)
    A, B, C, D = (np.asarray(x, float) for x in (sys.A, sys.B, sys.C, sys.D))
    return np.array([C @ np.linalg.inv(zk * np.eye(A.shape[0]) - A) @ B + D for zk in z])


@pytest.fixture()
def pair():
    """Two systems sharing A and B (like N^, D^), different C and D."""
    rng = np.random.default_rng(3)
    A = np.diag([0.5, -0.3, 0.9]) + 0.05 * rng.standard_normal((3, 3))
    B = rng.standard_normal((3, 2))
    g1 = control.ss(A, B, rng.standard_normal((2, 3)), np.zeros((2, 2)), 1e-3)
    g2 = control.ss(A, B, rng.standard_normal((1, 3)), np.ones((1, 2)), 1e-3)
    return g1, g2


def test_shared_solve_gives_each_system_its_response(pair):
    g1, g2 = pair
    f = np.linspace(1.0, 499.0, 37)
    lti._RESOLVENT_CACHE.clear()
    r1 = freqresp(g1, f)
    assert len(lti._RESOLVENT_CACHE) == 1
    r2 = freqresp(g2, f)  # same A, B, grid: the solve is reused
    assert len(lti._RESOLVENT_CACHE) == 1
    np.testing.assert_allclose(r1, _direct(g1, f), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(r2, _direct(g2, f), rtol=1e-12, atol=1e-12)
    assert r2.shape == (37, 1, 2)


def test_cached_equals_uncached_bit_for_bit(pair):
    g1, _ = pair
    f = np.geomspace(0.1, 499.0, 50)
    lti._RESOLVENT_CACHE.clear()
    first = freqresp(g1, f)
    again = freqresp(g1, f)
    lti._RESOLVENT_CACHE.clear()
    fresh = freqresp(g1, f)
    assert np.array_equal(first, again) and np.array_equal(first, fresh)
    again[0, 0, 0] = 99.0  # results are the caller's: writing one changes no later result
    assert np.array_equal(freqresp(g1, f), fresh)


def test_other_grid_other_dt_other_state_matrix_not_confused(pair):
    g1, _ = pair
    f = np.linspace(1.0, 400.0, 20)
    lti._RESOLVENT_CACHE.clear()
    freqresp(g1, f)
    g_dt = control.ss(g1.A, g1.B, g1.C, g1.D, 2e-3)
    np.testing.assert_allclose(freqresp(g_dt, f[:10]), _direct(g_dt, f[:10]), rtol=1e-12)
    A2 = np.array(g1.A) * 0.5
    g_a = control.ss(A2, g1.B, g1.C, g1.D, 1e-3)
    np.testing.assert_allclose(freqresp(g_a, f), _direct(g_a, f), rtol=1e-12)
    np.testing.assert_allclose(freqresp(g1, f[::-1]), _direct(g1, f[::-1]), rtol=1e-12)


def test_single_blas_thread_restores_and_nests():
    from rcrid_nodes.blas_threads import _openblas_controls

    controls = _openblas_controls()
    before = [get() for get, _ in controls]
    with single_blas_thread():
        with single_blas_thread():
            assert all(get() == 1 for get, _ in controls)
        assert all(get() == 1 for get, _ in controls)
    assert [get() for get, _ in controls] == before
