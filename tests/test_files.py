"""Outputs land whole or not at all: staged sets, temporary names that fit, no lost solve.

Fault pass 3, group 6: a full disk or a signal during simulate's outputs left a mix of two runs
and temporary files; a legal 250-character -o lost the synthesis after the solve.
"""

import errno
import json
import sys

import pytest

from arccm.errors import Interrupted
from arccm.files import staged, write_atomic

from .conftest import TOY_SPEC, run_cli


def test_a_failing_set_leaves_the_earlier_set_and_no_temporary_file(tmp_path):
    for name in ("a.txt", "b.txt"):
        (tmp_path / name).write_text("old")

    def full(tmp):
        raise OSError(errno.ENOSPC, "No space left on device")

    for failure in (full, lambda tmp: (_ for _ in ()).throw(Interrupted(15))):
        with pytest.raises((OSError, Interrupted)):
            with staged() as stage:
                stage.write(tmp_path / "a.txt", lambda tmp: tmp.write_text("new"))
                stage.write(tmp_path / "b.txt", failure)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]
        assert {p.read_text() for p in tmp_path.iterdir()} == {"old"}
    with staged(remove=[tmp_path / "b.txt"]) as stage:
        stage.write(tmp_path / "a.txt", lambda tmp: tmp.write_text("new"))
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_temporary_names_fit_the_filesystem(tmp_path):
    """fault pass S-23: '.' + a 250-character name + '.xxxxxxxx.json' exceeded 255."""
    target = tmp_path / ("m" * 250 + ".json")
    write_atomic(target, lambda tmp: tmp.write_text("{}"))
    assert target.read_text() == "{}" and len(list(tmp_path.iterdir())) == 1


def test_a_long_output_name_keeps_the_solve_and_a_too_long_one_is_refused_first(tmp_path):
    spec = tmp_path / "toy.toml"
    spec.write_text(TOY_SPEC)
    legal = tmp_path / ("m" * 245 + ".json")
    res = run_cli("synthesize", spec, "-o", legal, "--samples", "500", "-q")
    assert res.returncode == 0, res.stderr
    assert json.loads(legal.read_text())["format"] == "arccm-metric"
    res = run_cli("synthesize", spec, "-o", tmp_path / ("m" * 260 + ".json"))
    assert res.returncode == 2 and "choose a shorter name" in res.stderr
    assert "arccm synthesize:" not in res.stderr  # refused before any work
    res = run_cli("simulate", "--out", tmp_path / ("o" * 260), "--t-final", "0.01")
    assert res.returncode == 2 and "choose a shorter name" in res.stderr


def test_simulate_outputs_never_mix_two_runs(toy_metric_file, tmp_path, monkeypatch):
    """fault pass S-18: a full disk left a new summary.json beside an old trajectory.csv."""
    out = tmp_path / "o"
    res = run_cli("simulate", toy_metric_file, "--out", out, "--t-final", "0.2")
    assert res.returncode == 0, res.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(before) >= {"summary.json", "trajectory.csv", "energy.png", "states.png"}

    import arccm.simulation.outputs

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", "trajectory.csv")

    monkeypatch.setattr(arccm.simulation.outputs, "write_table", disk_full)
    res = run_cli("simulate", toy_metric_file, "--out", out, "--t-final", "0.4")
    assert res.returncode == 1 and "No space left" in res.stderr and "Traceback" not in res.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # untouched, no temp files
    monkeypatch.undo()
    res = run_cli("simulate", toy_metric_file, "--out", out, "--t-final", "0.4", "--no-figures")
    assert res.returncode == 0
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "trajectory.csv"]
    summary = json.loads((out / "summary.json").read_text())
    last = (out / "trajectory.csv").read_text().strip().splitlines()[-1]
    assert summary["settings"]["t_final"] == 0.4 and float(last.split(",")[0]) == pytest.approx(0.4)


def test_a_full_disk_after_a_solve_keeps_the_metric_elsewhere(tmp_path, monkeypatch):
    """fault pass U17: ENOSPC on -o lost the solve with a traceback; F11 (pass 4): a full disk
    exits 1, as docs/cli.md says, not 2 (a user mistake)."""
    import arccm.metric.contraction

    spec = tmp_path / "toy.toml"
    spec.write_text(TOY_SPEC)
    out = tmp_path / "m.json"
    out.write_text("old")
    real = arccm.metric.contraction.write_json_atomic

    def full_here(path, data):
        if str(path) == str(out):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, data)

    monkeypatch.setattr(arccm.metric.contraction, "write_json_atomic", full_here)
    res = run_cli("synthesize", spec, "-o", out, "--samples", "500", "-q")
    assert res.returncode == 1 and "the metric was saved to" in res.stderr
    rescued = res.stderr.split("the metric was saved to ")[1].strip()
    assert json.loads(open(rescued).read())["format"] == "arccm-metric"
    assert out.read_text() == "old"


def test_interrupted_is_not_an_ordinary_exception():
    assert not issubclass(Interrupted, Exception)  # no `except Exception` swallows SIGTERM
    assert sys.modules["arccm.errors"].Interrupted is Interrupted
