"""Numeric dynamics of a spec: symbolic Jacobian against complex-step differentiation."""

import numpy as np

from arccm import load_spec
from arccm.model.dynamics import Dynamics

from .conftest import EXAMPLE


def test_jacobian_matches_complex_step_and_paths_agree():
    dyn = Dynamics(load_spec(EXAMPLE))
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, (7, 3))
    th = rng.uniform(-1, 1, (7, 4))
    np.testing.assert_allclose(dyn.A(x, th), dyn.A_complex_step(x, th), atol=1e-12)
    F, A, D = dyn.drift_jacobian_D(x, th)
    np.testing.assert_allclose(A, dyn.A(x, th), atol=1e-14)
    np.testing.assert_allclose(D, dyn.D(x), atol=1e-14)
    np.testing.assert_allclose(F, dyn.drift(x, th), atol=1e-14)
    np.testing.assert_allclose(dyn.drift_point(x[0], th[0]), F[0], atol=1e-14)
    x1, x2, x3 = x[0]
    t1, t2, t3, t4 = th[0]
    u = 0.7
    expected = [x3 - t1 * x1, -x2 - t2 * x1**2, np.tanh(x2) - t3 * x3 - t4 * x1**2 + u]
    np.testing.assert_allclose(dyn.F(x[0], th[0], [u])[0], expected, atol=1e-14)
