"""State-dependent input matrices B(x) = [0; G(x)] (arccm.model.input_map), checked against a
two-link arm written here by hand: its inertia matrix, its torques, C2 for B(x) by finite
differences, and a closed loop driven by the true torques."""

import copy
import tomllib

import numpy as np
import pytest

import arccm
from arccm.errors import SpecError

from .conftest import ROOT

ARM = tomllib.loads((ROOT / "examples" / "two_link_arm.toml").read_text())
A, B, C = 5 / 3, 1 / 2, 1 / 3  # M(q2) = [[a + 2b cos q2, c + b cos q2], [c + b cos q2, c]]


def inertia(q2):
    return np.array([[A + 2 * B * np.cos(q2), C + B * np.cos(q2)], [C + B * np.cos(q2), C]])


def arm_rhs(x, tau):
    """ẋ of the arm, from M, the Coriolis terms and gravity (not from the spec's text)."""
    q1, q2, dq1, dq2 = x
    h = np.array([-B * np.sin(q2) * (2 * dq1 * dq2 + dq2**2), B * np.sin(q2) * dq1**2])
    g = 9.81 * np.array([1.5 * np.cos(q1) + 0.5 * np.cos(q1 + q2), 0.5 * np.cos(q1 + q2)])
    return np.concatenate([[dq1, dq2], np.linalg.solve(inertia(q2), tau - h - g)])


def points(rng, spec, N=200):
    lo = np.array([spec.domain[s][0] for s in spec.states])
    hi = np.array([spec.domain[s][1] for s in spec.states])
    corners = lo + (hi - lo) * ((np.arange(16)[:, None] >> np.arange(4)) & 1)
    return np.vstack([corners, lo + (hi - lo) * rng.random((N, 4))])


@pytest.fixture(scope="module")
def arm_metric():
    return arccm.synthesize(arccm.parse_spec(copy.deepcopy(ARM), "arm"), verbose=False).metric


def test_the_spec_splits_b_into_the_constant_input_and_g_of_x():
    spec = arccm.parse_spec(copy.deepcopy(ARM), "arm")
    assert spec.B.tolist() == [[0, 0], [0, 0], [1, 0], [0, 1]]  # the input v = G(x) tau
    dyn = arccm.metric.contraction.Dynamics(spec)
    rng = np.random.default_rng(0)
    for x in points(rng, spec, 50):
        tau = rng.normal(size=2) * 5
        mine = arm_rhs(x, tau)
        np.testing.assert_allclose(dyn.drift_point(x, []) + dyn.applied(x, tau), mine, atol=1e-9)
        v = np.linalg.solve(inertia(x[1]), tau)  # G = M⁻¹
        np.testing.assert_allclose(dyn.input_of(x, v), tau, rtol=1e-10, atol=1e-10)


def test_c2_for_b_of_x_holds_by_finite_differences(arm_metric):
    """Manchester & Slotine's C2 for B(x): B⊥ᵀ(∂_{b_j}W − ∂b_j/∂x W − W ∂b_j/∂xᵀ)B⊥ = 0 for
    each column b_j of the true B(x) = [0; M(q2)⁻¹] (B⊥ = [I; 0] here), every derivative by
    central differences of W and of our own b_j, at random points and the corners of X."""
    m, eps = arm_metric, 1e-6
    perp = np.array([[1, 0], [0, 1], [0, 0], [0, 0]], dtype=float)

    def b(x):
        return np.vstack([np.zeros((2, 2)), np.linalg.inv(inertia(x[1]))])

    worst = 0.0
    for x in points(np.random.default_rng(1), m.spec):
        dW = [(m.W(x + eps * e, []) - m.W(x - eps * e, [])) / (2 * eps) for e in np.eye(4)]
        db = [(b(x + eps * e) - b(x - eps * e)) / (2 * eps) for e in np.eye(4)]
        W = m.W(x, [])
        for j in range(2):
            bj = b(x)[:, j]
            J = np.stack([db[k][:, j] for k in range(4)], axis=1)  # ∂b_j/∂x
            expr = sum(bj[k] * dW[k] for k in range(4)) - J @ W - W @ J.T
            worst = max(worst, np.abs(perp.T @ expr @ perp).max())
    assert worst < 1e-6


def test_the_arm_tracks_its_reach_with_the_true_torques(arm_metric):
    report = arccm.verify(arm_metric, samples=2000)
    assert report.ok
    sim = arccm.simulate(arm_metric, t_final=2.0, rate=500, verbose=False)
    run = sim.runs["adaptive"]
    assert sim.ok and run.bound_ratio(run.EB2) <= 1.0 + 1e-3 and run.tube_ratio <= 1.0
    assert run.E[-1] < 1e-2 * run.E[0]  # it converges: a real test of the loop
    v = run.series["v"]  # the controller's input v = M⁻¹ tau; the plant got tau = M(q2) v
    tau = np.array([inertia(x[1]) @ vk for x, vk in zip(run.x, v, strict=True)])
    np.testing.assert_allclose(run.u[:-1], tau[:-1], rtol=1e-9, atol=1e-9)


def test_what_b_of_x_cannot_be_is_refused_by_name():
    driven = {  # B_P / B_R = cos(x2) depends on x2, which the input drives
        "name": "c",
        "states": ["x1", "x2", "x3"],
        "inputs": ["u"],
        "dynamics": {"x1": "-x1 + x2", "x2": "u", "x3": "-x3 + cos(x2)*u"},
        "domain": {s: [-1.0, 1.0] for s in ("x1", "x2", "x3")},
    }
    with pytest.raises(SpecError, match=r"enter 2 rows .* \[0; G\(x\)\]"):
        arccm.parse_spec(driven, "c")
    driven["dynamics"]["x3"] = "-x3 + cos(x1)*u"  # the cart-pole's kind: rewritten in z
    assert arccm.parse_spec(driven, "c").states == ["x1", "x2", "z_x3"]
    singular = {
        "name": "s",
        "states": ["x1", "x2"],
        "inputs": ["u"],
        "dynamics": {"x1": "-x1 + x2", "x2": "cos(x1)*u"},
        "domain": {"x1": [0.0, 2.0], "x2": [-1.0, 1.0]},  # cos vanishes at pi/2 in X
    }
    with pytest.raises(SpecError, match="not proven invertible"):
        arccm.parse_spec(singular, "s")
    singular["domain"]["x1"] = [0.0, 1.5]  # now it is invertible, and proven so
    assert arccm.parse_spec(singular, "s").input_map is not None
    given = copy.deepcopy(ARM)
    given["reference"] = {"q1": "0.0", "q2": "0.0", "dq1": "0.0", "dq2": "0.0", "tau1": "1.0"}
    with pytest.raises(SpecError, match="prescribe the actuated states"):
        arccm.parse_spec(given, "arm")
    with_input = copy.deepcopy(ARM)
    with_input["outputs"] = {"z": "q1 + tau1"}
    with pytest.raises(SpecError, match="outputs of the states only"):
        arccm.parse_spec(with_input, "arm")


def test_the_arm_closes_the_loop_in_c_with_its_true_torques(arm_metric, tmp_path):
    """The export computes v, arccm_input gives tau = G(x)⁻¹v and arccm_plant_rk4 steps the
    arm with B(x) tau: examples/c/main.c on it follows the Python run of the same scenario."""
    import subprocess

    from arccm.codegen.compiled import compiler, export_c

    from .test_c_estimator import _agree, _build_main, _python_run

    if compiler() is None:
        pytest.skip("no C compiler here")
    header, _ = export_c(arm_metric, tmp_path)
    assert "#define ARCCM_INPUT_MAP 1" in header.read_text()
    out = subprocess.run([_build_main(tmp_path), "1.0"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    (tmp_path / "loop.csv").write_text(out.stdout)
    run = _python_run(arm_metric, None, 1.0)
    assert np.abs(run.u).max() > 5.0  # real torques: gravity alone needs about 16 N m
    _agree(tmp_path / "loop.csv", run, 1e-7)


def test_verify_checks_c2_for_the_true_b_of_x_and_can_fail(arm_metric):
    """verify's "C2 B(x)" row holds on the synthesised metric and fails on one whose W_UU
    depends on an actuated state (dq1): its ∂_{b_j} W_UU ≠ 0 along the true b_j(x)."""
    from arccm.metric.contraction import ContractionMetric

    m = arm_metric
    good = {c.name: c for c in arccm.verify(m, samples=500).conditions}
    assert good["C2 B(x)"].claimed and good["C2 B(x)"].violations == 0
    bump = np.zeros((1, 4, 4))
    bump[0, 0, 0] = 0.05 * m.w_lo
    exps = np.vstack([m.exps, [[0, 0, 1, 0]]])  # + 0.05 w_lo · dq1 in W's (q1, q1) entry
    bad_metric = ContractionMetric(
        m.spec, exps, np.concatenate([m.coefficients, bump]), lam=m.lam, mu=m.mu, gamma=m.gamma,
        w_lo=m.w_lo, w_hi=m.w_hi, mode=m.mode, matched_damping=m.matched_damping,
    )  # fmt: skip
    bad = {c.name: c for c in arccm.verify(bad_metric, samples=500).conditions}
    assert bad["C2 B(x)"].violations > 0 and bad["C2 B(x)"].max_eig > 1e-4
