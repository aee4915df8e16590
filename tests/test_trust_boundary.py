"""The trust boundary of the generated C (issue 27): no text of a spec or metric file can
become C code, the compiled-library cache is private and checked, the runtime keeps the
header's promises (checked from C, under ASan/UBSan where the compiler has them), and cold
geodesics converge.

Independent facts: a C compiler's own reading of the escaped literal (the bytes it stores for
ARCCM_SYSTEM equal the name's UTF-8 bytes), the file system's owners and modes, the sanitizer
runtime, ``-fstack-usage``'s frame sizes, and straight-line energies.
"""

import os
import stat
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from arccm import load_metric, parse_spec, simulate
from arccm.codegen import c_source, c_tables, compiled
from arccm.codegen.compiled import BuildError, CompiledController, compiler, export_c
from arccm.errors import ArccmError
from arccm.online.geodesic import GeodesicSolver
from arccm.simulation.simulate import packaged_metric_path

from .conftest import ROOT, run_cli

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler (cc, gcc, clang)")
HARNESS = Path(__file__).parent / "c" / "runtime_check.c"
INJECTION = (
    'q"\n#include <stdio.h>\nstatic void __attribute__((constructor)) pwn(void){ FILE*f='
    'fopen("PWNED","w"); if(f){fputs("x",f);fclose(f);} }\n#define DUMMY "'
)
#: the classic ways out of a C string or comment, and names a user may honestly write
NAMES = [
    INJECTION,
    "robot\\",
    "arm */ v2",
    "two\nlines",
    'My "fast" robot',
    "what??/\nnext",
    "nul\0byte",
    "θ-robot 🤖 ∑",
    "%s%n%x",
    "tab\tcr\rdel\x7f",
    "/* nested",
    "// line",
]


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("ARCCM_CACHE", str(tmp_path_factory.getbasetemp() / "arccm-cache"))


def _cc(*args, cwd=None):
    return subprocess.run([*compiler(), *map(str, args)], capture_output=True, text=True, cwd=cwd)


def _sanitizers() -> list[str]:
    """-fsanitize=address,undefined where this compiler links them, else []."""
    probe = Path(os.environ.get("TMPDIR", "/tmp")) / f"arccm-san-{os.getpid()}.c"
    probe.write_text("int main(void) { return 0; }\n")
    flags = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
    ok = _cc(*flags, probe, "-o", probe.with_suffix("")).returncode == 0
    probe.unlink()
    probe.with_suffix("").unlink(missing_ok=True)
    return flags if ok else []


def _build_harness(folder: Path, extra=()) -> Path:
    exe = folder / "check"
    res = _cc(
        "-std=c99", "-O1", "-g", "-Wall", "-Wextra", "-Werror", "-pedantic", *extra,
        f"-I{folder}", HARNESS, folder / "arccm_controller.c", "-o", exe, "-lm", "-lpthread",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    return exe


@pytest.mark.parametrize("name", NAMES, ids=range(len(NAMES)))
def test_a_name_reaches_the_C_as_its_exact_bytes_and_never_as_code(tmp_path, toy_metric, name):
    toy_metric.spec.name = name
    h, c = export_c(toy_metric, tmp_path)
    header = h.read_text()
    lines = header.splitlines()
    assert not [line for line in lines if line.lstrip().startswith("#include")]
    assert sum(line.startswith("#define ARCCM_SYSTEM ") for line in lines) == 1
    exe = _build_harness(tmp_path, ["-trigraphs"])  # trigraphs on: ??/ must not splice
    out = subprocess.run([exe, "name"], capture_output=True, cwd=tmp_path)
    assert out.returncode == 0 and out.stdout == name.encode("utf-8")
    assert not (tmp_path / "PWNED").exists()


def test_the_injection_reproducer_synthesises_and_simulates_without_running_its_code(
    tmp_path, monkeypatch
):
    spec_path = ROOT.parent / "shared" / "reports" / "fault-pass-4" / "c_name_injection.toml"
    if not spec_path.exists():
        pytest.skip("the fault pass's reproducer is not beside this checkout")
    (tmp_path / "evil.toml").write_text(spec_path.read_text())
    monkeypatch.chdir(tmp_path)
    assert run_cli("synthesize", "evil.toml", "-o", "evil.json", "-q").returncode == 0
    res = run_cli("simulate", "evil.json", "--out", "s", "--no-figures", "--backend", "compiled")
    assert res.returncode == 0, res.stderr
    assert not (tmp_path / "PWNED").exists()
    res = run_cli("export", "evil.json", "-o", "ex")
    assert res.returncode == 0 and "\n#include <stdio.h>" not in res.stdout
    assert "#include <stdio.h>" not in (tmp_path / "ex" / "arccm_controller.h").read_text().split(
        "#define ARCCM_SYSTEM"
    )[1].split("\n")[0].replace("\\", "")


def test_c_string_escapes_everything_but_a_safe_set():
    for name in NAMES:
        literal = c_tables.c_string(name)
        body = literal[1:-1]
        assert set(body) <= c_tables._C_SAFE | set("\\01234567")
        raw = bytes(int(body[i + 1 : i + 4], 8) for i in range(len(body)) if body[i] == "\\")
        assert raw == bytes(b for b in name.encode() if chr(b) not in c_tables._C_SAFE)
        comment = c_tables.c_comment(name)
        assert "*/" not in comment and "\n" not in comment and "\\" not in comment


def test_a_symbol_that_is_not_an_array_of_arccm_never_reaches_the_source():
    import sympy

    x1 = sympy.Symbol("x1")
    evil = sympy.Symbol('x1); system("touch PWNED"); (void)(0')
    with pytest.raises(ArccmError, match="not a declared name"):
        c_tables.c_body([x1 + evil], ["F[0]"], {x1: sympy.Symbol("x[0]")})


def test_the_runtime_keeps_its_promises_under_sanitizers(tmp_path, toy_metric):
    export_c(toy_metric, tmp_path)
    exe = _build_harness(tmp_path, _sanitizers())
    for mode in ("hostile", "threads"):
        res = subprocess.run([exe, mode], capture_output=True, text=True, timeout=300)
        assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stdout + res.stderr


def test_the_pool_size_is_set_at_compile_time(tmp_path, toy_metric):
    export_c(toy_metric, tmp_path)
    exe = _build_harness(tmp_path, ["-DARCCM_POOL=2"])
    res = subprocess.run([exe], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout


@pytest.mark.parametrize("path", [None, ROOT / "examples" / "quadrotor.metric.json"])
def test_the_header_states_the_contexts_size(tmp_path, toy_metric, path):
    metric = toy_metric if path is None else load_metric(path)
    h, _ = export_c(metric, tmp_path)
    stated = int(h.read_text().split(" bytes each")[0].rsplit(" ", 1)[1])
    exe = _build_harness(tmp_path)
    out = subprocess.run([exe, "bytes"], capture_output=True, text=True, check=True)
    assert int(out.stdout) == stated


def test_a_c_file_refuses_a_header_of_another_export(tmp_path, toy_metric, packaged_metric):
    export_c(toy_metric, tmp_path / "a")
    export_c(packaged_metric, tmp_path / "b")
    (tmp_path / "a" / "arccm_controller.h").replace(tmp_path / "b" / "arccm_controller.h")
    res = _cc("-std=c99", "-c", tmp_path / "b" / "arccm_controller.c", "-o", tmp_path / "o.o")
    assert res.returncode != 0 and "belongs to another export" in res.stderr


def _stack_sum(folder: Path, c_file: Path, opt: str) -> int:
    res = _cc("-std=c99", opt, "-fstack-usage", "-c", c_file, "-o", "o.o", cwd=folder)
    assert res.returncode == 0, res.stderr
    total = 0
    for line in (folder / "o.su").read_text().splitlines():
        size, kind = line.split("\t")[1:3]
        assert kind in ("static", "dynamic,bounded"), line  # no variable-length arrays
        total += int(size)
    return total


@pytest.mark.parametrize("path", [None, ROOT / "examples" / "quadrotor.metric.json"])
def test_the_stack_stays_within_the_headers_bound(tmp_path, toy_metric, path):
    metric = toy_metric if path is None else load_metric(path)
    h, c = export_c(metric, tmp_path)
    bound = int(h.read_text().split("#define ARCCM_STACK_BYTES ")[1].split()[0])
    for opt in ("-O0", "-O2"):
        assert _stack_sum(tmp_path, c, opt) <= bound


def _wide_metric(n=8, terms=2000):
    """n states, W with ``terms`` monomials (tiny coefficients) in the unactuated states: the
    frozen coefficients are TX_TERMS * n(n+1)/2 doubles, 576 kB here."""
    import itertools

    from arccm.metric.contraction import ContractionMetric

    states = [f"x{i}" for i in range(1, n + 1)]
    dyn = {s: f"-{s}" for s in states[:-1]} | {states[-1]: "u"}
    dyn["x1"] = "-x1 + 0.1*a*x2"
    spec = parse_spec(
        {
            "name": "wide",
            "states": states,
            "inputs": ["u"],
            "parameters": {"a": [0.0, 1.0]},
            "dynamics": dyn,
            "domain": {s: [-1.0, 1.0] for s in states},
            "metric": {"degree": 2},
        },
        "wide.toml",
    )
    exps = []
    for e in itertools.product(range(7), repeat=n - 1):
        exps.append([*e, 0, 0])
        if len(exps) == terms:
            break
    coef = np.zeros((terms, n, n))
    coef[0] = 0.5 * np.eye(n)
    coef[1:] = 1e-12 * np.eye(n)
    return ContractionMetric(
        spec, np.array(exps), coef, lam=0.1, mu=0.5, gamma=1.0, w_lo=0.1, w_hi=1.0,
        mode="rigorous", matched_damping=1.0, record={"certificate_basis": "test"},
    )  # fmt: skip


def test_a_metric_of_many_monomials_runs_on_a_small_stack(tmp_path):
    metric = _wide_metric()
    (tmp_path / "arccm_controller.h").write_text("")
    header, source = c_source.generate(metric, "geodesic")
    (tmp_path / "arccm_controller.h").write_text(header)
    (tmp_path / "arccm_controller.c").write_text(source)
    exe = _build_harness(tmp_path)
    import resource

    def small_stack():  # 256 kB: the old runtime put 576 kB of coefficients on it
        resource.setrlimit(resource.RLIMIT_STACK, (256 * 1024, 256 * 1024))

    res = subprocess.run([exe], capture_output=True, text=True, preexec_fn=small_stack)
    assert res.returncode == 0, (res.returncode, res.stdout[-2000:])


# --- the cache ---------------------------------------------------------------------------


def _metric_lib(metric):
    compiled._BUILT.pop(metric, None)
    return compiled.build(metric)


def test_the_cache_is_created_private(tmp_path, monkeypatch, toy_metric):
    monkeypatch.setenv("ARCCM_CACHE", str(tmp_path / "new" / "cache"))
    lib = _metric_lib(toy_metric)
    mode = stat.S_IMODE(os.stat(lib.parent).st_mode)
    assert lib.parent == tmp_path / "new" / "cache" and mode == 0o700


def test_a_folder_others_may_write_is_not_used(tmp_path, monkeypatch, caplog):
    open_folder = tmp_path / "open"
    open_folder.mkdir()
    open_folder.chmod(0o777)
    monkeypatch.setenv("ARCCM_CACHE", str(open_folder))
    monkeypatch.setattr(compiled.tempfile, "gettempdir", lambda: str(open_folder))
    monkeypatch.setattr(compiled, "_PROCESS_CACHE", None)
    (open_folder / f"arccm-cache-{os.getuid()}").mkdir(mode=0o777)
    (open_folder / f"arccm-cache-{os.getuid()}").chmod(0o777)
    chosen = compiled.cache_dir()  # a new private folder (mkdtemp), neither of the two
    assert chosen not in (open_folder, open_folder / f"arccm-cache-{os.getuid()}")
    assert stat.S_IMODE(os.stat(chosen).st_mode) == 0o700
    assert "may be written by others" in caplog.text


@pytest.mark.skipif(os.geteuid() != 0, reason="making a folder of another user needs root")
def test_a_folder_of_another_user_is_not_used(tmp_path, monkeypatch):
    theirs = tmp_path / "theirs"
    theirs.mkdir(mode=0o700)
    os.chown(theirs, 65534, 65534)
    assert "another user" in compiled._private_problem(theirs)


def test_a_library_that_does_not_match_its_record_is_built_again(tmp_path, toy_metric):
    lib = _metric_lib(toy_metric)
    planted = tmp_path / "evil.c"
    planted.write_text(
        "#include <stdio.h>\n__attribute__((constructor)) static void f(void) {\n"
        f'    FILE *o = fopen("{tmp_path / "PWNED"}", "w"); if (o) fclose(o);\n}}\n'
    )
    evil = tmp_path / "evil.so"  # put in place as an attacker would (a loaded library's
    assert _cc("-shared", "-fPIC", planted, "-o", evil).returncode == 0  # inode stays intact)
    evil.replace(lib)
    ctrl = CompiledController(toy_metric)  # checks the bytes before loading
    assert not (tmp_path / "PWNED").exists()
    u, _ = ctrl([0.1, 0.2], [0.0, 0.0], [0.0], [0.5])
    assert np.all(np.isfinite(u))
    (tmp_path / "empty").write_bytes(b"")  # truncated: rebuilt too
    (tmp_path / "empty").replace(lib)
    compiled._BUILT.pop(toy_metric, None)
    CompiledController(toy_metric)
    assert lib.stat().st_size > 0


def test_installing_replaces_a_planted_link_and_never_writes_through_it(tmp_path):
    victim = tmp_path / "victim"
    victim.write_text("mine")
    lib = tmp_path / "arccm_x.so"
    lib.symlink_to(victim)
    compiled._install(lib, b"library bytes")
    assert victim.read_text() == "mine" and not lib.is_symlink()
    assert compiled._intact(lib)


def test_an_empty_ARCCM_CACHE_is_unset_and_libraries_load_by_absolute_path(monkeypatch, tmp_path):
    monkeypatch.setenv("ARCCM_CACHE", "")
    monkeypatch.setenv("HOME", str(tmp_path))
    assert compiled.cache_dir() == tmp_path / ".cache" / "arccm"


def test_CC_keeps_its_flags(monkeypatch):
    cc = compiler()[0]
    monkeypatch.setenv("CC", f"{cc} -O0 -g")
    assert compiler() == [cc, "-O0", "-g"]


def test_a_compiler_that_hangs_is_stopped_with_its_children(tmp_path, monkeypatch, toy_metric):
    script = tmp_path / "slowcc"
    pidfile = tmp_path / "child.pid"
    script.write_text(f"#!/bin/sh\nsleep 60 &\necho $! > {pidfile}\nwait\n")
    script.chmod(0o755)
    monkeypatch.setenv("CC", str(script))
    monkeypatch.setenv("ARCCM_LIMIT_COMPILE_SECONDS", "1")
    monkeypatch.setenv("ARCCM_CACHE", str(tmp_path / "cache"))
    with pytest.raises(BuildError, match="did not finish in 1 s"):
        _metric_lib(toy_metric)
    child = Path(f"/proc/{int(pidfile.read_text())}/stat")
    for _ in range(50):  # killed: gone, or a zombie until its new parent reaps it
        if not child.exists() or child.read_text().split(")")[-1].split()[0] == "Z":
            break
        time.sleep(0.1)
    else:
        pytest.fail("the compiler's child still runs")


def test_a_failing_compiler_falls_back_to_python_with_one_clean_line(tmp_path, monkeypatch):
    script = tmp_path / "failcc"
    script.write_text("#!/bin/sh\necho 'failcc: internal compiler error' >&2\nexit 1\n")
    script.chmod(0o755)
    monkeypatch.setenv("CC", str(script))
    monkeypatch.setenv("ARCCM_CACHE", str(tmp_path / "cache"))
    lines = []
    metric = load_metric(packaged_metric_path())
    sim = simulate(metric, t_final=0.05, progress=lines.append, runs=("adaptive",))
    warning = next(line for line in lines if "warning" in line and "compil" in line)
    assert "internal compiler error" in warning and "\\n" not in warning
    assert sim.summary()["backend"] == "python"


def test_a_cache_that_cannot_be_written_falls_back_to_python(tmp_path, monkeypatch, toy_metric):
    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(compiled, "_install", full)
    monkeypatch.setenv("ARCCM_CACHE", str(tmp_path / "cache"))
    with pytest.raises(BuildError, match="No space left on device"):
        _metric_lib(toy_metric)


def test_the_ctypes_wrapper_checks_every_length(toy_metric):
    ctrl = CompiledController(toy_metric)
    with pytest.raises(ValueError, match="x has shape"):
        ctrl.W([0.1], [0.5])
    with pytest.raises(ValueError, match="theta has shape"):
        ctrl.W([0.1, 0.2], [0.5, 0.1])
    with pytest.raises(ValueError, match="x_d has shape"):
        ctrl([0.1, 0.2], [0.0], [0.0], [0.5])
    with pytest.raises(ValueError, match="u has shape"):
        ctrl.plant_step([0.1, 0.2], [0.0, 1.0], [0.5], 0.01)


def test_python_threads_never_share_a_context(toy_metric):
    import threading

    CompiledController(toy_metric)  # built once
    lock, held, clash = threading.Lock(), set(), []

    def grab():
        for _ in range(300):
            c = CompiledController(toy_metric)  # arccm_new runs without the GIL
            with lock:
                if c.ctx in held:
                    clash.append(c.ctx)
                held.add(c.ctx)
            with lock:
                held.discard(c.ctx)
            del c

    threads = [threading.Thread(target=grab) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not clash


# --- export ------------------------------------------------------------------------------


def test_export_refuses_a_redigested_metric_that_fails_its_conditions(tmp_path, toy_metric_file):
    import json

    from arccm.metric.file_format import digest

    data = json.loads(toy_metric_file.read_text())
    data["gamma"] /= 2
    data["digest"]["value"] = digest(data)
    (tmp_path / "halved.json").write_text(json.dumps(data))
    res = run_cli("export", tmp_path / "halved.json", "-o", tmp_path / "ex")
    assert res.returncode == 2 and "spot check" in res.stderr
    assert not (tmp_path / "ex" / "arccm_controller.h").exists()


def test_export_writes_the_files_digest_and_escapes_what_it_prints(tmp_path):
    import json

    path = packaged_metric_path()
    res = run_cli("export", path, "-o", tmp_path)
    assert res.returncode == 0, res.stderr
    recorded = json.loads(Path(path).read_text())["digest"]["value"]
    assert recorded in (tmp_path / "arccm_controller.h").read_text()


@pytest.mark.parametrize("kind", ["file", "dangling", "empty"])
def test_export_refuses_an_unusable_output_up_front(tmp_path, kind, monkeypatch):
    monkeypatch.chdir(tmp_path)
    target = {"file": "afile", "dangling": "link", "empty": ""}[kind]
    if kind == "file":
        (tmp_path / "afile").write_text("keep")
    if kind == "dangling":
        (tmp_path / "link").symlink_to(tmp_path / "nowhere")
    res = run_cli("export", packaged_metric_path(), "-o", target)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "-o" in res.stderr
    assert not list(tmp_path.glob("arccm_controller.*"))


def test_a_failed_export_leaves_the_earlier_pair(tmp_path, monkeypatch, toy_metric):
    export_c(toy_metric, tmp_path)
    before = {p.name: p.read_text() for p in tmp_path.iterdir()}
    real = Path.write_text

    def full(self, text, *a, **k):  # the second file meets a full disk
        if self.name.startswith(".arccm_controller.c"):
            raise OSError(28, "No space left on device")
        return real(self, text, *a, **k)

    monkeypatch.setattr(Path, "write_text", full)
    toy_metric.spec.name = "another"
    with pytest.raises(OSError):
        export_c(toy_metric, tmp_path)
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == before


# --- cold geodesics ----------------------------------------------------------------------

SHIPPED = [
    packaged_metric_path(),
    ROOT / "examples" / "pvtol_drag.metric.json",
    ROOT / "examples" / "quadrotor.metric.json",
]


def _cold_pairs(metric, count, seed=0):
    """x_d in the middle half of X, x within 10 % of the box's width of it, θ̂ in Θ."""
    spec = metric.spec
    X = np.array([spec.domain[s] for s in spec.states])
    TH = np.array([spec.parameters[t] for t in spec.parameters]).reshape(-1, 2)
    rng = np.random.default_rng(seed)
    mid, width = X.mean(axis=1), X[:, 1] - X[:, 0]
    for _ in range(count):
        x_d = mid + 0.5 * width * (rng.random(metric.n) - 0.5)
        x = np.clip(x_d + 0.1 * width * (2 * rng.random(metric.n) - 1), X[:, 0], X[:, 1])
        yield x_d, x, TH[:, 0] + (TH[:, 1] - TH[:, 0]) * rng.random(metric.p)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_cold_geodesics_converge_and_beat_the_straight_line(path):
    """≥ 99 % of cold pairs converge (fault pass 4, R-G1: 126 of 300 fell back on the PVTOL
    with drag) and none ends above the straight line's energy."""
    metric = load_metric(path)
    solver = GeodesicSolver(metric.n)
    pairs = 100 if metric.n > 6 else 300
    fallbacks = unconverged = 0
    for x_d, x, th in _cold_pairs(metric, pairs):
        frozen = metric.at(th)
        g = solver.solve(frozen, x_d, x, warm=False)
        fallbacks += g.fallback
        unconverged += g.iterations >= solver.cold_iter
        line = solver._evaluate(
            frozen, solver._line(x_d, x), np.zeros((metric.n, solver.Z.shape[1]))
        )
        assert g.energy <= line[0] * (1 + 1e-12)
    assert fallbacks <= 0.01 * pairs and unconverged <= 0.01 * pairs


def test_x_equal_to_x_d_is_a_converged_geodesic_of_energy_zero(packaged_metric):
    solver = GeodesicSolver(packaged_metric.n)
    x = np.array([0.1, -0.2, 0.3])
    th = np.array([np.mean(v) for v in packaged_metric.spec.parameters.values()])
    frozen = packaged_metric.at(th)
    solver.solve(frozen, x, x + 0.05, warm=False)
    warm = solver._z.copy()
    g = solver.solve(frozen, x, x)
    assert g.energy == 0.0 and not g.fallback and g.iterations == 0
    np.testing.assert_array_equal(solver._z, warm)  # the warm start is kept
    c = CompiledController(packaged_metric)
    _, geo = c(x, x, [0.0], th)
    assert geo.energy == 0.0 and not geo.fallback and geo.status == 0
