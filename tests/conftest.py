import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "gessow_lopez.toml"

os.environ.setdefault("MPLBACKEND", "Agg")


def run_cli(*args, cwd=None):
    """Run ``python -m arccm ...`` and return the CompletedProcess (text mode)."""
    return subprocess.run(
        [sys.executable, "-m", "arccm", *map(str, args)], capture_output=True, text=True, cwd=cwd
    )


@pytest.fixture(scope="session")
def packaged_metric():
    from arccm.metric import load_metric
    from arccm.simulate import packaged_metric_path

    return load_metric(packaged_metric_path())
