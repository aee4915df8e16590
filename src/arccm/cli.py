"""The ``arccm`` command: synthesize, verify, simulate.

User mistakes (bad spec, bad metric file, bad option) print one line ``arccm: ...`` and exit
with code 2; a failed check exits with 1.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

from . import __version__
from .errors import ArccmError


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

    check_output_file(args.output)
    spec = load_spec(args.spec)
    for line in spec.warnings:
        print(f"arccm: warning: {line}", file=sys.stderr)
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
    report = verify(metric, samples=args.samples, seed=args.seed)
    metric.record["verification"] = report.to_dict()
    metric.save(args.output)
    if not args.quiet:
        print(report.table(metric))
    print(f"certified: {metric.record['certificate_basis']}")
    print(
        f"lam = {metric.lam:g}, mu = {metric.mu:g}, gamma = alpha^2 = {metric.gamma:.6g} "
        f"(alpha = {metric.gamma**0.5:.6g}), matched damping c = {metric.matched_damping:.4g}; "
        f"synthesis {result.timings['total_s']:.1f} s; wrote {args.output}"
    )
    return 0 if report.ok else 1


def cmd_verify(args) -> int:
    from .metric import load_metric
    from .verify import verify

    metric = load_metric(args.metric)
    report = verify(metric, samples=args.samples, seed=args.seed)
    print(report.table(metric))
    return 0 if report.ok else 1


def cmd_simulate(args) -> int:
    from .simulate import run_cli

    return run_cli(args)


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
    s.add_argument("-q", "--quiet", action="store_true", help="only the final line")
    s.set_defaults(func=cmd_synthesize)

    v = sub.add_parser(
        "verify", formatter_class=fmt, help="check a metric file at random points of X x Theta"
    )
    v.add_argument("metric", help="coefficient file written by 'arccm synthesize'")
    v.add_argument("--samples", type=_positive_int, default=100_000)
    v.add_argument("--seed", type=_non_negative_int, default=0)
    v.set_defaults(func=cmd_verify)

    from .simulate import add_arguments

    add_arguments(
        sub.add_parser(
            "simulate", formatter_class=fmt, help="simulate the adaptive and frozen controllers"
        )
    )
    sub.choices["simulate"].set_defaults(func=cmd_simulate)
    return ap


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ArccmError as exc:
        print(f"arccm: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # a solver may still run in a worker thread: leave at once, nothing more is written
        print("arccm: interrupted; files written before are unchanged", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(130)


if __name__ == "__main__":
    sys.exit(main())
