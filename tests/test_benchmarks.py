"""Every benchmark script runs (a smoke run at a tiny size, in a fresh process): a script the
docs cite must not crash on today's code (issue 32: bench_controllers did). The figures they
print are measured by the scripts themselves, never asserted here; bench_scaling and
bench_tubes run one small system (their full rows take minutes each)."""

import subprocess
import sys

import pytest

from .conftest import ROOT

SMOKE = {
    "bench_controllers.py": ["--t-final", "0.05", "--rate", "100"],
    "bench_campaign.py": ["--runs", "2", "--big", "0", "--t-final", "0.05", "--backend", "python"],
    "bench_examples.py": ["--only", "quickstart", "--t-final", "0.1"],
    "bench_online.py": [
        "--degrees",
        "4",
        "--t-final",
        "0.05",
        "--rate",
        "100",
        "--backend-metrics",
    ],
    "bench_sos.py": ["--ks", "1", "--solvers", "clarabel"],
    "bench_synthesis.py": ["--grids", "2", "--spec", "examples/quickstart.toml"],
    "bench_scaling.py": ["--systems", "3,1,0", "--treatments", "auto", "--out", "{tmp}"],
    "bench_tubes.py": ["--spec", "examples/disturbed.toml", "--rows", "spec", "--samples", "500"],
}


@pytest.mark.parametrize("script", sorted(SMOKE))
def test_each_benchmark_script_runs_at_a_tiny_size(script, tmp_path):
    args = [a.replace("{tmp}", str(tmp_path)) for a in SMOKE[script]]
    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    assert len(res.stdout.strip().splitlines()) >= 2  # a header and at least one row


def test_every_benchmark_script_is_smoke_run():
    assert {p.name for p in (ROOT / "benchmarks").glob("bench_*.py")} == set(SMOKE)
