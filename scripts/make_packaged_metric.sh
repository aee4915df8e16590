#!/usr/bin/env bash
# Regenerate the metric shipped in the package (the default of `arccm simulate`):
# the paper's example on its 21 x 21 grid, checked with 10^5 samples.
set -euo pipefail
cd "$(dirname "$0")/.."
arccm synthesize examples/gessow_lopez.toml -o src/arccm/data/gessow_lopez_metric.json
arccm verify src/arccm/data/gessow_lopez_metric.json
