#!/usr/bin/env bash
# Side-by-side throughput on one scene file: the official implementation (1 and 2 threads) and
# the engine's devices, alternating for ROUNDS rounds so that the machine's load affects all of
# them alike. Every line is one JSON report; compare within a round.
#
#   OFFICIAL_DIR=~/SmartRefine PYTHON=~/venv/bin/python scripts/side-by-side.sh
#   (the Python environment needs torch, safetensors and torch_geometric, e.g. via PYTHONPATH)
#   CASE=argo1 DEVICES="cpu gpu reference" ROUNDS=3 scripts/side-by-side.sh
set -euo pipefail
cd "$(dirname "$0")/.."
CASE=${CASE:-bench32}
ROUNDS=${ROUNDS:-2}
REPEAT=${REPEAT:-10}
DEVICES=${DEVICES:-"cpu gpu"}
PYTHON=${PYTHON:-python3}
BIN=${SMARTREFINE_BIN:-target/release/smartrefine}
[ -n "${SMARTREFINE_BIN:-}" ] || cargo build --release --quiet
W=tests/fixtures/$CASE.weights.safetensors
S=tests/fixtures/$CASE.scenes.safetensors
E=tests/fixtures/$CASE.expected.safetensors

for round in $(seq "$ROUNDS"); do
    if [ -n "${OFFICIAL_DIR:-}" ]; then
        for threads in 2 1; do
            # Spinning OpenMP workers: the official code's best on an otherwise idle machine.
            OMP_WAIT_POLICY=ACTIVE "$PYTHON" scripts/official_bench.py "$W" "$S" "$threads" "$REPEAT" "$E" 2>/dev/null
        done
    fi
    for d in $DEVICES; do
        "$BIN" bench --weights "$W" --scenes "$S" --fixed --device "$d" --repeat "$REPEAT" --json 2>/dev/null \
            || echo "{\"device\":\"$d\",\"error\":\"unavailable\"}"
    done
done
