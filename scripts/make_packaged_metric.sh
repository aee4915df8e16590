#!/usr/bin/env bash
# Regenerate the metric shipped in the package (the default of `arccm simulate`):
# the paper's example, rigorous mode (C1-R) with theta continuous, checked with 10^5 samples
# and the corners of X x Theta x Theta. About 6 minutes and 3.3 GB on a 2-core machine.
set -euo pipefail
cd "$(dirname "$0")/.."
arccm synthesize examples/gessow_lopez.toml -o src/arccm/data/gessow_lopez_metric.json
arccm verify src/arccm/data/gessow_lopez_metric.json
