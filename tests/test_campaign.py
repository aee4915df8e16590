"""Monte Carlo campaigns on Dask: the same records as serial runs, resume, failures recorded."""

import csv
import sys

import pytest

from arccm.campaign import Settings, replay_command, run_campaign, run_one, sample, summarize
from arccm.errors import ArccmError

from .conftest import run_cli

SETTINGS = Settings(runs=4, seed=7, t_final=0.2, rate=200)
DETERMINISTIC = [
    k
    for k in (
        "run",
        "status",
        "theta_true",
        "x0",
        "seed",
        "max_E_over_EB2",
        "max_E_over_EB3",
        "final_energy",
        "peak_abs_u",
    )
]


def quiet(_):
    pass


def test_samples_are_reproducible_and_start_with_the_corners(packaged_metric):
    spec = packaged_metric.spec
    s = Settings(runs=20, seed=3)
    a, b = sample(spec, s, 5), sample(spec, s, 5)
    assert a == b and sample(spec, s, 6) != a
    corners = {tuple(sample(spec, s, i)["theta_true"]) for i in range(16)}
    assert len(corners) == 16 and all(
        v in spec.parameters[t] for c in corners for t, v in zip(spec.parameters, c, strict=True)
    )


def test_dask_gives_the_serial_records_and_resume_finishes_without_repeating(
    packaged_metric, tmp_path
):
    serial = run_campaign(packaged_metric, SETTINGS, tmp_path / "s", serial=True, progress=quiet)
    half = Settings(runs=2, seed=7, t_final=0.2, rate=200)
    run_campaign(packaged_metric, half, tmp_path / "d", workers=2, progress=quiet)  # interrupted
    lines = []
    dask = run_campaign(
        packaged_metric, SETTINGS, tmp_path / "d", workers=2, resume=True, progress=lines.append
    )
    assert "2 recorded, 2 to go" in lines[0]
    with open(tmp_path / "d" / "runs.csv") as fh:
        ids = [int(r["run"]) for r in csv.DictReader(fh)]
    assert sorted(ids) == [0, 1, 2, 3]  # nothing repeated
    for a, b in zip(serial, dask, strict=True):
        for key in DETERMINISTIC:
            if isinstance(a[key], str):
                assert a[key] == b[key], key
            else:
                assert a[key] == pytest.approx(b[key], rel=1e-9), key
    with pytest.raises(ArccmError, match="--resume"):
        run_campaign(packaged_metric, SETTINGS, tmp_path / "d", serial=True, progress=quiet)


def fail_on_run_one(metric, settings, i):
    if i == 1:
        raise RuntimeError("injected failure")
    return run_one(metric, settings, i)


def test_an_exception_in_one_run_is_recorded_and_the_rest_finish(packaged_metric, tmp_path):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    records = run_campaign(
        packaged_metric,
        Settings(runs=3, seed=1, t_final=0.1, rate=200),
        tmp_path,
        workers=2,
        run_function=fail_on_run_one,
        progress=quiet,
    )
    status = {r["run"]: r["status"] for r in records}
    assert status == {0: "ok", 1: "failed", 2: "ok"}
    assert "injected failure" in records[1]["message"]
    s = summarize(records, SETTINGS)
    assert s["failed"] == 1 and s["ok"] == 2
    assert "arccm simulate" in replay_command("m.json", SETTINGS, records[0], packaged_metric.spec)


def test_a_scheduler_that_does_not_answer_is_a_clear_error(tmp_path):
    res = run_cli("campaign", "--runs", "2", "--scheduler", "tcp://127.0.0.1:9", "--out", tmp_path)
    assert res.returncode == 2 and "does not answer" in res.stderr and "Traceback" not in res.stderr


def test_keep_trajectories_writes_one_file_per_run(tmp_path):
    res = run_cli(
        "campaign",
        "--runs",
        "2",
        "--workers",
        "1",
        "--t-final",
        "0.1",
        "--rate",
        "100",
        "--keep-trajectories",
        "--out",
        tmp_path,
    )
    assert res.returncode == 0, res.stderr
    for i in (0, 1):
        header = (tmp_path / "trajectories" / f"run_{i}.csv").read_text().splitlines()[0]
        assert header.startswith("t,E,EB2,EB3,EB_online,x1,x1_d")
    assert (tmp_path / "campaign.png").stat().st_size > 0
    assert '"runs": 2' in (tmp_path / "summary.json").read_text()
