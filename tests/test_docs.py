"""The documentation is checked against the code: the README's Python block runs, the API
reference builds without a warning, the file-format table matches what arccm writes and reads,
and the tutorial notebooks execute on a fresh kernel."""

import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_readme_python_block_runs(tmp_path, monkeypatch):
    """The quick start's Python block, as printed, synthesises, verifies and simulates."""
    import matplotlib

    matplotlib.use("Agg")
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert len(blocks) == 1
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)  # noqa: S102 - our own README
    assert namespace["report"].ok and namespace["sim"].ok
    # the block shows adaptation: θ̂ moves towards θ* while the frozen model stays put
    a, f = namespace["adaptive"].theta_hat, namespace["frozen"].theta_hat
    assert abs(a[-1, 0] - 0.7) < 0.5 * abs(a[0, 0] - 0.7) and np.all(f == f[0])
    assert namespace["system"].to_toml().startswith('name = "quickstart"')


@pytest.mark.parametrize(
    "doc", sorted(p.name for p in (ROOT / "docs").glob("*.md") if "```python" in p.read_text())
)
def test_every_python_block_of_the_docs_runs(doc, tmp_path, monkeypatch):
    """Each ```python block of docs/*.md, as printed, in a fresh folder that sees the
    examples (the blocks name them by their relative paths)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (tmp_path / "examples").symlink_to(ROOT / "examples")
    monkeypatch.chdir(tmp_path)
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / doc).read_text(), re.S)
    checked = 0
    for k, block in enumerate(blocks):
        namespace = {}
        exec(compile(block, f"{doc}, block {k + 1}", "exec"), namespace)  # noqa: S102 - ours
        for value in namespace.values():  # whatever the block checked, it says ok
            if hasattr(value, "ok") and isinstance(value.ok, bool):
                assert value.ok, (doc, k)
                checked += 1
    plt.close("all")
    assert checked or doc != "python.md"  # python.md verifies and simulates: it must say so


def test_the_readme_cost_table_is_the_benchmark_writer_s_output(tmp_path):
    """The README's synthesis table has one row per example the benchmark runs, and the
    writer replaces exactly the text between its markers (a missing marker is refused)."""
    spec = importlib.util.spec_from_file_location("bs", ROOT / "benchmarks" / "bench_scaling.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    text = (ROOT / "README.md").read_text()
    table = text.split(bench.README_BEGIN)[1].split(bench.README_END)[0]
    names = [line.split("|")[1].strip() for line in table.strip().splitlines()[2:]]
    assert names == [Path(p).stem for p in bench.EXAMPLES]
    readme = tmp_path / "README.md"
    readme.write_text(f"before\n{bench.README_BEGIN}\nold\n{bench.README_END}\nafter\n")
    row = {"system": "toy", "treatment": "auto", "status": "ok", "seconds": 2.0, "peak_gb": 0.1}
    base = {**row, "treatment": "baseline", "seconds": 8.0}
    bench.write_readme([{**row, "gamma": 1.5}, base], readme)
    out = readme.read_text()
    assert out.startswith("before\n") and out.endswith("after\n") and "old" not in out
    assert "| toy | 2.0 | 0.10 | 1.5 | – | 0.25 |" in out
    readme.write_text("no markers\n")
    with pytest.raises(SystemExit, match="markers"):
        bench.write_readme([row], readme)
    assert readme.read_text() == "no markers\n"


def test_the_api_reference_builds_without_warnings(tmp_path):
    problems = _script("api_docs").build(tmp_path)
    assert problems == []
    page = (tmp_path / "arccm.html").read_text()
    for name in ("synthesize", "simulate", "System", "ContractionMetric", "verify"):
        assert name in page
    assert (tmp_path / "arccm" / "online" / "estimators.html").exists()


def test_the_file_format_table_matches_the_files_and_the_reader():
    from arccm.metric.file_format import REQUIRED
    from arccm.simulation.simulate import packaged_metric_path

    text = (ROOT / "docs" / "file-format.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| [^|]+ \| (yes|no) \|", text, re.M))
    assert {k for k, req in rows.items() if req == "yes"} == set(REQUIRED)
    files = [packaged_metric_path(), *sorted((ROOT / "examples").glob("*.metric.json"))]
    for path in files:
        keys = set(json.loads(Path(path).read_text()))
        assert keys <= set(rows), f"{path.name}: undocumented keys {sorted(keys - set(rows))}"


@pytest.mark.parametrize("name", ["quickstart", "pvtol"])
def test_the_notebooks_are_stored_without_outputs(name):
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(ROOT / "examples" / f"{name}.ipynb", as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "strip outputs"


def test_the_docs_site_builds_with_the_gallery_executed(tmp_path):
    """scripts/build_docs.py: every page of docs/, the notebooks run on a fresh kernel (a cell
    that raises is a warning, and any warning fails), their figures in the pages, the API."""
    pytest.importorskip("myst_nb")
    build = _script("build_docs")
    assert set(build.NOTEBOOKS) == {p.stem for p in (ROOT / "examples").glob("*.ipynb")}
    problems = build.build(tmp_path)
    assert problems == []
    pages = {p.stem for p in tmp_path.glob("*.html")}
    assert {p.stem for p in (ROOT / "docs").glob("*.md")} <= pages
    for name in build.NOTEBOOKS:
        page = (tmp_path / "gallery" / f"{name}.html").read_text()
        assert "<img" in page and "Traceback" not in page, name  # executed, figures shown
    assert (tmp_path / "api" / "arccm.html").exists()
