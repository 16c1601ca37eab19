#!/usr/bin/env bash
# Side-by-side throughput on one scene file: the machine's sgemm peak, the official implementation
# (1 and 2 threads) and the engine's devices, alternating for ROUNDS rounds so that the machine's
# load affects all of them alike. Every line is one JSON report; the engine's carry
# `vs_sgemm_peak`, their model-FLOP rate over the best peak of the round (2048^3 single-precision
# product, THREADS threads, numpy or torch from PYTHON). With `gpu` among DEVICES, a first `refine
# --device gpu` of 8 scenes with new weights and an empty shader cache is timed last. A summary
# table ends the run, each line with its ratio to the official code's 2 threads in the same round.
#
#   OFFICIAL_DIR=~/SmartRefine PYTHON=~/venv/bin/python scripts/side-by-side.sh
#   (the Python environment needs torch, safetensors and torch_geometric, e.g. via PYTHONPATH)
#   CASE=argo1 DEVICES="cpu gpu reference" ROUNDS=3 scripts/side-by-side.sh
#   WEIGHTS=weights/av2-lanes.safetensors SCENES=/tmp/av2-64.safetensors DEVICES=cpu scripts/side-by-side.sh
#   BASELINE_BIN=/tmp/old/smartrefine DEVICES=cpu scripts/side-by-side.sh   # vs a previous build
set -euo pipefail
cd "$(dirname "$0")/.."
CASE=${CASE:-bench32}
ROUNDS=${ROUNDS:-2}
REPEAT=${REPEAT:-10}
THREADS=${THREADS:-2}
DEVICES=${DEVICES:-"cpu gpu"}
PYTHON=${PYTHON:-python3}
BIN=${SMARTREFINE_BIN:-target/release/smartrefine}
[ -n "${SMARTREFINE_BIN:-}" ] || cargo build --release --quiet
W=${WEIGHTS:-tests/fixtures/$CASE.weights.safetensors}
S=${SCENES:-tests/fixtures/$CASE.scenes.safetensors}
# The official outputs to check the official run against, where the case has them.
E=tests/fixtures/$CASE.expected.safetensors
[ -z "${SCENES:-}" ] && [ -f "$E" ] || E=""
LOG=$(mktemp)
trap 'rm -f "$LOG"' EXIT

peak() {
    OPENBLAS_NUM_THREADS=$THREADS OMP_NUM_THREADS=$THREADS MKL_NUM_THREADS=$THREADS \
        "$PYTHON" scripts/sgemm_peak.py \
        || echo '{"sgemm_gflops":null,"error":"no numpy or torch: no peak, no ratios"}'
}

# engine LABEL BINARY DEVICE: one bench report, with the round, a label and the ratio to the peak.
engine() {
    RAYON_NUM_THREADS=$THREADS "$2" bench --weights "$W" --scenes "$S" --fixed --device "$3" \
        --repeat "$REPEAT" --json 2>/dev/null \
        | python3 -c '
import json, sys
r = json.loads(sys.stdin.read()); peak = float(sys.argv[3]) if sys.argv[3] else None
r.update(round=int(sys.argv[1]), label=sys.argv[2], sgemm_gflops=peak,
         vs_sgemm_peak=r["gflops_per_sec"] / peak if peak else None)
print(json.dumps(r))' "$round" "$1" "$PEAK" \
        || echo "{\"round\":$round,\"label\":\"$1\",\"error\":\"unavailable\"}"
}

for round in $(seq "$ROUNDS"); do
    PEAKS=$(peak; peak)
    echo "$PEAKS"
    PEAK=$(echo "$PEAKS" | python3 -c '
import json, sys
print(max(json.loads(l).get("sgemm_gflops") or 0 for l in sys.stdin) or "")')
    if [ -n "${OFFICIAL_DIR:-}" ]; then
        for threads in 2 1; do
            # Spinning OpenMP workers: the official code's best on an otherwise idle machine.
            OMP_WAIT_POLICY=ACTIVE "$PYTHON" scripts/official_bench.py "$W" "$S" "$threads" "$REPEAT" $E 2>/dev/null \
                | python3 -c 'import json, sys; r = json.loads(sys.stdin.read()); r["round"] = int(sys.argv[1]); print(json.dumps(r))' "$round"
        done
    fi
    for d in $DEVICES; do
        engine "$d" "$BIN" "$d"
        [ -z "${BASELINE_BIN:-}" ] || [ "$d" != cpu ] || engine "cpu-baseline" "$BASELINE_BIN" cpu
    done
done | tee -a "$LOG"

# A first `refine --device gpu` with weights never seen before: fresh weights of the batch's
# preset, 8 scenes, an empty Mesa shader cache, wall-clock seconds of the whole process.
if [[ " $DEVICES " == *" gpu "* ]]; then
    FIRST=$(mktemp -d)
    # The preset of the weights' horizon: T = 60 is av2's, T = 30 argo1's.
    preset=argo1
    "$BIN" info --weights "$W" > "$FIRST/info"
    grep -q "^future steps T *60" "$FIRST/info" && preset=av2
    "$BIN" init-weights --config "$preset" --seed 777001 --out "$FIRST/w.safetensors" >/dev/null
    "$BIN" synth --config "$preset" --scenes 8 --seed 4242 --out "$FIRST/s.safetensors" >/dev/null
    start=$(date +%s.%N)
    MESA_SHADER_CACHE_DIR="$FIRST/cache" "$BIN" refine --weights "$FIRST/w.safetensors" \
        --scenes "$FIRST/s.safetensors" --device gpu --fixed --verbose --out "$FIRST/o.safetensors" 2>&1 \
        | sed -n 's/^device: //p' > "$FIRST/device"
    echo "{\"label\":\"gpu-first-run\",\"preset\":\"$preset\",\"scenes\":8,\"seconds\":$(python3 -c 'import sys, time; print(round(time.time() - float(sys.argv[1]), 2))' "$start"),\"device\":\"$(cat "$FIRST/device")\"}" | tee -a "$LOG"
    rm -rf "$FIRST"
fi

echo "# summary: label, round, scenes/s, model GFLOP/s, sgemm peak GFLOP/s, ratio to the peak, ratio to the official code (2 threads, same round)"
python3 - "$LOG" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.startswith("{")]
official = {r["round"]: r["scenes_per_sec"] for r in rows
            if r.get("implementation") == "official" and r.get("threads") == 2 and "round" in r}
for r in rows:
    if r.get("label") == "gpu-first-run":
        print("first refine --device gpu of 8 scenes, new %s weights, empty shader cache: %.1f s (%s)"
              % (r["preset"], r["seconds"], r["device"]))
        continue
    if r.get("implementation") == "official":
        label, gflops, peak, ratio = "official-%dt" % r["threads"], None, None, None
    elif "gflops_per_sec" in r:
        label, gflops, peak, ratio = r["label"], r["gflops_per_sec"], r["sgemm_gflops"], r["vs_sgemm_peak"]
    else:
        continue
    base = official.get(r.get("round"))
    print("%-14s %s %8.1f %7s %7s %5s %6s" % (
        label, r.get("round", "-"), r["scenes_per_sec"],
        "%.1f" % gflops if gflops else "-", "%.1f" % peak if peak else "-",
        "%.2f" % ratio if ratio else "-", "%.2fx" % (r["scenes_per_sec"] / base) if base else "-"))
PY
