import contextlib
import io
import os
import signal
import subprocess
import sys
import traceback
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "gessow_lopez.toml"

os.environ.setdefault("MPLBACKEND", "Agg")


def run_cli(*args, cwd=None):
    """Run ``arccm ARGS`` in this process (as the console script would) and return a
    CompletedProcess with its exit code, stdout and stderr; an uncaught exception is a
    traceback on stderr and exit code 1, as in a real process."""
    from arccm.cli import main

    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main([str(a) for a in args])
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            except Exception:  # noqa: BLE001 - reported as a real process would
                traceback.print_exc()
                code = 1
    finally:
        os.chdir(here)
        for s, h in handlers.items():
            signal.signal(s, h)
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def run_process(*args, cwd=None, **kwargs):
    """Run ``python -m arccm ARGS`` as a separate process (for signals, exit paths)."""
    return subprocess.run(
        [sys.executable, "-m", "arccm", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        **kwargs,
    )


@pytest.fixture(scope="session")
def packaged_metric():
    from arccm.metric.contraction import load_metric
    from arccm.simulation.simulate import packaged_metric_path

    return load_metric(packaged_metric_path())


TOY_SPEC = """
name = "toy"
states = ["x1", "x2"]
inputs = ["u"]
[parameters]
a = [0.0, 1.0]
[dynamics]
x1 = "-x1 + a*x2"
x2 = "u"
[domain]
x1 = [-1.0, 1.0]
x2 = [-1.0, 1.0]
[metric]
degree = 2
[reference]
x1 = 0.0
x2 = "0.3*sin(t)"
[simulation]
theta_true = { a = 0.7 }
x0_offset = [0.1, -0.1]
t_final = 1.0
rate = 200
"""


@pytest.fixture(scope="session")
def toy_metric_file(tmp_path_factory):
    """The 2-state aRCCM of fault pass 3 (x1' = -x1 + a x2, x2' = u), synthesised (~2 s)."""
    import tomllib

    from arccm import parse_spec, synthesize

    spec = parse_spec(tomllib.loads(TOY_SPEC), "toy.toml")
    metric = synthesize(spec, progress=lambda s: None).metric
    path = tmp_path_factory.mktemp("toy") / "toy.json"
    metric.save(path)
    return path


@pytest.fixture
def toy_metric(toy_metric_file):
    from arccm import load_metric

    return load_metric(toy_metric_file)
