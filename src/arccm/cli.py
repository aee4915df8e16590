"""The ``arccm`` command: synthesize, verify, simulate.

User mistakes (bad spec, bad metric file, bad option) print one line ``arccm: ...`` and exit
with code 2; a failed check exits with 1.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from pathlib import Path

from . import __version__
from .errors import ArccmError, Interrupted, SynthesisFailed, printable
from .limits import exceeded, limit


def _interval_or_number(text: str):
    parts = text.split(",")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number or LOW,HIGH") from None
    if not all(math.isfinite(v) and v > 0 for v in vals):
        raise argparse.ArgumentTypeError(f"'{text}' must be positive and finite")
    if len(vals) == 1:
        return vals[0]
    if len(vals) == 2 and vals[0] < vals[1]:
        return vals
    raise argparse.ArgumentTypeError(f"'{text}' is not a number or LOW,HIGH with LOW < HIGH")


def _at_least(convert, low: float):
    """An argparse type: ``convert(text)``, finite and at least ``low``."""
    what = "an integer" if convert is int else "a number"

    def check(text: str):
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not {what}") from None
        if not (math.isfinite(v) and v >= low):
            raise argparse.ArgumentTypeError(f"'{text}' must be {what} >= {low:g}")
        return v

    return check


_non_negative_float = _at_least(float, 0.0)
_non_negative_int = _at_least(int, 0)
_positive_int = _at_least(int, 1)


def cmd_synthesize(args) -> int:
    from .files import check_output_file
    from .spec import load_spec
    from .synthesis import synthesize
    from .verify import verify

    if args.lam_sweep is not None:
        return _sweep(args)
    if args.workers is not None or args.scheduler is not None:
        raise ArccmError("--workers and --scheduler run a --lam-sweep; add --lam-sweep LOW:HIGH:N")
    check_output_file(args.output)
    spec = load_spec(args.spec)
    parameters_as = args.parameters_as or spec.metric.parameters_as
    if args.grid is not None and parameters_as != "grid":
        raise ArccmError(
            f"--grid {args.grid} applies to grid parameters, but the metric parameters are "
            f"{parameters_as}; add --parameters-as grid (or drop --grid)"
        )
    for line in spec.warnings:
        print(f"arccm: warning: {printable(line)}", file=sys.stderr)
    metric, result = synthesize(
        spec,
        lam=args.lam,
        mu=args.mu,
        grid=args.grid,
        mode=args.mode,
        parameters_as=args.parameters_as,
        solver=args.solver,
        adaptation_rate=args.adaptation_rate,
        verbose=args.solver_log,
        progress=None if not args.quiet else (lambda s: None),
    )
    _save(metric, args.output)  # before the closing check: a failed check loses no solve
    report = verify(metric, samples=args.samples, seed=args.seed)
    metric.record["verification"] = report.to_dict()
    _save(metric, args.output)
    if not args.quiet:
        print(report.table(metric))
    print(f"certified: {metric.record['certificate_basis']}")
    feedback = (
        "weak C2: the min-norm feedback"
        if metric.c2 == "weak"
        else f"matched damping c = {metric.matched_damping:.4g}"
    )
    bound = metric.record.get("solver", {}).get("condition_bound")
    print(
        f"lam = {metric.lam:g}, mu = {metric.mu:g}, gamma = alpha^2 = {metric.gamma:.6g} "
        f"(alpha = {metric.gamma**0.5:.6g}), "
        + (f"condition bound {bound:.5g} (certified), " if bound else "")
        + f"{feedback}; synthesis {result.timings['total_s']:.1f} s; wrote {args.output}"
    )
    return 0 if report.ok else 1


def _sweep(args) -> int:
    from .files import check_output_dir
    from .spec import load_spec, parse_spec
    from .sweep import best, parse_sweep, run_sweep

    if args.lam is not None:
        raise ArccmError("give --lam or --lam-sweep, not both")
    lams = parse_sweep(args.lam_sweep)
    out = Path("sweep" if args.output == "metric.json" else args.output)
    check_output_dir(out)
    if args.workers is not None and args.workers > limit("workers"):
        raise ArccmError(exceeded("workers", args.workers, "--workers"))
    spec = load_spec(args.spec)
    for key in ("mode", "parameters_as", "solver", "mu", "adaptation_rate"):
        value = getattr(args, key)
        if value is not None:  # the overrides go into the spec each task reads
            table = "metric" if key == "parameters_as" else "synthesis"
            spec.raw.setdefault(table, {})[key] = value
    spec = parse_spec(spec.raw, spec.source)
    rows = run_sweep(
        spec,
        lams,
        out,
        workers=args.workers,
        scheduler=args.scheduler,
        samples=args.samples,
        seed=args.seed,
        progress=None if not args.quiet else (lambda s: None),
    )
    print(f"{'lam':>8} {'status':>14} {'gamma':>10} {'cond':>10} {'tube':>10} {'c':>8} {'s':>7}")
    for r in rows:
        print(
            f"{r['lam']:>8.4g} {r['status']:>14} {r.get('gamma', float('nan')):>10.5g} "
            f"{r.get('condition_bound', float('nan')):>10.5g} {r.get('tube', float('nan')):>10.4g} "
            f"{r.get('matched_damping', float('nan')):>8.4g} {r['seconds']:>7.1f}"
        )
    choice = best(rows)
    if choice is None:
        print(f"arccm: no lam of the sweep was certified; wrote {out}/sweep.csv", file=sys.stderr)
        return 1
    print(
        f"best: lam = {choice['lam']:.6g} ({out / choice['metric']}); wrote {out}/: sweep.csv, sweep.png"
    )
    return 0


def _save(metric, path) -> None:
    """Write the metric; if that fails (a full disk), keep the solve in the temporary folder."""
    try:
        metric.save(path)
    except OSError as exc:
        import tempfile

        rescue = Path(tempfile.gettempdir()) / f"arccm-{os.getpid()}-{Path(path).name[:100]}"
        try:
            metric.save(rescue)
        except OSError:
            raise ArccmError(
                f"{path}: cannot be written ({exc.strerror}); the solve is lost"
            ) from None
        raise ArccmError(
            f"{path}: cannot be written ({exc.strerror}); the metric was saved to {rescue}"
        ) from None


def cmd_verify(args) -> int:
    from .metric import load_metric
    from .verify import verify

    metric = load_metric(args.metric)
    report = verify(metric, samples=args.samples, seed=args.seed)
    if not metric.certified:
        print(f"note: the file is uncertified: {metric.uncertified}")
    print(report.table(metric))
    return 0 if report.ok else 1


def _simulate_arguments(ap) -> None:
    ap.add_argument(
        "metric", nargs="?", help="coefficient file (default: the packaged example metric)"
    )
    ap.add_argument("-o", "--out", default="out", help="output folder")
    ap.add_argument("--t-final", type=float, help="simulated time in s (default: the spec's)")
    ap.add_argument("--rate", type=float, help="control rate in Hz (default: the spec's)")
    start = ap.add_mutually_exclusive_group()
    start.add_argument("--x0", type=float, nargs="+", metavar="X", help="initial state")
    start.add_argument(
        "--x0-offset",
        "--offset",
        dest="offset",
        type=float,
        nargs="+",
        metavar="D",
        help="initial state = x_d(0) + offset (default: the spec's x0_offset)",
    )
    ap.add_argument(
        "--theta-true",
        nargs="+",
        metavar="NAME=V",
        help="true parameters of the plant (default: the spec's theta_true)",
    )
    ap.add_argument(
        "--reference-initial",
        nargs="+",
        metavar="NAME=V",
        help="x_d(0) of integrated reference states",
    )
    ap.add_argument(
        "--x2d0", type=float, help="x2 of the reference at t = 0 (= --reference-initial x2=V)"
    )
    ap.add_argument(
        "--estimator",
        choices=["schedule", "frozen", "gradient", "set-membership"],
        help="the adaptive run's estimator (default: the spec's [simulation] estimator)",
    )
    ap.add_argument(
        "--controller",
        choices=["geodesic", "min-norm"],
        help="the feedback law: geodesic u = u_d + int K gamma_s ds, or the pointwise min-norm "
        "one (default: the spec's [simulation] controller, else geodesic)",
    )
    ap.add_argument(
        "--estimator-option",
        nargs="+",
        metavar="NAME=V",
        help="gradient: gain, tau, rate; set-membership: tau, rate, noise_bound "
        "(override [simulation.estimator_options])",
    )
    ap.add_argument(
        "--noise", type=float, default=0.0, help="measurement noise, uniform in [-A, A]"
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the measurement noise")
    ap.add_argument("--degree", type=int, default=6, help="Chebyshev degree of the geodesic")
    ap.add_argument("--nodes", type=int, help="quadrature nodes (default degree + 2)")
    ap.add_argument("--no-figures", action="store_true", help="skip energy.png/pdf and states.png")
    ap.add_argument(
        "--no-domain-check",
        action="store_true",
        help="allow an initial state outside the certified domain (a warning, not an error)",
    )
    ap.add_argument(
        "--uncertified",
        action="store_true",
        help="run a metric whose file fails its digest or spot check (the summary says so)",
    )


def _assignments(items, flag):
    """NAME=VALUE pairs of a command-line flag as a dict (None when the flag is absent)."""
    if items is None:
        return None
    out = {}
    for item in items:
        name, eq, value = item.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            eq = ""
        if not eq or not math.isfinite(out.get(name.strip(), float("nan"))):
            raise ArccmError(f"{flag}: '{item}' is not NAME=NUMBER")
    return out


def cmd_simulate(args) -> int:
    from .files import check_output_dir
    from .metric import load_metric
    from .outputs import format_table, write_outputs
    from .simulate import ATOL, RTOL, packaged_metric_path, simulate

    path = Path(args.metric) if args.metric else packaged_metric_path()
    metric = load_metric(path)
    metric.record["source_file"] = str(path)
    out = Path(args.out)
    check_output_dir(out)
    theta_true = _assignments(args.theta_true, "--theta-true")
    if theta_true is not None:
        theta_true = {**(metric.spec.simulation.theta_true or {}), **theta_true}
    result = simulate(
        metric,
        t_final=args.t_final,
        rate=args.rate,
        x0=args.x0,
        x_offset=args.offset,
        theta_true=theta_true,
        reference_initial=_assignments(args.reference_initial, "--reference-initial"),
        estimator=args.estimator,
        estimator_options=(
            {
                **(metric.spec.simulation.estimator_options or {}),
                **_assignments(args.estimator_option, "--estimator-option"),
            }
            if args.estimator_option
            else None
        ),
        noise=args.noise,
        seed=args.seed,
        x2d0=args.x2d0,
        degree=args.degree,
        nodes=args.nodes,
        check_domain=not args.no_domain_check,
        uncertified=args.uncertified,
        controller=args.controller,
    )
    written = write_outputs(result, out, figures=not args.no_figures)
    print(format_table(result.summary()))
    print(f"wrote {out}/: {', '.join(written)}")
    if not result.ok:
        print(
            f"arccm: the run failed: the energy exceeded EB2, EB3 or EB_online (tolerance rtol "
            f"{RTOL:g}, atol {ATOL:g}), a value was not finite, or the estimate left the "
            "certified estimation error (see summary.json)",
            file=sys.stderr,
        )
        return 1
    return 0


def cmd_campaign(args) -> int:
    from .campaign import Settings, replay_command, run_campaign, write_outputs
    from .files import check_output_dir
    from .metric import load_metric
    from .simulate import packaged_metric_path

    path = Path(args.metric) if args.metric else packaged_metric_path()
    metric = load_metric(path)
    out = Path(args.out)
    check_output_dir(out)
    settings = Settings(
        runs=args.runs,
        seed=args.seed,
        estimator=args.estimator,
        x0_radius=args.x0_radius,
        noise=args.noise,
        t_final=args.t_final,
        rate=args.rate,
        trajectories=str((out / "trajectories").resolve()) if args.keep_trajectories else None,
        uncertified=args.uncertified,
        controller=args.controller,
    )
    records = run_campaign(
        metric, settings, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume
    )
    summary = write_outputs(records, settings, out)
    print(
        f"{summary['runs']} runs: {summary['ok']} ok, {summary['bound_exceeded']} exceeded a "
        f"bound, {summary['failed']} failed"
        + (
            f", {summary['lost']} lost to the infrastructure (--resume runs them again)"
            if summary["lost"]
            else ""
        )
    )
    for key in ("max_E_over_EB2", "max_E_over_EB3", "max_E_over_EB_online"):
        if key in summary:
            w = summary[key]
            print(f"  worst {key}: {w['worst']:.4f} (run {w['worst_run']})")
    bad = [r for r in records if r["status"] != "ok"]
    for r in bad[:5]:
        print(f"  run {r['run']} {r['status']} {printable(r.get('message', ''))}".rstrip())
        print(f"    replay: {replay_command(path, settings, r, metric.spec)}")
    print(f"wrote {out}/: runs.csv, summary.json, campaign.png")
    return 1 if bad else 0


class _Parser(argparse.ArgumentParser):
    """argparse with the one-line error of every other user mistake."""

    def error(self, message):
        print(f"arccm: {message} (see '{self.prog} --help')", file=sys.stderr)
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="arccm",
        description="Adaptive robust control contraction metrics: synthesis, verification, simulation.",
    )
    ap.add_argument("--version", action="version", version=f"arccm {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    fmt = argparse.ArgumentDefaultsHelpFormatter

    s = sub.add_parser(
        "synthesize", formatter_class=fmt, help="synthesise an aRCCM from a system spec (TOML)"
    )
    s.add_argument("spec", help="system spec, e.g. examples/gessow_lopez.toml")
    s.add_argument(
        "-o",
        "--out",
        "--output",
        dest="output",
        default="metric.json",
        help="coefficient file to write",
    )
    s.add_argument(
        "--lam", type=_interval_or_number, help="lam, or LOW,HIGH to bisect (overrides spec)"
    )
    s.add_argument("--mu", type=_interval_or_number, help="mu, or LOW,HIGH (overrides spec)")
    s.add_argument(
        "--grid", type=_positive_int, help="points per metric parameter (overrides spec)"
    )
    s.add_argument(
        "--adaptation-rate",
        type=_non_negative_float,
        help="r = max sum |d theta_hat/dt| for a joint lam, mu search (overrides spec)",
    )
    s.add_argument(
        "--mode",
        choices=["rigorous", "paper"],
        help="rigorous: certify C1-R (metric at theta_hat, dynamics at any vartheta); "
        "paper: the paper's C1 (overrides spec; default rigorous)",
    )
    s.add_argument(
        "--parameters-as",
        choices=["continuous", "grid"],
        help="metric parameters as SOS indeterminates on Theta, or on a grid (overrides spec; "
        "default continuous)",
    )
    s.add_argument("--solver", choices=["clarabel", "scs"], help="SDP solver (overrides spec)")
    s.add_argument(
        "--samples", type=_positive_int, default=100_000, help="samples of the final check"
    )
    s.add_argument("--seed", type=_non_negative_int, default=0, help="seed of the final check")
    s.add_argument("--solver-log", action="store_true", help="print the solver's iteration log")
    s.add_argument(
        "--lam-sweep",
        metavar="LOW:HIGH:N",
        help="solve N values of lam on Dask; -o is then a folder (default: sweep)",
    )
    sweep_where = s.add_mutually_exclusive_group()
    sweep_where.add_argument(
        "--workers", type=_positive_int, help="--lam-sweep: local Dask workers (default: cores)"
    )
    sweep_where.add_argument(
        "--scheduler", help="--lam-sweep: address of an existing Dask scheduler, tcp://host:port"
    )
    s.add_argument("-q", "--quiet", action="store_true", help="only the final line")
    s.set_defaults(func=cmd_synthesize)

    v = sub.add_parser(
        "verify", formatter_class=fmt, help="check a metric file at random points of X x Theta"
    )
    v.add_argument("metric", help="coefficient file written by 'arccm synthesize'")
    v.add_argument("--samples", type=_positive_int, default=100_000)
    v.add_argument("--seed", type=_non_negative_int, default=0)
    v.set_defaults(func=cmd_verify)

    _simulate_arguments(
        sub.add_parser(
            "simulate", formatter_class=fmt, help="simulate the adaptive and frozen controllers"
        )
    )
    sub.choices["simulate"].set_defaults(func=cmd_simulate)

    c = sub.add_parser(
        "campaign",
        formatter_class=fmt,
        help="Monte Carlo over Theta and initial states on a Dask cluster",
    )
    c.add_argument("metric", nargs="?", help="coefficient file (default: the packaged metric)")
    c.add_argument("--runs", type=_positive_int, required=True, help="number of runs")
    c.add_argument("--seed", type=_non_negative_int, default=0, help="campaign seed")
    where = c.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_positive_int, help="local Dask workers (default: cores)")
    where.add_argument("--scheduler", help="address of an existing Dask scheduler, tcp://host:port")
    c.add_argument(
        "--estimator",
        choices=["schedule", "frozen", "gradient", "set-membership"],
        help="estimator",
    )
    c.add_argument(
        "--x0-radius",
        type=_non_negative_float,
        default=0.2,
        help="x(0) = x_d(0) + a point of this ball, scaled by X's half-widths",
    )
    c.add_argument("--noise", type=_non_negative_float, default=0.0, help="measurement noise A")
    c.add_argument(
        "--controller", choices=["geodesic", "min-norm"], help="the feedback law (see simulate)"
    )
    c.add_argument("--t-final", type=float, help="seconds per run (default: the spec's)")
    c.add_argument("--rate", type=float, help="control rate in Hz (default: the spec's)")
    c.add_argument("-o", "--out", default="campaign", help="output folder")
    c.add_argument("--resume", action="store_true", help="skip the runs already in runs.csv")
    c.add_argument(
        "--uncertified",
        action="store_true",
        help="run a metric whose file fails its digest or spot check (the summary says so)",
    )
    c.add_argument(
        "--keep-trajectories",
        action="store_true",
        help="also write each run's trajectory to OUT/trajectories/run_<i>.csv",
    )
    c.set_defaults(func=cmd_campaign)
    return ap


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _raise_interrupted)
    try:
        return args.func(args)
    except SynthesisFailed as exc:
        print(f"arccm: {exc}", file=sys.stderr)
        return 1
    except ArccmError as exc:
        print(f"arccm: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk, a file removed under us: not a user mistake
        where = f"{exc.filename}: " if exc.filename else ""
        print(
            printable(f"arccm: {where}{exc.strerror or exc}; files written before are unchanged"),
            file=sys.stderr,
        )
        return 1
    except (KeyboardInterrupt, Interrupted) as exc:
        # a solver may still run in a worker thread: leave at once, nothing more is written
        code = 130 if isinstance(exc, KeyboardInterrupt) else 128 + exc.signum
        name = "interrupted" if code == 130 else f"stopped by {signal.Signals(code - 128).name}"
        print(f"arccm: {name}; files written before are unchanged", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
