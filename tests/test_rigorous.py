"""Rigorous (C1-R) and continuous-θ certificates against independent facts.

The toy system ẋ1 = −a x1 + x2, ẋ2 = −b x1² + u has an unmatched parameter a (metric) and a
matched one b, with D depending on x: the case where the paper's C1 does not imply C1-R.
C1-R is re-evaluated here with the dynamics written out by hand and finite differences of W,
at random (x, θ̂, ϑ) and at every corner of X × Θ × Θ — no code shared with arccm.
"""

import itertools
import json

import numpy as np
import pytest

from arccm import parse_spec, synthesize, verify
from arccm.sos import SOSProgram
from arccm.sos.poly import PolyMatrix
from arccm.synthesis import formulation
from arccm.synthesis.acceptance import judge

from .conftest import run_cli

TOY = {
    "name": "toy",
    "states": ["x1", "x2"],
    "inputs": ["u"],
    "parameters": {"a": [0.5, 1.5], "b": [-1.0, 1.0]},
    "dynamics": {"x1": "-a*x1 + x2", "x2": "-b*x1**2 + u"},
    "domain": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0]},
    "metric": {"degree": 2, "parameter_degree": 1, "grid": 3},
    "synthesis": {"lam": 0.4, "mu": 1.0},
}
X_BOX = np.array([[-1.0, 1.0], [-1.0, 1.0]])
TH_BOX = np.array([[0.5, 1.5], [-1.0, 1.0]])


def quiet(_):
    pass


def toy_spec(**synthesis):
    data = json.loads(json.dumps(TOY))
    data["synthesis"].update(synthesis)
    return parse_spec(data, "toy")


def f(x, th):
    return np.array([-th[0] * x[0] + x[1], -th[1] * x[0] ** 2])


def D(x):
    return np.array([[-x[0], 0.0], [0.0, -(x[0] ** 2)]])


def c1r_max_eig(metric, x, th_hat, th_dyn, h=1e-6):
    """λ_max of C1-R by hand: W, Y at θ̂; F, A (finite differences) at ϑ."""
    W = metric.W(x, th_hat)
    Y = metric.Y(x, th_hat)
    F = f(x, th_dyn)
    A = np.column_stack(
        [(f(x + h * e, th_dyn) - f(x - h * e, th_dyn)) / (2 * h) for e in np.eye(2)]
    )
    dW_F = (metric.W(x + h * F, th_hat) - metric.W(x - h * F, th_hat)) / (2 * h)
    B = np.array([[0.0], [1.0]])
    C = -dW_F + A @ W + W @ A.T + B @ Y + Y.T @ B.T + 2 * metric.lam * W
    C += D(x) @ D(x).T / metric.gamma
    return np.linalg.eigvalsh(C)[-1]


def corners():
    for x in itertools.product(*X_BOX):
        for th in itertools.product(*TH_BOX):
            for vth in itertools.product(*TH_BOX):
                yield np.array(x), np.array(th), np.array(vth)


@pytest.fixture(scope="module")
def rigorous_toy():
    result = synthesize(toy_spec(), progress=quiet)
    return result.metric, result


@pytest.fixture(scope="module")
def paper_toy():
    result = synthesize(toy_spec(mode="paper"), parameters_as="grid", progress=quiet)
    return result.metric, result


def test_rigorous_metric_satisfies_c1r_by_hand_at_random_points_and_corners(rigorous_toy):
    metric, result = rigorous_toy
    assert metric.mode == "rigorous" and metric.record["parameters_as"] == "continuous"
    assert "C1-R" in metric.record["certificate_basis"]
    assert result.sos_certificate["certified"] == result.sos_certificate["constraints"]
    assert 0 < metric.matched_damping <= toy_spec().synthesis.max_damping + 1e-6
    rng = np.random.default_rng(4)
    worst = max(
        c1r_max_eig(metric, rng.uniform(*X_BOX.T), rng.uniform(*TH_BOX.T), rng.uniform(*TH_BOX.T))
        for _ in range(400)
    )
    worst_corner = max(c1r_max_eig(metric, *p) for p in corners())
    assert worst < 0 and worst_corner < 0  # the margin is 1e-3, FD error ~1e-8
    report = verify(metric, samples=5000)
    c1r = next(c for c in report.conditions if c.name == "C1-R")
    assert c1r.claimed and report.ok and report.structured_points >= 2**6


def test_paper_mode_metric_violates_c1r_at_the_corners(paper_toy):
    """The gap of the paper's proof (docs/math.md §4): C1 holds, C1-R does not."""
    metric, _ = paper_toy
    assert max(c1r_max_eig(metric, *p) for p in corners()) > 0.1
    report = verify(metric, samples=5000)
    c1 = next(c for c in report.conditions if c.name == "C1")
    c1r = next(c for c in report.conditions if c.name == "C1-R")
    assert c1.claimed and c1.violations == 0 and c1.structured_violations == 0
    assert not c1r.claimed and c1r.structured_violations > 0
    assert report.ok  # paper mode claims C1, not C1-R
    assert "grid points" in metric.record["certificate_basis"]


def test_continuous_gamma_is_at_least_the_grid_gamma():
    """The continuous program implies every grid point's constraints: γ_cont ≥ γ_grid."""
    spec = toy_spec(mode="paper")
    grid = synthesize(spec, parameters_as="grid", grid=2, progress=quiet).metric
    cont = synthesize(spec, parameters_as="continuous", progress=quiet).metric
    assert cont.gamma >= grid.gamma * (1 - 1e-4)


def test_estimation_error_box_gives_a_smaller_gain_or_gamma(rigorous_toy):
    full, _ = rigorous_toy
    tight = synthesize(toy_spec(estimation_error={"a": 0.2, "b": 0.3}), progress=quiet).metric
    assert tight.estimation_error == {"a": 1.0, "b": 0.3}  # a acts on x1: Θ × Θ is covered
    assert (tight.gamma, tight.matched_damping) != (full.gamma, full.matched_damping)
    assert tight.gamma + 1e-6 * tight.matched_damping <= full.gamma + 1e-6 * full.matched_damping


def test_perturbed_decision_values_fail_the_certificate_even_when_optimal():
    form = formulation(toy_spec())
    program = form.program(0.4, 1.0, toy_spec().synthesis)
    res = program.sos.solve("clarabel")
    assert res.status == "optimal" and judge(program, res).accepted
    res.output.x = res.output.x.copy()
    res.output.x[: program.sos.ndec] *= 1.05  # status stays "optimal"
    verdict = judge(program, res)
    assert res.status == "optimal" and not verdict.accepted
    assert "certificates do not check" in verdict.reason


def test_a_constraint_in_an_unboxed_variable_is_never_certified():
    prog = SOSProgram(["x", "y"])
    P = PolyMatrix.from_terms([[2, 0], [0, 0]], [[[1.0]], [[1.0]]], ["x", "y"])  # x² + 1 ≥ 0
    boxed = prog.add_sos(P, domain={"x": (-1, 1)}, margin=0.1)
    free = prog.add_sos(P, margin=0.1)
    res = prog.solve("clarabel")
    assert res.certificate(boxed)["certified"]
    cert = res.certificate(free)
    assert not cert["certified"] and cert["unboxed"] == ["x"]


def test_claiming_a_larger_lam_fails_verify_through_c1(rigorous_toy, tmp_path):
    metric, _ = rigorous_toy
    data = metric.to_dict()
    data["lam"] = 3 * metric.lam
    p = tmp_path / "lam.json"
    p.write_text(json.dumps(data))
    res = run_cli("verify", p, "--samples", "3000")
    assert res.returncode == 1, res.stdout
    rows = {
        line.split()[0]: line.split()
        for line in res.stdout.splitlines()
        if line[:2] in ("C1", "bo")
    }
    assert int(rows["C1"][2]) > 0 and int(rows["bounds"][2]) == 0 and int(rows["bounds"][4]) == 0


def test_a_non_polynomial_matched_parameter_term_gets_a_surrogate_in_c1_r():
    """b·sin(x1) in the actuated row: Y cancels it at θ̂, but the mismatch (ϑ − θ̂)·sin(x1) and
    its Jacobian stay in C1-R's actuated rows, so sin(x1) gets a surrogate with remainder
    bounds; verify evaluates the true sin at samples and corners."""
    data = json.loads(json.dumps(TOY))
    data["dynamics"]["x2"] = "-b*sin(x1) + u"
    spec = parse_spec(data, "toy")
    assert [str(s.term) for s in formulation(spec).surrogates] == ["sin(x1)"]
    metric = synthesize(spec, progress=quiet).metric
    report = verify(metric, samples=20_000)
    assert report.ok and any(c.name == "C1-R" and c.claimed for c in report.conditions)


def test_a_two_state_term_in_a_matched_parameter_factor_is_a_clear_error(tmp_path):
    data = json.loads(json.dumps(TOY))
    data["dynamics"]["x2"] = "-b*sin(x1*x2) + u"
    toml = tmp_path / "toy.toml"
    toml.write_text(_toml(data))
    res = run_cli("synthesize", toml, "-o", tmp_path / "m.json")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "sin(x1*x2) has no surrogate" in res.stderr and "single state" in res.stderr


def _toml(data) -> str:
    lines = [f'name = "{data["name"]}"', f"states = {json.dumps(data['states'])}"]
    lines += [f"inputs = {json.dumps(data['inputs'])}"]
    for table in ("parameters", "dynamics", "domain", "metric", "synthesis"):
        lines.append(f"[{table}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in data[table].items()]
    return "\n".join(lines) + "\n"


def test_the_decoupled_mismatch_is_sound_smaller_and_never_better_than_the_exact_one(
    rigorous_toy,
):
    """a acts on the unactuated row x1 and W depends on it, so the exact C1-R is quadratic
    in θ̂ and ``auto`` decouples δ = ϑ − θ̂ (a variable of its own in Θ − Θ): the certificate
    covers a larger set, so its γ is no smaller, it still holds by hand at random points
    and every corner of X × Θ × Θ, and θ̂ leaves the Gram bases (a smaller program)."""
    decoupled, rd = rigorous_toy
    assert decoupled.record["mismatch"]["how"] == "decoupled"
    re_ = synthesize(toy_spec(mismatch="exact"), progress=quiet)
    exact = re_.metric
    assert exact.record["mismatch"] == {"how": "exact", "why": "mismatch = 'exact'"}
    rng = np.random.default_rng(5)
    for metric in (decoupled, exact):
        pts = [(rng.uniform(*X_BOX.T), rng.uniform(*TH_BOX.T), rng.uniform(*TH_BOX.T))]
        assert max(c1r_max_eig(metric, *p) for p in [*corners(), *pts * 200]) < 0
    assert decoupled.gamma >= exact.gamma * (1 - 1e-4)
    assert rd.problem["columns"] < re_.problem["columns"]


def test_a_condition_affine_in_theta_is_checked_at_the_vertices_of_theta(rigorous_toy):
    """W is affine in the metric parameter a: the bounds and C3 are imposed at a's two
    vertices as SOS in x1 alone (exact: λ_min of a matrix affine in a is concave in it), and
    the file says so; the bounds hold at sampled points off the vertices too."""
    metric, _ = rigorous_toy
    rec = metric.record["uncertainty"]
    for name in ("W>=w_lo", "W<=w_hi", "C3+a", "C3-a"):
        assert rec[name]["indeterminates"]["variables"] == ["x1"], rec[name]  # W(x1, a)
    x = np.random.default_rng(6).uniform(-1, 1, (2000, 2))
    th = np.column_stack([np.random.default_rng(7).uniform(0.5, 1.5, 2000), np.zeros(2000)])
    eig = np.linalg.eigvalsh(metric.W(x, th))
    assert eig.min() >= metric.w_lo and eig.max() <= metric.w_hi
