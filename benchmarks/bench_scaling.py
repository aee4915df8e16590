"""How synthesis cost grows with the uncertain variables: a family of chains, per treatment.

A chain x_i' = −x_i + x_{i+1} (i < n), x_n' = u with p parameters (odd ones on unactuated rows,
−θ_j x_j, so W depends on them; even ones matched, −θ_j x_n) and k trigonometric terms
0.3 sin(x_i) in unactuated rows. Each system is synthesised once per treatment
([synthesis] uncertainty = auto, vertices, dominated) in a fresh process under /usr/bin/time,
which gives the wall time and the peak memory; the certified γ (or condition bound) is read
from the metric file. The number of multi-affine variables C1-R is affine in (actuated
state, swept parameters, remainders) is the x-axis of the plot. With --baseline SRC (the
src folder of another arccm checkout) the default treatment also runs on that code, in the
same run, for the ratio column. The shipped examples are rows too (--examples).

    python benchmarks/bench_scaling.py [--quick] [--examples] [--baseline SRC] [--timeout S]
        [--out DIR] [--readme]

--readme writes the shipped examples' rows into README.md between its bench_scaling markers
(atomically), so the README's table is always a run's output.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TREATMENTS = ("auto", "vertices", "dominated")
EXAMPLES = (
    "examples/gessow_lopez.toml",
    "benchmarks/specs/arccm3_sin.toml",
    "examples/pvtol.toml",
    "examples/pvtol_drag.toml",
    "examples/flexible_joint.toml",
    "examples/quadrotor.toml",
)
README_BEGIN, README_END = "<!-- bench_scaling: begin -->", "<!-- bench_scaling: end -->"


def chain_spec(n: int, p: int, k: int, uncertainty: str | None) -> str:
    states = [f"x{i}" for i in range(1, n + 1)]
    rows = {s: f"-{s} + x{i + 2}" for i, s in enumerate(states[:-1])}
    rows[states[-1]] = "u"
    params = {}
    for j in range(1, p + 1):
        name = f"theta{j}"
        params[name] = [0.5, 1.5] if j % 2 else [-0.5, 0.5]
        if j % 2:  # on an unactuated row: a metric parameter
            row = states[(j // 2) % (n - 1)]
            rows[row] += f" - {name}*{row}"
        else:  # matched
            rows[states[-1]] = f"-{name}*{states[-1]} + " + rows[states[-1]]
    for i in range(k):
        rows[states[i % (n - 1)]] += f" + 0.3*sin({states[i % (n - 1)]})"
    w_states = sorted({states[i % (n - 1)] for i in range(k)} or {states[0]})
    lines = [f'name = "chain-n{n}-p{p}-k{k}"', f"states = {json.dumps(states)}", 'inputs = ["u"]']
    lines += ["[parameters]"] + [f"{t} = {v}" for t, v in params.items()]
    lines += ["[dynamics]"] + [f'{s} = "{rows[s]}"' for s in states]
    lines += ["[domain]"] + [f"{s} = [-1.0, 1.0]" for s in states]
    lines += ["[metric]", "degree = 2", "parameter_degree = 1", f"states = {json.dumps(w_states)}"]
    lines += ["[synthesis]", "lam = 0.3", "mu = 0.5", "damping_slack = 0"]
    if not p:
        lines.append('objective = "condition"')
    if uncertainty:
        lines.append(f'uncertainty = "{uncertainty}"')
    return "\n".join(lines) + "\n"


def affine_count(spec_text: str) -> int:
    """The variables C1-R is multi-affine in, for the x-axis (this checkout's formulation)."""
    sys.path.insert(0, str(ROOT / "src"))
    import tomllib

    from arccm import parse_spec
    from arccm.synthesis import formulation
    from arccm.synthesis.uncertainty import _split_variables

    spec = parse_spec(tomllib.loads(spec_text), "bench")
    form = formulation(spec)
    program = form.program(0.3, 0.5, spec.synthesis)
    W = program.W
    (_, C, _), *_ = form.c1_conditions(W, {}, 0.3, program.beta, program.damping)
    box = {**form.box_U, **form.parameters.domain}
    return len(_split_variables(form, C, box)[0])


def run(spec_text: str, src: Path, timeout: float) -> dict:
    """One synthesis in a fresh process: wall time, peak memory, the certified figure."""
    with tempfile.TemporaryDirectory() as tmp:
        spec, out = Path(tmp) / "spec.toml", Path(tmp) / "m.json"
        spec.write_text(spec_text)
        env = {**os.environ, "PYTHONPATH": str(src)}
        cmd = ["/usr/bin/time", "-f", "MAXRSS_KB=%M", sys.executable, "-m", "arccm", "synthesize"]
        cmd += [str(spec), "-o", str(out), "--samples", "2000", "-q"]
        t0 = time.perf_counter()
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
        except subprocess.TimeoutExpired:
            return {"status": f"timeout {timeout:g} s", "seconds": timeout}
        wall = time.perf_counter() - t0
        rss = [ln for ln in res.stderr.splitlines() if ln.startswith("MAXRSS_KB=")]
        row = {"seconds": wall, "peak_gb": int(rss[-1].split("=")[1]) / 2**20 if rss else None}
        if not out.exists():
            row["status"] = res.stderr.strip().splitlines()[-2][:80] if res.stderr else "failed"
            return row
        data = json.loads(out.read_text())
        row["status"] = "ok" if data["verification"]["ok"] else "verify failed"
        row["gamma"] = data["gamma"]
        row["condition_bound"] = data["solver"].get("condition_bound", data["w_hi"] / data["w_lo"])
        row["constraints"] = data["problem"]["constraints"]
        return row


def systems(quick: bool):
    """(n, p, k): one axis at a time from (4, 1, 1)."""
    out = [(n, 1, 1) for n in (range(3, 9) if not quick else (3, 5))]
    out += [(4, p, 1) for p in (range(0, 5) if not quick else (0, 2))]
    out += [(4, 1, k) for k in (range(0, 4) if not quick else (0, 3))]
    seen, unique = set(), []
    for s in out:
        if s not in seen:
            seen.add(s)
            unique.append(s)
    return unique


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a few systems only")
    ap.add_argument("--examples", action="store_true", help="also the shipped examples (auto)")
    ap.add_argument("--baseline", type=Path, help="src folder of another arccm, for ratios")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per synthesis")
    ap.add_argument(
        "--example-timeout", type=float, default=1800.0, help="seconds per shipped example"
    )
    ap.add_argument("--readme", action="store_true", help="write the examples' table to README")
    ap.add_argument("--out", type=Path, default=Path("bench_scaling"), help="table and plot")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for n, p, k in systems(args.quick):
        text = chain_spec(n, p, k, None)
        count = affine_count(text)
        for how in TREATMENTS:
            row = {"system": f"chain n={n} p={p} k={k}", "affine": count, "treatment": how}
            if how == "vertices" and count > 8:
                row.update(status=f"skipped: 2^{count} vertices", seconds=None)
            else:
                row.update(run(chain_spec(n, p, k, how), ROOT / "src", args.timeout))
            rows.append(row)
            print(_line(row), flush=True)
        if args.baseline:
            row = {"system": f"chain n={n} p={p} k={k}", "affine": count, "treatment": "baseline"}
            row.update(run(text, args.baseline, args.timeout))
            rows.append(row)
            print(_line(row), flush=True)
    if args.examples:
        for path in EXAMPLES:
            name, text = Path(path).stem, (ROOT / path).read_text()
            row = {"system": name, "affine": affine_count(text), "treatment": "auto"}
            row.update(run(text, ROOT / "src", args.example_timeout))
            rows.append(row)
            print(_line(row), flush=True)
            if args.baseline:
                row = {"system": name, "affine": rows[-1]["affine"], "treatment": "baseline"}
                row.update(run(text, args.baseline, args.timeout))
                rows.append(row)
                print(_line(row), flush=True)
    (args.out / "bench_scaling.json").write_text(json.dumps(rows, indent=1))
    table = markdown(rows)
    (args.out / "bench_scaling.md").write_text(table)
    print(table)
    plot(rows, args.out / "bench_scaling.png")
    if args.readme:
        write_readme(rows, ROOT / "README.md")
    return 0


def write_readme(rows, path: Path) -> None:
    """The examples' rows (default treatment, ratio to the baseline) between the README's
    markers; the file is replaced atomically."""
    base = {r["system"]: r for r in rows if r["treatment"] == "baseline"}
    lines = [
        README_BEGIN,
        "| example | time s | peak GB | certified γ | certified cond bound | time / baseline |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["system"].startswith("chain") or r["treatment"] == "baseline":
            continue
        b = base.get(r["system"], {})
        if b.get("status") == "ok":
            ratio = f"{r['seconds'] / b['seconds']:.2f}"
        elif str(b.get("status", "")).startswith("timeout"):
            ratio = f"< {r['seconds'] / b['seconds']:.2f} (baseline: {b['status']})"
        else:
            ratio = "– (baseline cannot run it)" if b else ""
        time_s = f"{r['seconds']:.1f}" if r["status"] == "ok" else r["status"]
        lines.append(f"| {r['system']} | {time_s} | {_figures(r)} | {ratio} |")
    lines.append(README_END)
    text = path.read_text()
    head, sep, rest = text.partition(README_BEGIN)
    _, sep2, tail = rest.partition(README_END)
    if not (sep and sep2):
        raise SystemExit(f"{path}: the markers {README_BEGIN} ... {README_END} are missing")
    sys.path.insert(0, str(ROOT / "src"))
    from arccm.files import write_atomic

    write_atomic(path, lambda tmp: tmp.write_text(head + "\n".join(lines) + tail))


def _line(r) -> str:
    fig = r.get("gamma") or r.get("condition_bound")
    return (
        f"{r['system']:<22} affine {r['affine']:>2} {r['treatment']:<9} {r['status']:<18} "
        + (f"{r['seconds']:7.1f} s " if r.get("seconds") else " " * 10)
        + (f"{r['peak_gb']:.2f} GB " if r.get("peak_gb") else "")
        + (f"figure {fig:.5g}" if fig else "")
    )


def markdown(rows) -> str:
    base = {r["system"]: r for r in rows if r["treatment"] == "baseline"}
    head = "| system | affine vars | treatment | status | time s | peak GB | gamma | cond bound | constraints | time / baseline |"
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        b = base.get(r["system"])
        ratio = (
            f"{r['seconds'] / b['seconds']:.2f}"
            if b and r is not b and r.get("seconds") and b.get("status") == "ok"
            else ""
        )
        time_s = f"{r['seconds']:.1f}" if r.get("seconds") else "–"
        lines.append(
            f"| {r['system']} | {r['affine']} | {r['treatment']} | {r['status']} | {time_s} | "
            f"{_figures(r)} | {r.get('constraints', '–')} | {ratio} |"
        )
    return "\n".join(lines) + "\n"


def _figures(r) -> str:
    """The cells peak GB | gamma | cond bound of a row."""
    cells = [
        f"{r['peak_gb']:.2f}" if r.get("peak_gb") else "–",
        f"{r['gamma']:.4g}" if r.get("gamma") else "–",
        f"{r['condition_bound']:.4g}" if r.get("condition_bound") else "–",
    ]
    return " | ".join(cells)


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for how, marker in zip((*TREATMENTS, "baseline"), "os^x", strict=True):
        pts = [
            (r["affine"], r["seconds"])
            for r in rows
            if r["treatment"] == how and r.get("status") == "ok" and r["system"].startswith("chain")
        ]
        if pts:
            pts.sort()
            ax.semilogy([a for a, _ in pts], [s for _, s in pts], marker, label=how, alpha=0.8)
    ax.set_xlabel("multi-affine variables of C1-R")
    ax.set_ylabel("synthesis wall time [s]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=150)


if __name__ == "__main__":
    sys.exit(main())
