"""On a linear system with a constant metric the controller is u_d + K (x − x_d), K = Y W⁻¹."""

import numpy as np

from arccm import ArccmController, ContractionMetric, parse_spec

LINEAR = {
    "name": "linear",
    "states": ["x1", "x2"],
    "inputs": ["u"],
    "dynamics": {"x1": "-x1 + 2*x2", "x2": "0.5*x1 - x2 + u"},
    "domain": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0]},
}


def constant_metric(W, lam=0.5):
    spec = parse_spec(dict(LINEAR))
    return ContractionMetric(
        spec,
        np.zeros((1, 2), dtype=int),
        np.asarray(W)[None],
        lam=lam,
        mu=0.0,
        gamma=0.0,
        w_lo=0.1,
        w_hi=2.0,
    )


def test_linear_system_constant_metric_gives_linear_feedback():
    W = np.array([[1.0, -0.3], [-0.3, 0.8]])
    m = constant_metric(W)
    ctrl = ArccmController(m, degree=4)
    x, xd, ud = np.array([0.4, -0.2]), np.array([-0.1, 0.3]), np.array([0.25])
    u, geo = ctrl(x, xd, ud, np.zeros(0))
    Y = m.Y(np.zeros(2), np.zeros(0))
    K = Y @ np.linalg.inv(W)
    np.testing.assert_allclose(u, ud + K @ (x - xd), atol=1e-12)
    # Y's closed form: B = e2, Z = row 2 of He(AW) + 2λW with its (2,2) entry halved, + c/2
    A = np.array([[-1.0, 2.0], [0.5, -1.0]])
    Q = A @ W + W @ A.T + 2 * 0.5 * W
    Z = np.array([Q[1, 0], 0.5 * Q[1, 1] + 0.5])
    np.testing.assert_allclose(Y[0], -Z, atol=1e-12)
    # with this Y the closed-loop C1 matrix is diag(Q_11, −c)
    C1 = Q + np.outer([0, 1], Y[0]) + np.outer(Y[0], [0, 1])
    np.testing.assert_allclose(C1, np.diag([Q[0, 0], -1.0]), atol=1e-12)
