"""A release a user can pip-install: `python -m build` makes a wheel and an sdist from this
checkout; the wheel installs into a brand-new venv and runs there on its own files (the
packaged metric, the C runtime), not on this checkout's: on the python backend where no C
compiler is found, and compiled where one is."""

import json
import os
import shutil
import subprocess
import sys
import tarfile
import zipfile

import pytest

from arccm.codegen.compiled import compiler

from .conftest import ROOT


@pytest.fixture(scope="module")
def dist(tmp_path_factory):
    """The wheel and sdist, built from a copy of the checkout (setuptools' build/ folder
    stays out of it, and no file of an earlier build can slip into these)."""
    source = tmp_path_factory.mktemp("source") / "arccm"
    skip = (".git", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", ".hypothesis")
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(*skip))
    out = tmp_path_factory.mktemp("dist")
    res = subprocess.run(
        [sys.executable, "-m", "build", "--sdist", "--wheel", "--outdir", str(out), str(source)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    return out


def test_the_wheel_and_the_sdist_hold_the_package_s_data(dist):
    (wheel,) = dist.glob("arccm-*.whl")
    (sdist,) = dist.glob("arccm-*.tar.gz")
    names = zipfile.ZipFile(wheel).namelist()
    for needed in (
        "arccm/data/gessow_lopez_metric.json",
        "arccm/codegen/runtime.c",
        "arccm/codegen/estimator.c",
    ):
        assert needed in names, needed
    assert not any(n.startswith(("tests/", "benchmarks/")) for n in names)
    members = tarfile.open(sdist).getnames()
    for c_file in ("runtime.c", "estimator.c"):
        assert any(m.endswith(f"src/arccm/codegen/{c_file}") for m in members)
    assert any(m.endswith("/README.md") for m in members)


def test_the_wheel_installs_in_a_new_venv_and_runs_there(dist, tmp_path):
    (wheel,) = dist.glob("arccm-*.whl")
    venv = tmp_path / "venv"
    # the dependencies come from this interpreter's site-packages; arccm only from the wheel
    subprocess.run(
        [sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True, timeout=300
    )
    python = venv / "bin" / "python"
    subprocess.run(
        [
            python,
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--no-index",
            "--force-reinstall",
            str(wheel),
        ],
        check=True,
        timeout=300,
    )
    code = (
        "import arccm, pathlib; m = arccm.load_metric(arccm.packaged_metric_path()); "
        "print(pathlib.Path(arccm.__file__).resolve()); print(arccm.packaged_metric_path()); "
        "print(m.lam)"
    )
    res = _run(tmp_path, python, "-c", code)
    where, packaged, lam = res.stdout.split()
    assert str(venv.resolve()) in where and str(ROOT) not in where  # the wheel's, not ours
    assert float(lam) == 0.5
    arccm = venv / "bin" / "arccm"
    # no C compiler on PATH: the default backend is python, and the run says so
    bare = {"PATH": str(venv / "bin"), "HOME": str(tmp_path), "CC": ""}
    _run(tmp_path, arccm, "simulate", "--t-final", "0.05", "--no-figures", "--out", "sim", env=bare)
    assert json.loads((tmp_path / "sim" / "summary.json").read_text())["backend"] == "python"
    _run(tmp_path, arccm, "export", packaged, "--lang", "c", "-o", tmp_path / "c")
    assert (tmp_path / "c" / "arccm_controller.c").stat().st_size > 1000
    if compiler() is not None:  # with one: the wheel's runtime.c builds and runs compiled
        cache = {**os.environ, "ARCCM_CACHE": str(tmp_path / "cache")}
        out = ("--t-final", "0.05", "--no-figures", "--out", "simc")
        _run(tmp_path, arccm, "simulate", "--backend", "compiled", *out, env=cache)
        summary = json.loads((tmp_path / "simc" / "summary.json").read_text())
        assert summary["backend"] == "compiled" and summary["ok"]


def _run(cwd, *cmd, env=None) -> subprocess.CompletedProcess:
    """A command of the new venv, in ``cwd``; it must succeed."""
    res = subprocess.run(
        [str(c) for c in cmd], capture_output=True, text=True, timeout=600, cwd=cwd, env=env
    )
    assert res.returncode == 0, res.stderr[-2000:]
    return res
