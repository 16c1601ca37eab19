#!/usr/bin/env bash
# Model-FLOP rate per CPU second of the fused path on one thread against the one-thread sgemm peak
# per CPU second (numpy, 2048^3, best of 5), for machines too loaded for wall-clock ratios
# (docs/performance.md, "Packed tiles on the AVX2 machine"). Per binary and case: the CPU seconds of
# `bench --repeat 8` minus `--repeat 2`, over 6 batches.
#
#   PYTHON=venv/bin/python AV2=av2-64.safetensors scripts/cpu_time_ratio.sh ROUNDS BIN...
#   (AV2: `smartrefine synth --config av2 --scenes 64 --seed 7 --out av2-64.safetensors`)
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
R=$1
shift
T=$(mktemp)
trap 'rm -f "$T"' EXIT
cpu() {
    /usr/bin/time -o "$T" -f "%U %S" env RAYON_NUM_THREADS=1 "$@" >/dev/null 2>&1
    awk '{print $1 + $2}' "$T"
}
for round in $(seq "$R"); do
    P=$(OPENBLAS_NUM_THREADS=1 "$PYTHON" -c '
import time, numpy as np
a, b = (np.random.default_rng(s).random((2048, 2048), dtype=np.float32) for s in (1, 2))
a @ b; best = 1e9
for _ in range(5):
    t = time.process_time(); a @ b; best = min(best, time.process_time() - t)
print(2 * 2048**3 / best / 1e9)')
    for case in bench32 av2; do
        if [ "$case" = av2 ]; then
            W=weights/av2-lanes.safetensors S=${AV2:?AV2 names the av2 scene file} MF=147.6 N=64
        else
            W=tests/fixtures/bench32.weights.safetensors S=tests/fixtures/bench32.scenes.safetensors
            MF=276.5 N=32
        fi
        for bin in "$@"; do
            a=$(cpu "$bin" bench --weights "$W" --scenes "$S" --fixed --device cpu --repeat 2)
            b=$(cpu "$bin" bench --weights "$W" --scenes "$S" --fixed --device cpu --repeat 8)
            python3 -c "
import sys; a, b, mf, n, p = map(float, sys.argv[1:6]); per = (b - a) / 6; g = mf * n / 1000 / per
print('round %s %-8s %-30s cpu ms/batch %7.1f  GFLOP/cpu-s %5.1f  peak %5.1f  ratio %.2f'
      % (sys.argv[6], sys.argv[7], sys.argv[8], per * 1000, g, p, g / p))" \
                "$a" "$b" "$MF" "$N" "$P" "$round" "$case" "$bin"
        done
    done
done
