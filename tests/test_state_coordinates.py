"""B(x) on more rows than inputs (arccm.model.state_coordinates): the spec rewritten in
z = φ(x), where B⊥ is constant, checked against the original system written here by hand —
the dynamics through the chain rule, the box, and the metric mapped back to x, where C2 for
the true B(x) and C1 must hold by finite differences."""

import copy
import tomllib

import numpy as np
import pytest
import sympy

import arccm
from arccm.errors import SpecError
from arccm.model.expressions import parse

from .conftest import ROOT

#: in z = (x1, x2, x3 − x1 x2): ż1 = −z1 + z3 − 0.3 z1³, ż2 = g(z1) u, ż3 = z2 − z3, with
#: g = 1 + 0.5 x1²; in x the input enters x2 and x3, B(x) = g(x1) (0, 1, x1): B⊥ turns with x1
TOY = {
    "name": "toy",
    "states": ["x1", "x2", "x3"],
    "inputs": ["u"],
    "dynamics": {
        "x1": "-x1 + x3 - x1*x2 - 0.3*x1**3",
        "x2": "(1 + 0.5*x1**2)*u",
        "x3": "x2 - x3 + x1*x2 + (-x1 + x3 - x1*x2 - 0.3*x1**3)*x2 + x1*(1 + 0.5*x1**2)*u",
    },
    "domain": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0], "x3": [-1.0, 1.0]},
    "metric": {"degree": 2},
    "synthesis": {"lam": 0.5},
}


def toy_rhs(x, u):
    """ẋ of the toy in x, written from its z form (not from the spec's text)."""
    x1, x2, x3 = x
    g = 1 + 0.5 * x1**2
    d1 = -x1 + (x3 - x1 * x2) - 0.3 * x1**3
    d2 = g * u
    dz3 = x2 - (x3 - x1 * x2)
    return np.array([d1, d2, dz3 + d1 * x2 + x1 * d2])  # x3 = z3 + x1 x2


def toy_b(x):
    return (1 + 0.5 * x[0] ** 2) * np.array([0.0, 1.0, x[0]])


def phi(x):
    return np.array([x[0], x[1], x[2] - x[0] * x[1]])


def phi_jacobian(x):
    return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-x[1], -x[0], 1.0]])


def jacobian(fun, x, eps=1e-6):
    return np.stack([(fun(x + eps * e) - fun(x - eps * e)) / (2 * eps) for e in np.eye(len(x))], 1)


def box_points(rng, box, N=100):
    lo, hi = np.array(box).T
    n = len(lo)
    corners = lo + (hi - lo) * ((np.arange(2**n)[:, None] >> np.arange(n)) & 1)
    return np.vstack([corners, lo + (hi - lo) * rng.random((N, n))])


def rows_of(spec):
    """The rewritten spec's right-hand sides as functions of (z, u), read from its text."""
    names = spec.states + spec.inputs
    exprs = [parse(spec.dynamics[s], names) for s in spec.states]
    return sympy.lambdify(sympy.symbols(names), exprs, modules="numpy")


def test_parameters_and_disturbances_are_carried_into_z():
    """A parameter a and a disturbance w in x1's row (so also in K̇ x_R of z3's): z's rows at
    z(x) are J ẋ for random (x, u, a, w)."""
    data = copy.deepcopy(TOY)
    data["parameters"], data["disturbances"] = {"a": [0.5, 1.5]}, {"w": 0.3}
    data["dynamics"]["x1"] += " - a*x1 + w*cos(x1)"
    data["dynamics"]["x3"] += " + x2*(-a*x1 + w*cos(x1)) + a*x2"
    spec = arccm.parse_spec(data, "toy")
    names = spec.states + spec.inputs + ["a", "w"]
    rows = sympy.lambdify(
        sympy.symbols(names), [parse(spec.dynamics[s], names) for s in spec.states], "numpy"
    )
    rng = np.random.default_rng(6)
    for x in box_points(rng, [TOY["domain"][s] for s in TOY["states"]], 30):
        u, a, w = rng.normal(), rng.uniform(0.5, 1.5), rng.uniform(-0.3, 0.3)
        extra = -a * x[0] + w * np.cos(x[0])
        xdot = toy_rhs(x, u) + np.array([extra, 0.0, x[1] * extra + a * x[1]])
        np.testing.assert_allclose(rows(*phi(x), u, a, w), phi_jacobian(x) @ xdot, atol=1e-12)


def test_two_inputs_on_three_rows_are_rewritten_with_their_matrix_k():
    """u1, u2 enter x2, x3 and x4: R = (x2, x4) has B_R = [[1, cos x1], [0, g(x1)]]
    invertible, and K = B_P B_R⁻¹ = (sin x1, (1 − sin x1 cos x1)/g) depends on x1 only; z's
    rows at z(x) are J ẋ (J by central differences of our own z(x))."""
    data = {
        "name": "two",
        "states": ["x1", "x2", "x3", "x4"],
        "inputs": ["u1", "u2"],
        "dynamics": {
            "x1": "-x1 + x2 + x4",
            "x2": "u1 + cos(x1)*u2",
            "x3": "-x3 + sin(x1)*u1 + u2",
            "x4": "x3 + (1 + 0.2*x1**2)*u2",
        },
        "domain": {s: [-1.0, 1.0] for s in ("x1", "x2", "x3", "x4")},
    }
    spec = arccm.parse_spec(data, "two")
    assert spec.states == ["x1", "x2", "z_x3", "x4"] and spec.B.tolist() == [
        [0, 0], [1, 0], [0, 0], [0, 1]
    ]  # fmt: skip

    def rhs(x, u):
        s, c, g = np.sin(x[0]), np.cos(x[0]), 1 + 0.2 * x[0] ** 2
        return np.array(
            [-x[0] + x[1] + x[3], u[0] + c * u[1], -x[2] + s * u[0] + u[1], x[2] + g * u[1]]
        )

    def to_z(x):
        s, c, g = np.sin(x[0]), np.cos(x[0]), 1 + 0.2 * x[0] ** 2
        return np.array([x[0], x[1], x[2] - s * x[1] - (1 - s * c) / g * x[3], x[3]])

    rows = rows_of(spec)
    rng = np.random.default_rng(7)
    for x in box_points(rng, [[-1.0, 1.0]] * 4, 30):
        u = rng.normal(size=2) * 3
        np.testing.assert_allclose(
            rows(*to_z(x), *u), jacobian(to_z, x) @ rhs(x, u), rtol=1e-7, atol=1e-7
        )


@pytest.fixture(scope="module")
def toy_metric():
    return arccm.synthesize(arccm.parse_spec(copy.deepcopy(TOY), "toy"), verbose=False).metric


def test_the_toy_is_rewritten_in_z_with_the_input_on_one_row():
    spec = arccm.parse_spec(copy.deepcopy(TOY), "toy")
    assert spec.states == ["x1", "x2", "z_x3"]
    assert spec.B.tolist() == [[0], [1], [0]]  # v = G(x) u on the one row R = x2
    assert spec.raw["coordinates"]["states"] == TOY["states"]
    rhs, rng = rows_of(spec), np.random.default_rng(0)
    box = [spec.domain[s] for s in spec.states]
    for x in box_points(rng, [TOY["domain"][s] for s in TOY["states"]]):
        u = rng.normal() * 3
        z = phi(x)
        mine = phi_jacobian(x) @ toy_rhs(x, u)  # ż = J(x) ẋ
        np.testing.assert_allclose(rhs(*z, u), mine, atol=1e-8)
        assert all(lo <= zi <= hi for zi, (lo, hi) in zip(z, box, strict=True))  # z(X) ⊂ Z


def test_c2_and_c1_hold_in_the_original_coordinates(toy_metric):
    """W_x = J⁻¹ W_z(φ(x)) J⁻ᵀ and Y_x = Y_z J⁻ᵀ from the file; by central differences of our
    own b(x) and f(x), at random points and the corners of X: C2 for the true B(x),
    B⊥ᵀ(∂_b W − ∂b/∂x W − W ∂b/∂xᵀ)B⊥ = 0 with B⊥(x) = [e1, (0, −x1, 1)], and C1 of the closed
    loop in v = g u, −Ẇ + (A + b̃K)W + W(A + b̃K)ᵀ + 2λW ≺ 0 for every v (A depends on v)."""
    m, eps, lam = toy_metric, 1e-6, toy_metric.lam
    assert arccm.verify(m, samples=2000).ok

    def W(x):
        Ji = np.linalg.inv(phi_jacobian(x))
        return Ji @ m.W(phi(x), []) @ Ji.T

    def Y(x):
        return m.Y(phi(x), []) @ np.linalg.inv(phi_jacobian(x)).T

    worst_c2, worst_c1 = 0.0, -np.inf
    rng = np.random.default_rng(1)
    for x in box_points(rng, [TOY["domain"][s] for s in TOY["states"]], 60):
        Wx = W(x)
        dW = [(W(x + eps * e) - W(x - eps * e)) / (2 * eps) for e in np.eye(3)]
        b, db = toy_b(x), jacobian(toy_b, x)
        perp = np.array([[1.0, 0.0], [0.0, -x[0]], [0.0, 1.0]])
        c2 = sum(b[k] * dW[k] for k in range(3)) - db @ Wx - Wx @ db.T
        worst_c2 = max(worst_c2, np.abs(perp.T @ c2 @ perp).max())
        bt = b / (1 + 0.5 * x[0] ** 2)  # the input v = g u: ẋ = f(x) + b̃(x) v
        for v in (-5.0, 0.0, 5.0):
            F = lambda y, v=v: toy_rhs(y, v / (1 + 0.5 * y[0] ** 2))  # noqa: E731
            A, xdot = jacobian(F, x), F(x)
            Wdot = sum(xdot[k] * dW[k] for k in range(3))
            BY = np.outer(bt, Y(x)[0])
            c1 = -Wdot + A @ Wx + Wx @ A.T + BY + BY.T + 2 * lam * Wx
            worst_c1 = max(worst_c1, np.linalg.eigvalsh(0.5 * (c1 + c1.T)).max())
    assert worst_c2 < 1e-6
    assert worst_c1 < 0


def test_the_toy_tracks_in_z_and_its_spec_round_trips():
    data = copy.deepcopy(TOY)
    data["reference"] = {"x1": 0.3, "x2": 0.0, "x3": 0.2, "u": "0.5*sin(t)"}
    data["simulation"] = {"x0_offset": [0.2, -0.2, 0.1], "t_final": 2.0, "rate": 200}
    spec = arccm.parse_spec(data, "toy")
    assert spec.reference.integrated["z_x3"] == pytest.approx(0.2 - 0.3 * 0.0)
    x0 = np.array([0.5, -0.2, 0.3])
    np.testing.assert_allclose(spec.simulation.x0_offset, phi(x0) - phi([0.3, 0.0, 0.2]))
    again = arccm.parse_spec(tomllib.loads(spec.to_toml()), "again")  # the z spec, as written
    assert (again.states, again.dynamics, again.domain) == (spec.states, spec.dynamics, spec.domain)
    assert again.raw["coordinates"] == spec.raw["coordinates"]
    metric = arccm.synthesize(spec, verbose=False).metric
    sim = arccm.simulate(metric, verbose=False)
    run = sim.runs["adaptive"]
    assert sim.ok and run.bound_ratio(run.EB2) <= 1.0 + 1e-3
    assert run.E[-1] < 0.1 * run.E[0]


def test_what_the_rewrite_cannot_take_is_refused_by_name():
    drives = copy.deepcopy(TOY)  # K = B_P / B_R depends on x2, a state the input drives
    drives["dynamics"]["x3"] = "-x3 + x2*(1 + 0.5*x1**2)*u"
    with pytest.raises(SpecError, match=r"enter 2 rows .*depends only on the states"):
        arccm.parse_spec(drives, "d")
    mixed = copy.deepcopy(TOY)
    mixed["reference"] = {"x1": "0.1*sin(t)", "x2": 0.0, "x3": 0.0, "u": "0.0"}
    with pytest.raises(SpecError, match=r"z_x3 = .*all be prescribed .* or all be numbers"):
        arccm.parse_spec(mixed, "m")
    output = copy.deepcopy(TOY)
    output["outputs"] = {"y": "x3"}
    with pytest.raises(SpecError, match="y uses x3, which arccm replaces by z_x3"):
        arccm.parse_spec(output, "o")
    forged = arccm.parse_spec(copy.deepcopy(TOY), "toy").raw
    forged = copy.deepcopy(forged)
    forged["coordinates"]["x"] = {"x3": "z_x3"}
    with pytest.raises(SpecError, match=r"\[coordinates\] x = z_x3 is not the inverse of z"):
        arccm.parse_spec(forged, "f")


CARTPOLE = tomllib.loads((ROOT / "examples" / "cartpole.toml").read_text())


def cartpole_rhs(x, F):
    """The cart-pole from its Lagrangian: cart 1, point mass 0.1 at l = 0.5, theta from upright."""
    M, m, l, g = 1.0, 0.1, 0.5, 9.81
    _, th, v, om = x
    s, c = np.sin(th), np.cos(th)
    mass = np.array([[M + m, m * l * c], [m * l * c, m * l * l]])
    rhs = np.array([F + m * l * s * om**2, m * g * l * s])
    acc = np.linalg.solve(mass, rhs)
    return np.array([v, om, acc[0], acc[1]])


def test_the_cartpole_spec_is_its_lagrangian_in_momentum_coordinates():
    spec = arccm.parse_spec(copy.deepcopy(CARTPOLE), "cartpole")
    assert spec.states == ["p", "theta", "v", "z_omega"]
    assert "arccm works in z_omega = omega + 2*v*cos(theta)" in spec.warnings[0]  # said once
    assert spec.input_map is not None  # F enters v through 1/(1 + 0.1 sin² theta)
    rhs, rng = rows_of(spec), np.random.default_rng(3)

    def to_z(x):  # z_omega = omega + 2 cos(theta) v: the pole's momentum about the pivot / m l²
        return np.array([x[0], x[1], x[2], x[3] + 2 * np.cos(x[1]) * x[2]])

    for x in box_points(rng, [CARTPOLE["domain"][s] for s in CARTPOLE["states"]], 60):
        F = rng.normal() * 10
        mine = jacobian(to_z, x) @ cartpole_rhs(x, F)
        np.testing.assert_allclose(rhs(*to_z(x), F), mine, atol=1e-7)
    assert spec.reference.integrated["z_omega"] == pytest.approx(-2.7030120362079826 + 0.0)


def cartpole_to_z(x):
    return np.array([x[0], x[1], x[2], x[3] + 2 * np.cos(x[1]) * x[2]])


def cartpole_to_z_jacobian(x):
    J = np.eye(4)
    J[3, 1], J[3, 2] = -2 * np.sin(x[1]) * x[2], 2 * np.cos(x[1])
    return J


@pytest.fixture(scope="module")
def cartpole_metric():
    """The shipped metric of examples/cartpole.toml (its synthesis takes about 2.5 min and
    2.1 GB: the slow test below redoes it)."""
    metric = arccm.load_metric(ROOT / "examples" / "cartpole.metric.json")
    # the file is of the spec as read today (regenerate it when the rewrite changes)
    assert metric.spec.raw == arccm.parse_spec(copy.deepcopy(CARTPOLE)).raw
    return metric


def test_the_cartpole_metric_meets_c2_and_c1_for_its_true_b_of_x(cartpole_metric):
    """In the cart-pole's own coordinates, from its Lagrangian: B(x) = mass(θ)⁻¹ e_F has
    B⊥(x) = [e_p, e_θ, (0, 0, cos θ / l, 1)], and W_x = J⁻¹ W_z J⁻ᵀ meets C2 for it and C1 of
    the loop in ν = G(θ) F for several ν, at random points and the 16 corners of X."""
    m, eps, lam = cartpole_metric, 1e-6, cartpole_metric.lam
    assert m.certified and arccm.verify(m, samples=2000).ok

    def b(x):
        return cartpole_rhs(x, 1.0) - cartpole_rhs(x, 0.0)  # the column of F

    def W(x):
        Ji = np.linalg.inv(cartpole_to_z_jacobian(x))
        return Ji @ m.W(cartpole_to_z(x), []) @ Ji.T

    worst_c2, worst_c1, scale = 0.0, -np.inf, 0.0
    box = [CARTPOLE["domain"][s] for s in CARTPOLE["states"]]
    for x in box_points(np.random.default_rng(4), box, 40):
        Wx = W(x)
        scale = max(scale, np.abs(Wx).max())
        dW = [(W(x + eps * e) - W(x - eps * e)) / (2 * eps) for e in np.eye(4)]
        perp = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 2 * np.cos(x[1])], [0, 0, 1.0]])
        bx, db = b(x), jacobian(b, x)
        c2 = sum(bx[k] * dW[k] for k in range(4)) - db @ Wx - Wx @ db.T
        worst_c2 = max(worst_c2, np.abs(perp.T @ c2 @ perp).max())
        G = bx[2]  # ν = G F: the input the metric's Y is for
        Yx = m.Y(cartpole_to_z(x), []) @ np.linalg.inv(cartpole_to_z_jacobian(x)).T
        BY = np.outer(bx / G, Yx[0])
        for nu in (-20.0, 0.0, 20.0):
            F = lambda y, nu=nu: cartpole_rhs(y, nu / b(y)[2])  # noqa: E731
            A, xdot = jacobian(F, x), F(x)
            c1 = -sum(xdot[k] * dW[k] for k in range(4)) + A @ Wx + Wx @ A.T + BY + BY.T
            c1 += 2 * lam * Wx
            worst_c1 = max(worst_c1, np.linalg.eigvalsh(0.5 * (c1 + c1.T)).max())
    assert worst_c2 < 1e-6 * scale
    assert worst_c1 < 0


def test_the_cartpole_catches_the_pole_at_the_top_of_its_swing(cartpole_metric):
    sim = arccm.simulate(cartpole_metric, verbose=False)
    run = sim.runs["adaptive"]
    assert sim.ok and run.bound_ratio(run.EB2) <= 1.0 + 1e-3 and run.tube_ratio <= 1.0
    assert run.E[-1] < 1e-2 * run.E[0]
    theta = run.x[:, 1]
    assert abs(theta[-1]) < 0.02 and theta[0] > 0.6  # up from 0.68 rad, held at upright
    from arccm.simulation.results import run_columns

    cols = run_columns(run, cartpole_metric.spec)  # trajectory.csv has omega beside z_omega
    omega = cols["z_omega"] - 2 * np.cos(cols["theta"]) * cols["v"]
    np.testing.assert_allclose(cols["omega"], omega, atol=1e-12)
    assert cols["omega"][0] == pytest.approx(-2.7030120362079826 + 0.2)  # x0_offset in x


@pytest.mark.slow
@pytest.mark.parametrize("c2", ["strong", "weak"])
def test_the_cartpole_synthesises_from_its_spec(c2):
    """Both forms of C2 in z (about 2.5 min each); the weak one runs the min-norm feedback."""
    data = copy.deepcopy(CARTPOLE)
    data["metric"]["c2"] = c2
    result = arccm.synthesize(arccm.parse_spec(data, "cartpole"), verbose=False)
    assert result.metric.certified and arccm.verify(result.metric, samples=20000).ok
    if c2 == "weak":
        sim = arccm.simulate(result.metric, verbose=False)
        run = sim.runs["adaptive"]
        assert sim.ok and run.bound_ratio(run.EB2) <= 1.0 + 1e-3
    shipped = arccm.load_metric(ROOT / "examples" / "cartpole.metric.json")
    assert result.metric.condition_bound <= 1.1 * shipped.condition_bound


def test_the_cartpole_export_maps_x_to_z_and_closes_the_loop_in_c(cartpole_metric, tmp_path):
    """arccm_to_z of the export (from the file's record) against our own z(x), compiled
    strictly; examples/c/main.c on the export (in z, with F = G(theta)^-1 nu) follows the
    Python run of the same scenario."""
    import subprocess

    from arccm.codegen.compiled import compiler, export_c

    from .test_c_estimator import _agree, _build_main, _python_run

    if compiler() is None:
        pytest.skip("no C compiler here")
    header, source = export_c(cartpole_metric, tmp_path)
    assert "int arccm_to_z(const double *x, double *z);" in header.read_text()
    rng = np.random.default_rng(5)
    xs = box_points(rng, [CARTPOLE["domain"][s] for s in CARTPOLE["states"]], 8)
    rows = ", ".join("{" + ", ".join(repr(float(v)) for v in x) + "}" for x in xs)
    (tmp_path / "to_z.c").write_text(
        '#include <stdio.h>\n#include "arccm_controller.h"\n'
        f"static const double X[{len(xs)}][4] = {{{rows}}};\n"
        "int main(void) {\n    double z[4];\n"
        f"    for (int k = 0; k < {len(xs)}; k++) {{\n"
        "        if (arccm_to_z(X[k], z)) return 1;\n"
        '        printf("%.17g %.17g %.17g %.17g\\n", z[0], z[1], z[2], z[3]);\n    }\n'
        "    return arccm_to_z(0, z) == 0;\n}\n"
    )
    exe = tmp_path / "to_z"
    build = [*compiler(), "-std=c99", "-Wall", "-Werror", f"-I{tmp_path}", str(tmp_path / "to_z.c")]
    res = subprocess.run(
        [*build, str(source), "-o", str(exe), "-lm"], capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    out = subprocess.run([str(exe)], capture_output=True, text=True)
    assert out.returncode == 0
    got = np.loadtxt(out.stdout.splitlines())
    np.testing.assert_allclose(got, [cartpole_to_z(x) for x in xs], rtol=1e-14, atol=1e-14)
    loop = subprocess.run([_build_main(tmp_path), "1.0"], capture_output=True, text=True)
    assert loop.returncode == 0, loop.stderr
    (tmp_path / "loop.csv").write_text(loop.stdout)
    _agree(tmp_path / "loop.csv", _python_run(cartpole_metric, None, 1.0), 1e-7)
