#!/usr/bin/env bash
# Prepared device check: on a machine with CUDA, run the device-parametrised tests on cuda
# (both beliefs: tests/test_belief.py and tests/test_gaussian.py have test_device[cuda]) and the
# planner benchmark on cuda with both beliefs (particles: today's code, fused, compiled;
# Gaussian) side by side, plus a breakdown of one large step (the joint objective kernel, the
# particle cores, the Gaussian's prediction / adjoint / advance, the DP; wall clock). On a CPU-only machine it says so and exits 0
# without running anything (nothing to check there); any real failure exits non-zero.
#
# Usage (from the repository root):   bash benchmarks/gpu_check.sh
#   PY=python3 OUT_DIR=docs TEST_TIMEOUT=300 BENCH_TIMEOUT=240 bash benchmarks/gpu_check.sh
# Writes docs/results_planner_cuda.md.table and .breakdown_256_8_64 and, when $OUT is set (the
# device runner's output folder), copies it and the logs there.
set -uo pipefail
cd "$(dirname "$0")/.."

# The first interpreter with a CUDA-enabled torch wins (a carried .venv holds the CPU build).
if [ -z "${PY:-}" ]; then
  for cand in .venv/bin/python python3 python; do
    command -v "$cand" >/dev/null 2>&1 || continue
    PY=${PY:-$cand}  # the first that exists, if none has CUDA
    if "$cand" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" 2>/dev/null; then
      PY=$cand; break
    fi
  done
fi
PY=${PY:-python3}
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"  # the tests import torchcomm and sims from here
OUT_DIR=${OUT_DIR:-docs}
TEST_TIMEOUT=${TEST_TIMEOUT:-300}
BENCH_TIMEOUT=${BENCH_TIMEOUT:-300}
LOGS=${OUT:-/tmp}/gpu_check_logs
mkdir -p "$LOGS" "$OUT_DIR"

if ! "$PY" -c "import torch" 2>/dev/null; then
  echo "gpu_check: cannot import torch with $PY (set PY=... or run 'make setup' first)" >&2
  exit 2
fi
if ! "$PY" - <<'EOF'
import sys, torch
ok = torch.cuda.is_available()
print(f"gpu_check: torch {torch.__version__}, CUDA build {torch.version.cuda or 'none'}, "
      f"available={ok}, devices={torch.cuda.device_count()}"
      + (f", {torch.cuda.get_device_name(0)}" if ok else ""))
sys.exit(0 if ok else 1)
EOF
then
  echo "gpu_check: no CUDA device here (or a CPU-only torch build): skipping the cuda tests and benchmark."
  echo "gpu_check: run this script on a machine with a GPU and a CUDA build of torch."
  exit 0
fi
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
missing=$("$PY" -c "
import importlib.util as u
print(' '.join(m for m in ('pytest', 'numpy', 'networkx', 'tqdm', 'matplotlib', 'tensorboard') if u.find_spec(m) is None))")
if [ -n "$missing" ]; then
  echo "gpu_check: $PY lacks: $missing (pip install them, or -e '.[dev]'); tests that need them will fail" >&2
fi

status=0
echo "== tests on cuda: pytest -k 'cuda or gpu or device' =="
# the device fixture gives ids test_x[cuda]; -k also picks tests named *device* or *gpu*
timeout "$TEST_TIMEOUT" "$PY" -m pytest -q -p no:cacheprovider tests -k "cuda or gpu or device" \
  2>&1 | tee "$LOGS/tests_cuda.log" | tail -30
rc=${PIPESTATUS[0]}
[ "$rc" -eq 0 ] || { echo "gpu_check: cuda tests failed (rc=$rc)"; status=1; }

echo "== benchmark on cuda: bench_planner.py =="
# both beliefs side by side with today's code (columns today / fused / fused+compile / gaussian);
# the compiled column only at T = 8 (Triton compile per shape), no CPU loop reference
timeout "$BENCH_TIMEOUT" "$PY" benchmarks/bench_planner.py --device cuda --clock wall --robots 8,64,256 --horizons 4,8 \
  --particles 10,64 --compile-horizons 8 --today-max-robots 256 --loop-max-robots 0 \
  --out "$OUT_DIR/results_planner_cuda.md" 2>&1 | tee "$LOGS/bench_cuda.log" | tail -30
rc=${PIPESTATUS[0]}
[ "$rc" -eq 0 ] || { echo "gpu_check: cuda benchmark failed (rc=$rc)"; status=1; }

echo "== where the time goes on cuda: R=256 T=8 P=64 =="
timeout "$BENCH_TIMEOUT" "$PY" benchmarks/bench_planner.py --device cuda --clock wall --breakdown 256,8,64 \
  --out "$OUT_DIR/results_planner_cuda.md" 2>&1 | tee "$LOGS/bench_cuda_breakdown.log" | tail -15
rc=${PIPESTATUS[0]}
[ "$rc" -eq 0 ] || { echo "gpu_check: cuda breakdown failed (rc=$rc)"; status=1; }

if [ -n "${OUT:-}" ]; then
  for f in "$OUT_DIR"/results_planner_cuda.md.table "$OUT_DIR"/results_planner_cuda.md.breakdown_*; do
    [ -f "$f" ] && cp "$f" "$OUT/"
  done
fi
echo "gpu_check: done, status $status"
exit $status
