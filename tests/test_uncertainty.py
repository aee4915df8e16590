"""Multi-affine variables: vertices (exact) or dominated (sound, polynomial), and the figures
that are certified — checked at samples and corners with the true functions."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
import sympy

from arccm import load_spec, parse_spec, synthesize, verify
from arccm.sos import SOSProgram
from arccm.sos.poly import from_sympy
from arccm.synthesis import formulation
from arccm.synthesis.acceptance import group_slack
from arccm.synthesis.uncertainty import AUTO_PREFERENCE

from .conftest import ROOT, run_cli

ARM = ROOT / "benchmarks" / "specs" / "flexible_link.toml"
THREE = {
    "name": "three",
    "states": ["x1", "x2", "x3"],
    "inputs": ["u"],
    "parameters": {"a": [0.5, 1.5], "b": [-0.5, 0.5], "c": [-1.0, 1.0]},
    "dynamics": {
        "x1": "x2 - a*x1",
        "x2": "-x2 + x3 + 0.5*sin(x1) + b*x1**2",
        "x3": "-c*x3 + u",
    },
    "domain": {"x1": [-1.5, 1.5], "x2": [-1.5, 1.5], "x3": [-2.0, 2.0]},
    "metric": {"degree": 2, "parameter_degree": 1},
    "synthesis": {"lam": 0.4, "damping_slack": 0.0},
}


def count_c1(spec):
    prog = formulation(spec).program(0.4, 0.5, spec.synthesis).sos
    return sum(c.name.startswith("C1") for c in prog.constraints)


def test_dominated_constraints_grow_linearly_and_vertices_exponentially():
    """C1-R of THREE is affine in x3, ϑa, ϑb, δc and the two remainders of sin: 2^6 = 64
    vertices (32 orbits) against one condition plus at most two per monomial."""
    counts = {}
    for how in ("vertices", "dominated", "auto"):
        data = json.loads(json.dumps(THREE))
        data["synthesis"].update(uncertainty=how, mismatch="exact")  # decoupled adds δa, δb
        counts[how] = count_c1(parse_spec(data))
    assert counts["vertices"] == 32
    assert counts["dominated"] <= 1 + 2 * 6
    assert counts["auto"] == counts["dominated"]
    three = json.loads(json.dumps(THREE))
    three["synthesis"]["mismatch"] = "exact"
    form = formulation(parse_spec(three))
    form.program(0.4, 0.5, form.spec.synthesis)
    record = form.record()["uncertainty"]["C1-R"]
    assert record["treatment"] == "dominated"
    # the estimated costs are recorded, in the order of exactness, and grow with the vertices
    costs = re.search(r"estimated solver cost: (.*)\)$", record["why"]).group(1)
    labels = [part.rsplit(" ", 1)[0] for part in costs.split(", ")]
    values = [float(part.rsplit(" ", 1)[1]) for part in costs.split(", ")]
    assert labels == ["vertices", "remainders dominated", "dominated"]
    assert values[0] > values[1] > values[2]
    assert values[1] > AUTO_PREFERENCE * values[2]  # hence "dominated" was taken


def solved(how):
    data = json.loads(json.dumps(THREE))
    data["synthesis"]["uncertainty"] = how
    result = synthesize(parse_spec(data), progress=lambda s: None)
    return result.metric, result


def test_domination_is_sound():
    metric, result = solved("dominated")
    report = verify(metric, samples=5000)  # the true sin, corners included
    assert report.ok and report.structured_points > 0
    rec = metric.record["uncertainty"]["C1-R"]
    assert (rec["treatment"], rec["why"]) == ("dominated", "uncertainty = 'dominated'")


@pytest.mark.slow
def test_domination_is_never_better_than_the_vertices():
    """3.5 min: the 32 vertex constraints are the expensive part."""
    (mv, rv), (md, rd) = solved("vertices"), solved("dominated")
    assert verify(mv, samples=5000).ok
    assert md.gamma >= mv.gamma * (1 - 1e-3)  # a relaxation of the exact condition
    assert md.gamma <= 1.25 * mv.gamma  # and not far from it on this system
    assert rd.problem["columns"] < rv.problem["columns"]


def test_the_arm_solves_at_the_defaults_with_its_certified_bound():
    """The stiff flexible-link arm on |x1| ≤ π ended in numerical_error at every λ with the
    old defaults; its certified condition bound is the ratio of W's certified bounds, and no
    sampled eigenvalue of W lies outside them."""
    result = synthesize(load_spec(ARM), progress=lambda s: None)
    metric = result.metric
    assert result.solver["condition_bound"] == pytest.approx(metric.w_hi / metric.w_lo)
    assert result.solver["condition_bound"] < 380  # the MATLAB code: 379, surrogate alone
    x = np.random.default_rng(0).uniform(-1, 1, (20_000, 4)) * np.array([np.pi, 5, np.pi, 5])
    corners = np.array(np.meshgrid(*[[-np.pi, np.pi], [-5, 5], [-np.pi, np.pi], [-5, 5]]))
    x = np.vstack([x, corners.reshape(4, -1).T])
    eig = np.linalg.eigvalsh(metric.W(x, np.zeros(0)))
    assert eig[:, 0].min() >= metric.w_lo - 1e-12 and eig[:, -1].max() <= metric.w_hi + 1e-12
    assert verify(metric, samples=5000).ok
    cert = metric.record["sos_certificate"]
    margin, margins = cert["margin"], cert["margins"]
    assert margin == pytest.approx(3e-3)  # the deficits allowed a tenth of the default 3e-2
    assert margins["bounds"] == pytest.approx(margin * 0.01)  # relative to w_lo
    assert margins["C1"] == pytest.approx(margin * 2 * 2.5 * 0.01)  # relative to 2λ·w_lo


def test_phase_one_tells_infeasible_from_feasible():
    x = sympy.Symbol("x")
    prog = SOSProgram(("x",))
    prog.add_sos(from_sympy(x**2 - 1, ("x",)), domain={"x": (-2.0, 2.0)}, margin=1e-3)
    assert prog.best_margin() == pytest.approx(-1.001, abs=1e-3)  # x² − 1 at x = 0
    prog = SOSProgram(("x",))
    prog.add_sos(from_sympy(x**2 + 1, ("x",)), domain={"x": (-2.0, 2.0)}, margin=1e-3)
    assert prog.best_margin(cap=0.5) == pytest.approx(0.5, abs=1e-6)  # feasible, capped


def test_a_group_holds_when_its_slacks_add_up_to_zero_or_more():
    """C ⪯ E₀ + Σ S_m ⪯ −(s₀ + Σ s_m) I: one part short of its margin is covered by the rest;
    a pair S_m ± E_m counts with the smaller of its two slacks."""
    certs = [
        {"group": ("C1", ""), "margin": 1.0, "deficit": 1.5},  # s₀ = −0.5
        {"group": ("C1", "t1"), "margin": 1.0, "deficit": 0.2},  # +0.8 ...
        {"group": ("C1", "t1"), "margin": 1.0, "deficit": 0.6},  # ... and +0.4: counts 0.4
        {"group": ("C1", "t2"), "margin": 1.0, "deficit": 0.9},  # +0.1
        {"group": None, "margin": 1.0, "deficit": 0.0},
    ]
    assert group_slack(certs) == {"C1": pytest.approx(-0.5 + 0.4 + 0.1)}


def test_a_lam_sweep_writes_every_metric_the_table_and_the_trade_off(tmp_path):
    spec = tmp_path / "arm.toml"
    spec.write_text(ARM.read_text())
    out = tmp_path / "sweep"
    res = run_cli(
        "synthesize", spec, "--lam-sweep", "1.0:4.0:3", "-o", out, "--samples", "500", "-q"
    )
    assert res.returncode == 0, res.stderr
    rows = (out / "sweep.csv").read_text().splitlines()
    assert rows[0].startswith("lam,status,gamma,condition_bound") and len(rows) == 4
    certified = [r for r in rows[1:] if ",certified," in r]
    assert len(certified) >= 2 and (out / "sweep.png").stat().st_size > 0
    best = res.stdout.split("best: lam = ")[1].split(" ")[0]
    assert Path(out / f"metric_lam_{float(best):.6g}.json").exists()
    # a larger λ costs condition: the certified bounds grow with λ where both certify
    conds = [float(r.split(",")[3]) for r in certified]
    assert conds == sorted(conds)
    # a plain CCM (no parameters): no γ, ρ̄ or c to read as 0, 0, 1
    for r in certified:
        cells = dict(zip(rows[0].split(","), r.split(","), strict=False))
        assert cells["gamma"] == cells["rho_bar"] == cells["matched_damping"] == ""
    res = run_cli("synthesize", spec, "--lam-sweep", "1:0.5:3", "-o", out)
    assert res.returncode == 2 and "0 < LOW < HIGH" in res.stderr


def test_a_sweep_on_two_local_workers_gives_the_serial_table(tmp_path):
    pytest.importorskip("dask.distributed")
    spec = tmp_path / "arm.toml"
    spec.write_text(ARM.read_text())
    args, tables = ["--lam-sweep", "1.0:2.0:2", "--samples", "500", "-q"], []
    for extra, out in (([], tmp_path / "serial"), (["--workers", "2"], tmp_path / "dask")):
        res = run_cli("synthesize", spec, *args, "-o", out, *extra)
        assert res.returncode == 0, res.stderr
        rows = [r.split(",") for r in (out / "sweep.csv").read_text().splitlines()[1:]]
        tables.append([(float(r[0]), r[1], float(r[3])) for r in rows])
    serial, dask = tables
    assert [r[:2] for r in serial] == [r[:2] for r in dask]
    assert all(abs(a[2] - b[2]) <= 1e-6 * a[2] for a, b in zip(serial, dask, strict=True))


def dominated_three(degree):
    data = json.loads(json.dumps(THREE))
    data["synthesis"].update(uncertainty="dominated", dominator_degree=degree)
    return parse_spec(data)


def test_the_dominators_degree_is_capped_where_asked_and_recorded():
    """Fewer decision variables with each lower cap, the default is the full degree, and the
    file says which degree and how many coefficients the full degree would have had."""
    ndec, records, counts = {}, {}, {}
    for degree in ("full", 2, 0, None):
        spec = dominated_three(degree) if degree is not None else parse_spec(THREE)
        form = formulation(spec)
        ndec[degree] = form.program(0.4, 0.5, form.spec.synthesis).sos.ndec
        treated = form.record()["uncertainty"]
        records[degree] = treated["C1-R"].get("dominator_degree")
        counts[degree] = sum(  # every dominated condition's coefficients at full degree
            int(re.search(r"; (\d+) coefficients", t["dominator_degree"]["why"]).group(1))
            for t in treated.values()
            if "dominator_degree" in t
        )
    assert ndec[0] < ndec[2] < ndec["full"]
    assert records[0]["degree"] == 0 and records[2]["degree"] == 2
    assert records["full"]["degree"] == "full"
    assert records[0]["why"].startswith("dominator_degree = 0, dominator_support = auto (auto: ")
    assert records[None] in (None, records["full"])  # the default is the full degree
    assert counts[0] == counts["full"] > ndec["full"] - ndec[0] > 0


def test_term_sparse_dominators_are_smaller_still_certify_and_never_beat_the_full_ones():
    """dominator_support = "terms": S_m off its diagonal only on E_m's monomials — fewer
    decision variables, every zero of E_m kept off S_m, the record says so, and the result is
    a certificate (verify on the true sin with corners) no better than the full support's."""
    data = json.loads(json.dumps(THREE))
    data["synthesis"].update(uncertainty="dominated", dominator_support="terms")
    sparse_spec = parse_spec(data)
    ndec = {}
    for label, spec in (("full", dominated_three("full")), ("terms", sparse_spec)):
        form = formulation(spec)
        ndec[label] = form.program(0.4, 0.5, form.spec.synthesis).sos.ndec
        record = form.record()["uncertainty"]["C1-R"]["dominator_degree"]
        assert record["support"] == label
    assert ndec["terms"] < ndec["full"]
    # the support itself: E = [[0, v, 0], [v, 0, 0], [0, 0, 1]] in one variable v
    import scipy.sparse as sp

    from arccm.sos.poly import PolyMatrix
    from arccm.synthesis.uncertainty import _support

    exps = np.array([[0], [1]])
    coef = sp.lil_array((2 * 9, 1))
    coef[0 * 9 + 2 * 3 + 2, 0] = 1.0  # the constant 1 at (2, 2)
    coef[1 * 9 + 0 * 3 + 1, 0] = coef[1 * 9 + 1 * 3 + 0, 0] = 1.0  # v at (0, 1), (1, 0)
    E = PolyMatrix(exps, sp.csr_array(coef), (3, 3), ["v"])
    mons = np.array([[0], [1], [2]])
    keep = _support(E, [0, 1, 2], mons, "terms")
    assert keep[:, [0, 1, 2], [0, 1, 2]].all()  # the diagonal: every monomial
    assert keep[:, 0, 1].tolist() == [False, True, False] == keep[:, 1, 0].tolist()
    assert not keep[:, 0, 2].any() and not keep[:, 1, 2].any()  # zero where E is
    entries = _support(E, [0, 1, 2], mons, "entries")
    assert entries[:, 0, 1].all() and not entries[:, 0, 2].any()  # every monomial, E's entries
    full = synthesize(dominated_three("full"), progress=lambda s: None).metric
    sparse = synthesize(sparse_spec, progress=lambda s: None).metric
    assert verify(sparse, samples=5000).ok
    assert sparse.gamma >= full.gamma * (1 - 1e-3)


def test_auto_dominator_support_takes_entries_for_many_coefficients(monkeypatch):
    """auto: full below AUTO_ENTRIES_FROM dominator coefficients, entries from there (fewer
    decision variables), and the file says which and why."""
    from arccm.synthesis import uncertainty

    def treated(threshold):
        monkeypatch.setattr(uncertainty, "AUTO_ENTRIES_FROM", threshold)
        form = formulation(dominated_three("full"))
        ndec = form.program(0.4, 0.5, form.spec.synthesis).sos.ndec
        return ndec, form.record()["uncertainty"]["C1-R"]["dominator_degree"]

    (n_big, big), (n_small, small) = treated(10**9), treated(0)
    assert big["support"] == "full" and small["support"] == "entries" and n_small < n_big
    assert "auto: entries" in small["why"] and "auto: full" in big["why"]


def test_constant_dominators_still_certify_and_never_beat_the_full_degree():
    """A restriction of the dominators is still a certificate (the true sin, corners), and
    its γ is no better than the full degree's."""
    full = synthesize(dominated_three("full"), progress=lambda s: None).metric
    capped = synthesize(dominated_three(0), progress=lambda s: None).metric
    assert verify(capped, samples=5000).ok
    assert capped.gamma >= full.gamma * (1 - 1e-3)
