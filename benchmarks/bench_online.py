"""Online speed: warm geodesic solves and the 10 s closed-loop run, against a scipy baseline,
and the compiled backend (the generated C controller, arccm.codegen) beside the Python one.

The baseline is the straightforward implementation: the same Chebyshev energy and analytic
gradient, minimised by scipy.optimize.minimize(method="BFGS") warm-started from the previous
curve (but not from its Hessian estimate). Both are measured in this run on this machine;
the table reports times, ratios and the optimality residual (so speed costs no accuracy).

    python benchmarks/bench_online.py [METRIC] [--t-final 10] [--rate 1000] [--pvtol]
        [--backend-metrics M ...] [--skip-python-tables] [--convergence PAIRS]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from arccm import load_metric, simulate
from arccm.online.geodesic import Geodesic, GeodesicSolver
from arccm.simulation.simulate import packaged_metric_path

ROOT = Path(__file__).resolve().parents[1]


class ScipyBFGSGeodesic(GeodesicSolver):
    """Baseline: scipy's BFGS on the same discretisation."""

    def solve(self, metric, x_d, x, warm=True):
        c_line = self._line(np.asarray(x_d, float), np.asarray(x, float))
        shape = (self.n, self.Z.shape[1])
        z0 = self._z if (warm and self._z is not None) else np.zeros(shape)

        def fun(zf):
            E, g, _ = self._evaluate(metric, c_line, zf.reshape(shape))
            return E, g.ravel()

        res = minimize(fun, z0.ravel(), jac=True, method="BFGS", options={"gtol": 1e-7})
        z = res.x.reshape(shape)
        self._z = z
        E, _, nodes = self._evaluate(metric, c_line, z)
        pts, vel, m, speed, W, dW = nodes
        residual = float(np.sqrt(self.w @ (speed - E) ** 2) / E) if E > 0 else 0.0
        return Geodesic(
            c_line + z @ self.Z.T, E, pts, vel, m, self.w, W, dW, residual, res.nit, False
        )


def geodesic_table(metric, degrees, steps=2000):
    theta = np.array([0.0, 1.0, 0.075, -0.625])
    fm = metric.at(theta)
    print(f"warm geodesic solves along a 1 kHz reference ({steps} steps), median / p99 in ms")
    print(
        f"{'N':>3} {'arccm':>8} {'p99':>7} {'scipy':>8} {'p99':>7} {'speed-up':>9} "
        f"{'resid arccm':>12} {'resid scipy':>12} {'|dE|/E':>9}"
    )
    for N in degrees:
        out = {}
        for name, cls in (("arccm", GeodesicSolver), ("scipy", ScipyBFGSGeodesic)):
            gs = cls(3, degree=N)
            times, res, E = [], [], []
            for k in range(steps):
                t = k * 1e-3
                xd = np.array([np.sin(t), -0.3 * np.sin(t) ** 2, np.cos(t)])
                x = xd + np.array([0.4, -0.4, 0.4]) * np.exp(-t)
                t0 = time.perf_counter()
                g = gs.solve(fm, xd, x)
                times.append(1e3 * (time.perf_counter() - t0))
                res.append(g.residual)
                E.append(g.energy)
            out[name] = (np.array(times[1:]), np.median(res), np.array(E))
        a, s = out["arccm"], out["scipy"]
        dE = np.max(np.abs(a[2] - s[2]) / s[2])
        print(
            f"{N:>3} {np.median(a[0]):>8.3f} {np.percentile(a[0], 99):>7.3f} {np.median(s[0]):>8.3f} "
            f"{np.percentile(s[0], 99):>7.3f} {np.median(s[0]) / np.median(a[0]):>8.1f}x "
            f"{a[1]:>12.1e} {s[1]:>12.1e} {dE:>9.1e}"
        )


def simulation_table(metric, t_final, rate):
    print(f"\nclosed loop, {t_final:g} s at {rate:g} Hz (RK4, both controllers)")
    print(
        f"{'implementation':<16} {'adaptive s':>11} {'frozen s':>9} {'total s':>8} {'geo median ms':>14}"
    )
    rows = {}
    for name, cls in (("arccm", GeodesicSolver), ("scipy-BFGS", ScipyBFGSGeodesic)):
        r = simulate(
            metric,
            t_final=t_final,
            rate=rate,
            progress=lambda s: None,
            geodesic_solver=cls,
            backend="python",
        )
        s = r.summary()
        rows[name] = s["wall_s"]
        print(
            f"{name:<16} {s['adaptive']['wall_s']:>11.2f} {s['frozen']['wall_s']:>9.2f} "
            f"{s['wall_s']:>8.2f} {s['adaptive']['geodesic_ms_median']:>14.3f}"
        )
    print(f"speed-up of the whole run: {rows['scipy-BFGS'] / rows['arccm']:.1f}x")


def estimator_table(metric, steps=5000):
    """Cost of one estimator step beside one warm geodesic solve, same states, same run."""
    from arccm.online.estimators import Gradient

    spec = metric.spec
    box = list(spec.parameters.values())
    mid = np.mean(np.array(box), axis=1)
    idx = [list(spec.parameters).index(t) for t in spec.metric_parameters]
    est = Gradient(metric.dynamics, mid, box, idx)
    gs = GeodesicSolver(metric.n, degree=6)
    fm = metric.at(mid)
    xs = [np.array([np.sin(k * 1e-3), -0.3, np.cos(k * 1e-3)]) for k in range(steps)]
    est.begin(xs[0])
    t_est, t_geo = [], []
    for k in range(1, steps):
        t0 = time.perf_counter()
        est.step(k * 1e-3, 1e-3, xs[k], np.array([0.1]))
        est.estimate()
        t_est.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        gs.solve(fm, xs[k] * 0.9, xs[k])
        t_geo.append(time.perf_counter() - t0)
    e, g = 1e3 * np.median(t_est), 1e3 * np.median(t_geo)
    print(f"\nestimator step vs warm geodesic solve ({steps} steps), median ms")
    print(f"{'gradient estimator':<20} {e:>8.4f}\n{'geodesic (N = 6)':<20} {g:>8.4f}")
    print(f"estimator / geodesic: {100 * e / g:.1f} %")


def backend_table(metrics, t_final, rate):
    """Per-step cost of the two backends in one run: the whole closed loop (controller, plant,
    reference, estimator, bounds) and the controller's own time per call (the C call alone on
    the compiled backend), with the runs' final energies side by side."""
    from arccm.codegen.compiled import compiler

    if compiler() is None:
        print("\nbackends: no C compiler here; only the python backend runs")
        return
    print(f"\nbackends: {t_final:g} s at {rate:g} Hz, adaptive run, per step (microseconds)")
    print(
        f"{'system':<22} {'python':>8} {'compiled':>9} {'ratio':>6} {'ctrl median':>12} "
        f"{'ctrl p99':>9} {'python E(T)':>12} {'compiled E(T)':>14}"
    )
    for metric in metrics:
        loop, E, geo = {}, {}, None
        for backend in ("python", "compiled"):
            r = simulate(
                metric,
                t_final=t_final,
                rate=rate,
                verbose=False,
                backend=backend,
                runs=("adaptive",),
            )
            loop[backend] = 1e6 * r.summary()["adaptive"]["wall_s"] / (t_final * rate)
            E[backend] = r.runs["adaptive"].E[-1]
            geo = 1e3 * r.runs["adaptive"].geodesic_ms[1:]
        print(
            f"{metric.spec.name:<22} {loop['python']:>8.1f} {loop['compiled']:>9.1f} "
            f"{loop['python'] / loop['compiled']:>5.1f}x {np.nanmedian(geo):>12.1f} "
            f"{np.nanpercentile(geo, 99):>9.1f} {E['python']:>12.4e} {E['compiled']:>14.4e}"
        )


class LandedLineSearch(GeodesicSolver):
    """Baseline of the convergence table: the line search as landed before issue 27, which
    accepts any trial energy (also one from where W is not positive definite)."""

    def _trial(self, metric, c_line, z):
        return self._evaluate(metric, c_line, z)


def cold_pairs(metric, count, seed=0):
    """x_d uniform in the middle half of X, x within 10 % of the box's width of it (clipped to
    X), θ̂ uniform in Θ: a first call, a reset or a jump of the reference."""
    spec = metric.spec
    X = np.array([spec.domain[s] for s in spec.states])
    TH = np.array([spec.parameters[t] for t in spec.parameters]).reshape(-1, 2)
    rng = np.random.default_rng(seed)
    mid, width = X.mean(axis=1), X[:, 1] - X[:, 0]
    for _ in range(count):
        x_d = mid + 0.5 * width * (rng.random(metric.n) - 0.5)
        x = np.clip(x_d + 0.1 * width * (2 * rng.random(metric.n) - 1), X[:, 0], X[:, 1])
        yield x_d, x, TH[:, 0] + (TH[:, 1] - TH[:, 0]) * rng.random(metric.p)


def convergence_table(metrics, pairs):
    """Cold-started geodesics per metric: fallbacks to the straight line of the landed line
    search and of today's (Python) and of the compiled controller, solves that stopped
    unconverged, mean iterations, and E against the straight line's energy."""
    from arccm.codegen.compiled import CompiledController, compiler

    print(f"\ncold geodesics: {pairs} pairs per metric (x within 10 % of the box of x_d)")
    print(
        f"{'system':<22} {'fallback landed':>15} {'fallback':>9} {'fallback C':>11} "
        f"{'unconverged':>12} {'iterations':>11} {'E / E_line':>11}"
    )
    for metric in metrics:
        now, landed = GeodesicSolver(metric.n), LandedLineSearch(metric.n)
        ctrl = CompiledController(metric) if compiler() else None
        fb = {"landed": 0, "now": 0, "c": 0}
        unconverged, iters, ratio = 0, [], []
        for x_d, x, th in cold_pairs(metric, pairs):
            frozen = metric.at(th)
            g = now.solve(frozen, x_d, x, warm=False)
            fb["now"] += g.fallback
            fb["landed"] += landed.solve(frozen, x_d, x, warm=False).fallback
            unconverged += g.iterations >= now.cold_iter
            iters.append(g.iterations)
            zero = np.zeros((metric.n, now.Z.shape[1]))
            ratio.append(g.energy / now._evaluate(frozen, now._line(x_d, x), zero)[0])
            if ctrl is not None:
                ctrl.reset()
                fb["c"] += ctrl(x, x_d, np.zeros(metric.m), th)[1].fallback
        c = f"{fb['c']:>11d}" if ctrl is not None else f"{'-':>11}"
        print(
            f"{metric.spec.name:<22} {fb['landed']:>15d} {fb['now']:>9d} {c} {unconverged:>12d} "
            f"{np.mean(iters):>11.1f} {np.median(ratio):>11.4f}"
        )


def _pvtol_metric():
    """examples/pvtol.toml synthesised here (about 40 s): the PVTOL has no shipped metric."""
    from arccm import load_spec, synthesize

    metric = synthesize(load_spec(ROOT / "examples" / "pvtol.toml"), progress=lambda s: None).metric
    return metric


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("metric", nargs="?", default=str(packaged_metric_path()))
    ap.add_argument("--degrees", type=int, nargs="+", default=[4, 6, 8])
    ap.add_argument("--t-final", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument(
        "--backend-metrics",
        nargs="*",
        default=[str(ROOT / "examples" / "pvtol_drag.metric.json")],
        help="more metrics for the backend table",
    )
    ap.add_argument("--pvtol", action="store_true", help="synthesise the PVTOL for it too")
    ap.add_argument("--skip-python-tables", action="store_true", help="only the backend table")
    ap.add_argument("--convergence", type=int, metavar="PAIRS", help="only the cold-geodesic table")
    args = ap.parse_args()
    metric = load_metric(args.metric)
    if args.convergence:
        shipped = [
            ROOT / "examples" / f for f in ("pvtol_drag.metric.json", "quadrotor.metric.json")
        ]
        convergence_table([metric] + [load_metric(p) for p in shipped], args.convergence)
        return
    if not args.skip_python_tables:
        geodesic_table(metric, args.degrees)
        estimator_table(metric)
        simulation_table(metric, args.t_final, args.rate)
    metrics = [metric] + [load_metric(p) for p in args.backend_metrics]
    if args.pvtol:
        metrics.append(_pvtol_metric())
    backend_table(metrics, args.t_final, args.rate)


if __name__ == "__main__":
    main()
