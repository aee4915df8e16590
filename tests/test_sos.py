"""SOS engine against textbook facts: formulation (no solver) and solutions (all backends)."""

import numpy as np
import pytest
import sympy

from arccm.errors import ArccmError
from arccm.sos import SolverError, SOSProgram
from arccm.sos.poly import from_sympy

x, y = sympy.symbols("x y")
PARRILO = 2 * x**4 + 2 * x**3 * y - x**2 * y**2 + 5 * y**4
MOTZKIN = x**4 * y**2 + x**2 * y**4 - 3 * x**2 * y**2 + 1
BPT_377 = sympy.Matrix([[x**2 - 2 * x + 2, x], [x, x**2]])
BACKENDS = ["clarabel", "scs", "cvxpy"]


def program(expr, variables=("x", "y"), symmetric=False, **kw):
    """One SOS constraint; the textbook bases are those without symmetry splitting."""
    prog = SOSProgram(variables, symmetric=symmetric)
    con = prog.add_sos(from_sympy(expr, variables), **kw)
    return prog, con


def basis_set(block, names):
    """Basis of a Gram block as readable strings (y-part first, then monomial)."""
    out = set()
    k = block.basis.shape[1] - len(names)
    for row in block.basis:
        yi = int(np.argmax(row[:k]))
        mono = "*".join(f"{n}^{e}" for n, e in zip(names, row[k:], strict=True) if e) or "1"
        out.add((yi, mono))
    return out


# ---- formulation, no solver -----------------------------------------------------------
def test_parrilo_basis_is_x2_xy_y2():
    prog, con = program(PARRILO)
    assert len(con.blocks) == 1
    assert basis_set(con.blocks[0], "xy") == {(0, "x^2"), (0, "x^1*y^1"), (0, "y^2")}
    problem = prog.build()
    assert problem.n_zero == 5  # x⁴, x³y, x²y², xy³, y⁴
    assert problem.psd_sizes == [3]


def test_motzkin_basis_is_the_half_newton_polytope():
    prog, con = program(MOTZKIN)
    assert basis_set(con.blocks[0], "xy") == {
        (0, "1"),
        (0, "x^1*y^1"),
        (0, "x^2*y^1"),
        (0, "x^1*y^2"),
    }
    assert prog.build().n_zero == 10


@pytest.mark.parametrize("seed", range(6))
def test_newton_filter_is_the_hull_test_of_a_linear_program(seed):
    """The face restriction and the NNLS test keep exactly the candidates c with 2c in the
    convex hull of the support that a plain LP over the whole support accepts, also for
    supports that span only a face (a lower-dimensional hull)."""
    from scipy.optimize import linprog

    from arccm.sos.basis import newton_filter

    rng = np.random.default_rng(seed)
    dim = 3 + seed % 2
    support = rng.integers(0, 7, size=(12, dim))
    if seed % 3 == 0:
        support[:, 0] = 2  # all on one face: the hull is lower-dimensional
    cands = np.unique(rng.integers(0, 4, size=(60, dim)), axis=0)

    def in_hull(p):
        m = support.shape[0]
        A = np.vstack([support.T.astype(float), np.ones((1, m))])
        b = np.concatenate([p.astype(float), [1.0]])
        return linprog(np.zeros(m), A_eq=A, b_eq=b, bounds=(0, None), method="highs").status == 0

    expected = {tuple(c) for c in cands if in_hull(2 * c)}
    assert {tuple(c) for c in newton_filter(cands, support)} == expected
    assert 0 < len(expected) < len(cands) or seed % 3 == 0


def test_bpt_377_matrix_sos_needs_three_monomials():
    prog, con = program(BPT_377, variables=("x",))
    assert basis_set(con.blocks[0], "x") == {(0, "1"), (0, "x^1"), (1, "x^1")}
    problem = prog.build()
    assert problem.psd_sizes == [3]
    assert problem.n_zero == 6


def test_putinar_blocks_for_an_interval():
    prog, con = program(1 - x**2, variables=("x",), domain={"x": (-1.0, 1.0)})
    assert [b.size for b in con.blocks] == [2, 1]  # σ₀ over {1, x}, σ₁ over {1}
    assert [b.multiplier for b in con.blocks] == [None, "x"]
    assert prog.build().n_zero == 3


def test_sign_symmetry_splits_the_motzkin_basis_into_its_four_characters():
    """x⁴y² + x²y⁴ − 3x²y² + 1 is even in x and in y: {1, xy, x²y, xy²} has four characters
    (Gatermann & Parrilo), so its Gram matrix is diagonal by symmetry."""
    _, con = program(MOTZKIN, symmetric=True)
    assert sorted(b.size for b in con.blocks) == [1, 1, 1, 1]
    _, con = program(1 - x**2, variables=("x",), domain={"x": (-1.0, 1.0)}, symmetric=True)
    assert [b.size for b in con.blocks] == [1, 1, 1]  # σ₀ over {1} and {x}, σ₁ over {1}


@pytest.mark.parametrize(
    "expr",
    [x**4 + y**4 - 4 * x * y + 1, sympy.expand((x**2 + y**2 + 1) * MOTZKIN) + x * y, PARRILO],
)
def test_splitting_by_symmetry_loses_nothing(expr):
    """The best lower bound t of p − t is the same with and without the split."""
    values, sizes = [], []
    for symmetric in (False, True):
        prog = SOSProgram(("x", "y"), symmetric=symmetric)
        t = prog.new_scalar()
        con = prog.add_sos(from_sympy(expr, ("x", "y")) - t)
        prog.maximize(t)
        res = prog.solve(tol_gap_abs=1e-9, tol_gap_rel=1e-9)
        assert res.ok
        values.append(res.scalar(t))
        sizes.append(max(b.size for b in con.blocks))
    assert values[1] == pytest.approx(values[0], abs=1e-6)
    assert sizes[1] <= sizes[0]


def test_rows_scale_with_constraints_sharing_variables():
    prog = SOSProgram(("x",), symmetric=False)
    t = prog.new_scalar()
    for k in range(1, 6):
        prog.add_sos(from_sympy(x**4 + k * x, ("x",)) - t)
    problem = prog.build()
    assert problem.A.shape[1] == 1 + 5 * 6  # t and five 3×3 Gram blocks (svec 6)
    assert problem.n_zero == 5 * 5


# ---- solutions ----------------------------------------------------------------------------
@pytest.mark.parametrize("solver", BACKENDS)
def test_parrilo_is_sos(solver):
    prog, con = program(PARRILO)
    res = prog.solve(solver)
    assert res.status == "optimal"
    cert = res.certificate(con)
    assert cert["min_gram_eig"] > -1e-7
    assert cert["max_residual"] < 1e-6


@pytest.mark.parametrize("solver", BACKENDS)
def test_motzkin_is_not_sos_but_its_multiple_is(solver):
    prog, _ = program(MOTZKIN)
    res = prog.solve(solver)
    assert res.status.startswith("infeasible")
    with pytest.raises(SolverError, match="infeasible"):
        res.require_optimal("Motzkin")
    prog, con = program(sympy.expand((x**2 + y**2 + 1) * MOTZKIN))
    res = prog.solve(solver)
    assert res.status == "optimal"
    assert res.certificate(con)["max_residual"] < 1e-6


def test_bpt_377_is_a_matrix_sos():
    prog, con = program(BPT_377, variables=("x",))
    res = prog.solve()
    assert res.ok
    ((_, Q),) = res.gram(con)
    assert np.linalg.eigvalsh(Q)[0] > -1e-8


def test_putinar_certificate_on_an_interval():
    prog, con = program(1 - x**2, variables=("x",), domain={"x": (-1.0, 1.0)})
    assert prog.solve().ok
    prog, _ = program(-(x**2) - sympy.Rational(1, 10), variables=("x",), domain={"x": (-1.0, 1.0)})
    assert prog.solve().status.startswith("infeasible")


def test_putinar_on_a_shifted_box():
    # (x - 1)(3 - x) >= 0 exactly on [1, 3]; slightly larger box must fail
    expr = sympy.expand((x - 1) * (3 - x))
    prog, _ = program(expr, variables=("x",), domain={"x": (1.0, 3.0)})
    assert prog.solve().ok
    prog, _ = program(expr, variables=("x",), domain={"x": (0.9, 3.0)})
    assert not prog.solve().ok


@pytest.mark.parametrize("solver", ["clarabel", "cvxpy"])
def test_global_lower_bound_matches_closed_form(solver):
    # x⁴ + y⁴ − 4xy + 1 has its minimum −1 at (1, 1): ∇ = 0 gives x³ = y, y³ = x.
    prog = SOSProgram(("x", "y"))
    t = prog.new_scalar()
    prog.add_sos(from_sympy(x**4 + y**4 - 4 * x * y + 1, ("x", "y")) - t)
    prog.maximize(t)
    res = prog.solve(solver)
    assert res.ok
    assert abs(res.scalar(t) - (-1.0)) < 1e-6
    assert abs(res.output.objective - (-1.0)) < 1e-6


def test_margin_tightens_the_constraint():
    prog, _ = program(x**2 + sympy.Rational(1, 2), variables=("x",), margin=0.4)
    assert prog.solve().ok
    prog, _ = program(x**2 + sympy.Rational(1, 2), variables=("x",), margin=0.6)
    assert not prog.solve().ok


def test_unknown_solver_and_bad_setting_are_rejected():
    prog, _ = program(PARRILO)
    with pytest.raises(ValueError, match="unknown solver"):
        prog.solve("mosek")
    with pytest.raises(TypeError, match="unknown Clarabel setting"):
        prog.solve("clarabel", not_a_setting=1)


def test_large_programs_are_factored_on_every_core():
    from arccm.sos import clarabel_backend
    from arccm.sos.conic import ConicProblem
    from arccm.sos.process import available_cores

    prog, _ = program(PARRILO)
    small = prog.build()
    assert clarabel_backend.threads(small) == 1
    assert prog.solve().output.info["threads"] == 1
    large = ConicProblem(small.A, small.b, small.c, small.n_zero, [90] * 20)  # 19 GB of KKT
    assert clarabel_backend.threads(large) == available_cores()
    assert clarabel_backend.threads(large, cores=3) == 3  # a sweep's share of the cores
    assert prog.solve(max_threads=2).output.info["threads"] == 2  # a user's setting stands


def _sleep_then(value):
    """A stand-in solve for the child process (module level: it must pickle)."""
    import time

    time.sleep(0.8)
    return value


def _iterating():
    from arccm.sos import process

    process.report_iterate(7, 1e-3, 2e-4, 3e-5)  # what a backend's callback does
    return _sleep_then(1)


def _chatty():
    """Reports an iteration every few microseconds for 0.8 s (a fast first-order solver)."""
    import time

    from arccm.sos import process

    t0, k = time.perf_counter(), 0
    while time.perf_counter() - t0 < 0.8:
        k += 1
        process.report_iterate(k, 1.0 / k, 0.0, 0.0)
    return k


def _allocates(megabytes: int) -> float:
    import numpy as np

    return float(np.ones(megabytes * 2**20 // 8).sum())


def _exits():
    import os

    os._exit(3)


def test_a_long_solve_reports_progress(monkeypatch):
    """A solve running longer than HEARTBEAT_S prints the elapsed time and the child's memory."""
    from arccm.sos import process

    monkeypatch.setattr(process, "HEARTBEAT_S", 0.1)
    lines = []
    assert process.run_interruptible(_sleep_then, 42, progress=lines.append) == 42
    assert len(lines) >= 3 and all(line.startswith("  solver running: ") for line in lines)
    assert "GB resident" in lines[-1] and "iteration" not in lines[-1]
    lines.clear()
    assert process.run_interruptible(_iterating, progress=lines.append) == 1
    assert "iteration 7 (gap 1.0e-03, residuals 2.0e-04/3.0e-05)" in lines[-1]
    lines.clear()  # iterations reported faster than the parent polls do not starve the beat
    assert process.run_interruptible(_chatty, progress=lines.append) > 1000
    assert len(lines) >= 3 and "iteration" in lines[-1]


def test_the_solver_runs_in_a_fork_server_child_and_its_death_is_reported():
    """Not a fork of the caller (whose threads a fork would copy mid-operation): a child of
    the fork server, whose exit without an answer is an error naming the exit code."""
    import os

    from arccm.sos import process

    assert process.START_METHOD == "forkserver"  # Linux has one
    assert process.run_interruptible(os.getppid) != os.getpid()
    with pytest.raises(ArccmError, match=r"solver process died \(exit code 3"):
        process.run_interruptible(_exits)
    with pytest.raises(ZeroDivisionError):  # the child's exception reaches the caller
        process.run_interruptible(divmod, 1, 0)


def test_the_solver_process_reports_its_own_peak_memory():
    """The fork server's child is no child of the caller (RUSAGE_CHILDREN and /usr/bin/time
    miss it), so it measures its own peak: at least the 300 MB it allocated; and every solve
    of an SOS program records it."""
    from arccm.sos import process

    value, peak = process.run_measured(_allocates, 300)
    assert value == 300 * 2**20 // 8 and peak >= 300 * 2**20
    prog, _ = program(PARRILO)
    assert 0 < prog.solve().output.info["peak_gb"] < 8


def test_clarabel_reports_every_iteration(monkeypatch):
    from arccm.sos import clarabel_backend, process

    prog, _ = program(PARRILO)
    seen = []
    monkeypatch.setattr(process, "ITERATE", seen.append)
    out = clarabel_backend.solve(prog.build())
    assert out.status == "optimal"
    assert len(seen) >= out.iterations and seen[-1][0] == out.iterations
    assert 0 <= seen[-1][1] < 1e-6


def test_the_memory_guard_honours_the_address_space_limit():
    """`ulimit -v` 4 GB: the memory the guard counts on is at most that, less what the
    process maps (MemAvailable alone said 19.3 GB under a 6 GB limit)."""
    import subprocess
    import sys

    code = (
        "import resource; resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30)); "
        "from arccm.sos.process import available_memory; print(available_memory())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert 0 < float(out.stdout) < 4 * 2**30


# ---- certificate kinds as types (arccm.sos.certificates) ------------------------------
def test_the_certificate_kinds_compose():
    """Each kind changes the bases as its textbook fact says: with no kind, Parrilo's σ₀ runs
    over every monomial of degree ≤ 2 (6), with Newton over {x², xy, y²}; without Putinar,
    1 − x² on [−1, 1] has no multiplier block and is not certified; without SignSymmetry
    Motzkin's basis is one block of 4, with it four of 1."""
    from arccm.sos.certificates import DiagonalConsistency, Newton, Putinar, SignSymmetry

    _, con = program(PARRILO, certificate=())
    assert [b.size for b in con.blocks] == [6]
    _, con = program(PARRILO, certificate=(DiagonalConsistency(),))  # drops 1, x, y
    assert [b.size for b in con.blocks] == [3]
    _, con = program(PARRILO, certificate=(Newton(), DiagonalConsistency()))
    assert basis_set(con.blocks[0], "xy") == {(0, "x^2"), (0, "x^1*y^1"), (0, "y^2")}
    interval = {"variables": ("x",), "domain": {"x": (-1.0, 1.0)}}
    prog, con = program(1 - x**2, certificate=(Newton(),), **interval)
    assert [b.multiplier for b in con.blocks] == [None] and not prog.solve().ok
    prog, con = program(1 - x**2, certificate=(Putinar(0), Newton()), **interval)
    assert [b.multiplier for b in con.blocks] == [None, "x"] and prog.solve().ok
    _, con = program(MOTZKIN, certificate=(Newton(), DiagonalConsistency()))
    assert [b.size for b in con.blocks] == [4]
    _, con = program(MOTZKIN, certificate=(Newton(), SignSymmetry()))
    assert [b.size for b in con.blocks] == [1, 1, 1, 1]


def test_a_new_kind_needs_no_edit_of_the_builder():
    """A kind of one's own — here one that drops the monomial xy from σ₀'s basis — is called
    by the builder through its hook. Parrilo's polynomial 2x⁴ + 2x³y − x²y² + 5y⁴ needs xy
    (its x²y² coefficient is negative, so it cannot come from squares of x² and y² alone):
    the program without it is infeasible, with it feasible."""
    from arccm.sos.certificates import Newton

    class WithoutXY:
        def reduce(self, basis, support):
            return basis[~((basis[:, 1] == 1) & (basis[:, 2] == 1))]

    prog, con = program(PARRILO, certificate=(Newton(), WithoutXY()))
    assert basis_set(con.blocks[0], "xy") == {(0, "x^2"), (0, "y^2")}
    assert prog.solve().status.startswith("infeasible")
    prog, _ = program(PARRILO, certificate=(Newton(),))
    assert prog.solve().ok


def test_an_unguarded_script_is_not_run_again_in_the_solver_process(tmp_path):
    """Spawn and the fork server re-import the caller's __main__ in each child; a user's
    script without an ``if __name__ == "__main__"`` guard must not run twice."""
    import subprocess
    import sys

    script = tmp_path / "unguarded.py"
    script.write_text(
        "import os\n"
        "from arccm.sos import process\n"
        "print('top level', flush=True)\n"
        "print(process.run_interruptible(os.getpid) != os.getpid(), flush=True)\n"
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["top", "level", "True"]


def test_a_first_order_solver_is_guarded_by_its_own_memory_estimate(monkeypatch):
    """Σ xᵢ⁸ + 1 in four variables has one Gram block of side C(8, 4) = 70: a dense
    2485-square block of an interior-point KKT system (kkt_memory, ~0.3 GB), a projection for
    SCS. With 40 MB free the guard refuses Clarabel, naming SCS and its estimate, and lets SCS
    solve; with 1 MB free it refuses SCS too."""
    from arccm.sos import program as program_module
    from arccm.sos.process import block_memory, kkt_memory

    names = ("a", "b", "c", "d")
    v = sympy.symbols(names)
    prog, con = program(sum(s**8 for s in v) + 1, variables=names)
    assert [b.size for b in con.blocks] == [70]
    interior, first_order = prog.memory_estimate("clarabel"), prog.memory_estimate("scs")
    assert interior == kkt_memory([70], prog.ndec) > 0.25 * 2**30
    assert 0 < first_order < 40 * 2**20 < interior
    assert block_memory(70, "scs") < 40 * 2**20 < block_memory(70, "clarabel")
    monkeypatch.setattr(program_module, "available_memory", lambda: 40 * 2**20)
    with pytest.raises(MemoryError, match=r'with clarabel .*solver = "scs" \(first order: about'):
        prog.solve("clarabel")
    assert prog.solve("scs").ok
    monkeypatch.setattr(program_module, "available_memory", lambda: 2**20)
    with pytest.raises(MemoryError, match="with scs"):
        prog.solve("scs")


def test_scs_reports_its_iterations_to_the_heartbeat(monkeypatch, capsys):
    """SCS has no callback: its log's iteration table feeds the heartbeat (the iterations it
    reports end at the one it stopped at), and nothing is printed unless verbose."""
    import scipy.sparse as sp

    from arccm.sos import process, scs_backend
    from arccm.sos.conic import ConicProblem

    reported = []
    monkeypatch.setattr(process, "ITERATE", reported.append)
    # min x0 + x1 s.t. [[x0, 1], [1, x1]] ⪰ 0 (optimum 2 at x = (1, 1)), in SCS's svec form
    r2 = np.sqrt(2.0)
    A = sp.csc_array(-np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]))
    problem = ConicProblem(A, np.array([0.0, r2, 0.0]), np.array([1.0, 1.0]), 0, [2])
    out = scs_backend.solve(problem, eps_abs=1e-8, eps_rel=1e-8)
    assert out.status == "optimal" and out.objective == pytest.approx(2.0, abs=1e-5)
    iterations = [k for k, *_ in reported]
    assert iterations[0] == 0 and iterations[-1] == out.iterations
    assert capsys.readouterr().out == ""
    scs_backend.solve(problem, verbose=True)
    assert "iter | pri res" in capsys.readouterr().out
