"""Synthesis and verification against independent facts.

* plain CCM of ẋ1 = −x1 − x1³, ẋ2 = u: W cannot depend on x2 (C2) and the x1-dynamics is
  uncontrollable, so the best rate is λ* = −∂f1/∂x1(0) = 1 (any metric: at x1 = 0 C1 reads
  2(λ − 1)W11 ≤ 0);
* C1–C3 of a synthesised metric re-evaluated with the dynamics written out by hand here and
  derivatives by finite differences of W (no code shared with the synthesis path);
* verify fails (exit 1) on perturbed coefficients.
"""

import json
import re
import tomllib

import numpy as np
import pytest

from arccm import load_metric, load_spec, parse_spec, synthesize, verify, with_options
from arccm.errors import ArccmError

from .conftest import EXAMPLE, run_cli
from .test_rigorous import toy_spec

CUBIC = {
    "name": "cubic",
    "states": ["x1", "x2"],
    "inputs": ["u"],
    "dynamics": {"x1": "-x1 - x1**3", "x2": "u"},
    "domain": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0]},
    "metric": {"degree": 2},
    "synthesis": {"lam": [0.5, 1.5], "bisection_steps": 6},
}


def quiet(_):
    pass


def test_plain_ccm_rate_matches_closed_form():
    result = synthesize(parse_spec(dict(CUBIC)), progress=quiet)
    metric = result.metric
    assert 1.0 - 1.5 / 2**6 - 1e-9 <= metric.lam <= 1.0  # bisection resolution 1/64
    assert [s["status"] for s in result.search][:2] == ["infeasible", "optimal"]  # 1.5 no, 0.5 yes
    assert result.sos_certificate["certified"] == result.sos_certificate["constraints"]
    assert metric.gamma == 0.0 and metric.spec.p == 0
    report = verify(metric, samples=5000)
    assert report.ok
    assert report.realised_lam >= metric.lam - 1e-9


# ---- the example on a small grid, checked by hand-written code ----------------------------
def example_dynamics(x, th, u=0.0):
    x1, x2, x3 = x
    return np.array(
        [x3 - th[0] * x1, -x2 - th[1] * x1**2, np.tanh(x2) - th[2] * x3 - th[3] * x1**2 + u]
    )


def example_D(x):
    return np.array([[-x[0], 0, 0, 0], [0, -(x[0] ** 2), 0, 0], [0, 0, -x[2], -(x[0] ** 2)]])


def fd_jacobian(f, x, h=1e-6):
    return np.column_stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(len(x))])


@pytest.fixture(scope="module")
def small_metric():
    data = tomllib.loads(EXAMPLE.read_text())
    data["metric"].update(degree=2, parameter_degree=1, grid=2, parameters_as="grid")
    data["synthesis"].update(lam=0.3, mu=1.0, mode="paper")
    result = synthesize(parse_spec(data, "example-small"), progress=quiet)
    metric = result.metric
    return metric, result


def test_small_example_certificate_and_hand_check(small_metric):
    metric, result = small_metric
    cert = result.sos_certificate
    assert cert["certified"] == cert["constraints"]
    rng = np.random.default_rng(1)
    grid = metric.record["grid"]["values"]
    worst_c1 = worst_c3 = worst_b = -np.inf
    for _ in range(300):
        x = rng.uniform([-2, -2, -3], [2, 2, 3])
        th = np.array(
            [
                rng.choice(grid["theta1"]),
                rng.choice(grid["theta2"]),
                rng.uniform(-0.6, 0.75),
                rng.uniform(-1.75, 0.5),
            ]
        )
        W = metric.W(x, th)
        Y = metric.Y(x, th)
        A = fd_jacobian(lambda z, th=th: example_dynamics(z, th), x)
        F = example_dynamics(x, th)
        dW_F = (metric.W(x + 1e-6 * F, th) - metric.W(x - 1e-6 * F, th)) / 2e-6
        B = np.array([[0.0], [0.0], [1.0]])
        C1 = (
            -dW_F
            + A @ W
            + W @ A.T
            + B @ Y
            + Y.T @ B.T
            + 2 * metric.lam * W
            + example_D(x) @ example_D(x).T / metric.gamma
        )
        worst_c1 = max(worst_c1, np.linalg.eigvalsh(C1)[-1])
        for i in range(2):
            e = np.zeros(4)
            e[i] = 1e-6
            dth = (metric.W(x, th + e) - metric.W(x, th - e)) / 2e-6
            for s in (1, -1):
                worst_c3 = max(worst_c3, np.linalg.eigvalsh(s * dth - metric.mu * W)[-1])
        ev = np.linalg.eigvalsh(W)
        worst_b = max(worst_b, metric.w_lo - ev[0], ev[-1] - metric.w_hi)
    assert worst_c1 < 1e-6  # FD error ~1e-8; the synthesis margin is 1e-3
    assert worst_c3 < 1e-6
    assert worst_b < 0


def test_verify_fails_on_perturbed_coefficients(small_metric, tmp_path):
    metric, _ = small_metric
    good = tmp_path / "good.json"
    metric.save(good)
    res = run_cli("verify", good, "--samples", "3000")
    assert "C3" in res.stdout and "realised lam" in res.stdout
    data = json.loads(good.read_text())
    coef = np.array(data["W"]["coefficients"])
    coef[0] *= -1.0  # flip the constant term: W is no longer positive definite
    data["W"]["coefficients"] = coef.tolist()
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    res = run_cli("verify", bad, "--samples", "3000")
    assert res.returncode == 1, res.stdout
    assert "FAIL" in res.stdout


def test_packaged_metric_verifies_and_perturbation_fails(packaged_metric, tmp_path):
    report = verify(packaged_metric, samples=20000, seed=3)
    assert report.ok, report.table(packaged_metric)
    assert report.realised_lam >= 0.9 * packaged_metric.lam
    m = packaged_metric
    data = m.to_dict()
    coef = np.array(data["W"]["coefficients"])
    coef *= 1.5  # scaled W breaks W <= w_hi I
    data["W"]["coefficients"] = coef.tolist()
    p = tmp_path / "scaled.json"
    p.write_text(json.dumps(data))
    assert run_cli("verify", p, "--samples", "2000").returncode == 1


def test_metric_derivatives_match_finite_differences(packaged_metric):
    m = packaged_metric
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (5, 3))
    th = rng.uniform(-0.5, 0.5, (5, 4)) + np.array([0, 1, 0, 0])
    h = 1e-6
    dW = m.dW_dx(x, th)
    dT = m.dW_dtheta(x, th)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        np.testing.assert_allclose(dW[:, k], (m.W(x + e, th) - m.W(x - e, th)) / (2 * h), atol=1e-7)
    for i in range(4):
        e = np.zeros(4)
        e[i] = h
        np.testing.assert_allclose(dT[:, i], (m.W(x, th + e) - m.W(x, th - e)) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(
        m.M(x, th) @ m.W(x, th), np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-9
    )
    np.testing.assert_allclose(m.at(th[0]).W(x), m.W(x, th[0]), atol=1e-12)


def test_y_leaves_only_the_matched_damping_in_the_matched_rows(packaged_metric):
    m = packaged_metric
    rng = np.random.default_rng(2)
    x = rng.uniform(-1, 1, (4, 3))
    th = np.array([0.2, 0.9, 0.1, -0.4])
    C = (
        m.c1_terms(x, th)
        + (m.dynamics.B @ m.Y(x, th))
        + np.swapaxes(m.dynamics.B @ m.Y(x, th), 1, 2)
    )
    np.testing.assert_allclose(C[:, 2, :], np.tile([0, 0, -m.matched_damping], (4, 1)), atol=1e-9)


# ---- coefficient files -----------------------------------------------------------------------
@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.update(version=99), "file version 99"),
        (lambda d: d.pop("lam"), "missing field(s) ['lam']"),
        (lambda d: d.update(format="other"), "not an arccm metric file"),
        (lambda d: d["W"]["coefficients"][0][0].__setitem__(0, float("nan")), "non-finite"),
    ],
)
def test_bad_metric_files_fail_clearly(packaged_metric, tmp_path, mutate, message):
    data = json.loads(json.dumps(packaged_metric.to_dict()))
    mutate(data)
    p = tmp_path / "m.json"
    p.write_text(json.dumps(data))
    from arccm.errors import MetricFileError

    with pytest.raises(MetricFileError, match=re.escape(message)):
        load_metric(p)
    res = run_cli("verify", p)
    assert res.returncode == 2 and "Traceback" not in res.stderr and message in res.stderr


def test_corrupted_and_missing_metric_files(tmp_path):
    p = tmp_path / "m.json"
    p.write_text('{"format": "arccm-metric", "vers')
    res = run_cli("verify", p)
    assert res.returncode == 2 and "corrupted" in res.stderr
    res = run_cli("verify", tmp_path / "none.json")
    assert res.returncode == 2 and "metric file not found" in res.stderr


def test_synthesize_cli_writes_a_self_describing_file(tmp_path):
    spec = tmp_path / "cubic.toml"
    spec.write_text(
        'name = "cubic"\nstates = ["x1", "x2"]\ninputs = ["u"]\n'
        '[dynamics]\nx1 = "-x1 - x1**3"\nx2 = "u"\n'
        "[domain]\nx1 = [-1.0, 1.0]\nx2 = [-1.0, 1.0]\n"
        "[metric]\ndegree = 2\n[synthesis]\nlam = 0.8\n"
    )
    out = tmp_path / "m.json"
    res = run_cli("synthesize", spec, "-o", out, "--samples", "2000")
    assert res.returncode == 0, res.stderr
    data = json.loads(out.read_text())
    for key in (
        "format",
        "version",
        "spec",
        "conventions",
        "mode",
        "degrees",
        "grid",
        "W",
        "Y",
        "lam",
        "mu",
        "gamma",
        "w_lo",
        "w_hi",
        "solver",
        "timings",
        "sos_certificate",
        "verification",
    ):
        assert key in data, key
    assert data["conventions"]["lam"].startswith("lam is the distance rate")
    assert data["verification"]["ok"] is True and data["lam"] == 0.8
    assert not list(tmp_path.glob(".m.json.*"))  # no temp file left behind


@pytest.mark.slow
def test_example_on_a_3x3_grid_at_full_degree():
    """The paper's degrees (W quartic in x, quadratic in θ) on a 3×3 grid (about 10 s)."""
    data = tomllib.loads(EXAMPLE.read_text())
    data["metric"]["parameter_degree"] = 2
    result = synthesize(
        parse_spec(data),
        grid=3,
        mode="paper",
        parameters_as="grid",
        progress=quiet,
    )
    metric = result.metric
    assert result.sos_certificate["certified"] == result.sos_certificate["constraints"]
    assert 0 < metric.gamma < 100
    report = verify(metric, samples=20000)
    assert report.conditions[0].name == "C1" and report.realised_lam > 0.45


def test_mu_bisection_finds_the_smallest_feasible_mu():
    result = synthesize(toy_spec(lam=0.3, mu=[1e-4, 3.0], bisection_steps=3), progress=quiet)
    metric = result.metric
    tried = [(s["mu"], s["accepted"]) for s in result.search[:-1]]
    assert tried[0][0] == 1e-4  # the hard end first: with the margins relative to μ·w_lo, a
    # W independent of θ makes even μ = 1e-4 feasible here, and then it is the answer
    accepted = [m for m, ok in tried if ok] + [metric.mu]
    assert metric.mu == min(accepted)
    assert all(m < metric.mu for m, ok in tried if not ok)  # below every μ that failed
    report = verify(metric, samples=5000)
    assert report.realised_mu <= metric.mu + 1e-9


def test_joint_search_maximises_rho_bar():
    result = synthesize(
        toy_spec(lam=[0.1, 0.9], mu=[0.2, 2.0], adaptation_rate=0.5, bisection_steps=2),
        progress=quiet,
    )
    metric = result.metric
    steps = result.search[:-1]
    best = {}
    for s in steps:  # largest accepted λ for each μ tried
        if s["accepted"]:
            best[s["mu"]] = max(best.get(s["mu"], 0.0), s["lam"])
    assert len(best) >= 2
    rho = {mu: 2 * lam - mu * 0.5 for mu, lam in best.items()}
    assert metric.mu == pytest.approx(max(rho, key=rho.get))
    assert 2 * metric.lam - 0.5 * metric.mu == pytest.approx(max(rho.values()))
    assert result.search[-1]["accepted"] and verify(metric, samples=3000).ok
    assert {s["threads"] for s in result.search} == {1}  # a small program: one thread


def test_general_constant_b_two_inputs_acting_together(tmp_path):
    """B_R = [[1, 1], [1, -1]] (a PVTOL-like thrust pair): Y leaves exactly −cI in rows R,
    verify passes on the true dynamics and the closed loop obeys E ≤ E(0)e^{−2λt}."""
    from arccm import simulate

    data = {
        "name": "pair",
        "states": ["x1", "x2", "x3"],
        "inputs": ["u1", "u2"],
        "dynamics": {"x1": "-x1 - x1**3 + x2 + 0.5*x3", "x2": "u1 + u2", "x3": "sin(x1) + u1 - u2"},
        "domain": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0], "x3": [-1.0, 1.0]},
        "metric": {"degree": 2},
        "synthesis": {"lam": 0.5},
        "reference": {"x1": 0.0, "x2": "0.0", "x3": "0.0"},
        "simulation": {"x0_offset": [0.3, -0.2, 0.2], "t_final": 1.0, "rate": 400},
    }
    result = synthesize(parse_spec(data, "pair"), progress=quiet)
    metric = result.metric
    assert result.sos_certificate["certified"] == result.sos_certificate["constraints"]
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (6, 3))
    Q = metric.c1_terms(x, np.zeros(0))
    BY = metric.dynamics.B @ metric.Y(x, np.zeros(0))
    C = Q + BY + np.swapaxes(BY, 1, 2)
    np.testing.assert_allclose(
        C[:, 1:, :],
        np.tile([[0, -metric.matched_damping, 0], [0, 0, -metric.matched_damping]], (6, 1, 1)),
        atol=1e-9,
    )
    assert verify(metric, samples=3000).ok
    run = simulate(metric, progress=quiet).runs["adaptive"]
    assert np.all(run.E <= run.E[0] * np.exp(-2 * metric.lam * run.t) * (1 + 1e-3) + 1e-12)


@pytest.mark.parametrize("refine", [False, True])
def test_condition_objective_reaches_the_closed_form_bound(refine):
    """ẋ1 = −x1 − x1³, ẋ2 = u at λ = 0.8: a constant W = wI is feasible, so the smallest
    certified condition bound is 1 — the imposed bounds are w_lo + ε and w_hi − ε (w_lo = 0.01,
    ε = margin·w_lo: 3e-2, or a tenth of it if the deficits allow), and the certified ones
    absorb the margins: both are w."""
    data = json.loads(json.dumps(CUBIC))
    data["synthesis"] = {"lam": 0.8, "objective": "condition", "refine_margin": refine}
    result = synthesize(parse_spec(data), progress=quiet)
    metric = result.metric
    assert result.solver["objective"] == "condition"
    margin = result.sos_certificate["margin"]
    assert margin == pytest.approx(3e-2) or (refine and margin == pytest.approx(3e-3))
    assert result.solver["condition_bound"] == pytest.approx(1.0, abs=1e-4)
    assert result.condition_bound == result.solver["condition_bound"] and result.ok
    assert result.sos_certificate["certified"] == result.sos_certificate["constraints"] > 0
    assert result.solver["imposed_bounds"]["w_hi"] == pytest.approx(
        0.01 * (1 + 2 * margin), rel=1e-4
    )
    assert metric.w_hi == pytest.approx(metric.w_lo, rel=1e-4)
    assert verify(metric, samples=2000).ok
    data["synthesis"]["objective"] = "gamma"
    with pytest.raises(ArccmError, match="needs parameters"):
        synthesize(parse_spec(data), progress=quiet)


def test_the_refined_margin_is_sized_by_the_deficits():
    """The deficits of the first solve (deficit = ratio·margin) fit three times into the new
    margin, which is between a tenth and a third of the old one, or there is no second solve."""
    from arccm.synthesis.refine import sized_margin

    rng = np.random.default_rng(3)
    for margin in (3e-2, 1e-2, 4.7e-3):
        for ratios in [rng.uniform(0, 0.3, size=5) for _ in range(200)] + [[1e-9], [0.5]]:
            new = sized_margin(margin, ratios)
            worst = max(ratios) * margin  # the largest deficit, relative to the margin's unit
            if new is None:  # (rounded up to two digits, it would be above a third)
                assert max(3 * worst, margin / 10) * 1.1 > margin / 3
                continue
            assert margin / 10 - 1e-15 <= new <= margin / 3 + 1e-15
            assert 3 * worst <= new * (1 + 1e-12)
    assert sized_margin(3e-2, [0.05]) == pytest.approx(4.5e-3)
    assert sized_margin(3e-2, []) is None


def test_a_margin_the_deficits_do_not_need_is_refined_and_pays():
    """The margin protects each certificate against the solver's deficit and costs figures
    (C1's is a surplus of rate): when every deficit fits 30 times into it, one more solve at a
    tenth of it (the floor of the sized margin) certifies a smaller gamma; with
    refine_margin = false the first solve stands."""
    data = tomllib.loads((EXAMPLE.parent / "quickstart.toml").read_text())
    data.setdefault("synthesis", {})["refine_margin"] = False
    r0 = synthesize(parse_spec(json.loads(json.dumps(data))), progress=quiet)
    first = r0.metric
    data["synthesis"]["refine_margin"] = True
    r1 = synthesize(parse_spec(data), progress=quiet)
    refined = r1.metric
    assert r0.sos_certificate["margin"] == pytest.approx(3e-2)
    assert r1.sos_certificate["margin"] == pytest.approx(3e-3)
    assert len(r1.search) == len(r0.search) + 1  # exactly one more solve
    assert r1.sos_certificate["certified"] == r1.sos_certificate["constraints"]
    assert refined.gamma < first.gamma
    report = verify(refined, samples=5000)
    assert report.ok


def test_synthesis_with_the_first_order_solver_certifies_and_records_it():
    """examples/contraction.toml at λ = 0.9 with SCS (its tolerance 1e-6 from the registry):
    the identity contracts at rate 1 (sym ∂f/∂x ⪯ −I), so the best condition bound is 1 —
    SCS's certified bound is within 1e-4 of it, and the file names the solver that ran."""
    from .conftest import ROOT

    spec = load_spec(ROOT / "examples" / "contraction.toml")
    spec = with_options(spec, synthesis={"lam": 0.9})
    metric = synthesize(spec, solver="scs", verbose=False).metric
    assert metric.record["solver"]["name"] == "scs" and metric.spec.synthesis.solver == "scs"
    assert 1.0 <= metric.condition_bound <= 1.0 + 1e-4
    assert verify(metric, samples=2000).ok


def test_the_size_check_names_the_first_order_solver_when_its_blocks_fit(monkeypatch):
    """Before formulation: the paper's example at W degree 12 (θ quadratic) has Gram blocks of
    252 rows, more than the (here 0.5 GB of) memory with Clarabel's dense KKT and 4·252²
    numbers with SCS: the refusal names SCS; with SCS the check lets it through to the full
    estimate after formulation."""
    import types

    from arccm.errors import ArccmError
    from arccm.synthesis import size

    from .conftest import ROOT

    text = (ROOT / "examples" / "gessow_lopez.toml").read_text()
    text = text.replace("degree = 4 ", "degree = 12 ").replace(
        "parameter_degree = 1 ", "parameter_degree = 2 "
    )
    spec = parse_spec(__import__("tomllib").loads(text), "big.toml")
    monkeypatch.setattr(size, "available_memory", lambda: 0.5 * 2**30)
    form = types.SimpleNamespace(
        spec=spec,
        metric_params=spec.metric_parameters,
        parameters=types.SimpleNamespace(how="continuous"),
        U=spec.unactuated,
    )
    with pytest.raises(ArccmError, match=r"252x252; the solve with clarabel .* solver = \"scs\""):
        size.check_size(form)
    form.spec = with_options(spec, synthesis={"solver": "scs"})
    size.check_size(form)  # passes: SCS's blocks fit
