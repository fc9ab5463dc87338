#!/usr/bin/env bash
# Policy inference latency: our CPU backend (pp_bench_policy, the default build:
# -march=native) next to PyTorch eager running the reference implementation of the
# same network on the same checkpoints and inputs, in one run. The PyTorch
# half needs Debian's python3-torch (and libopenblas0-pthread for a fast
# BLAS); CI does not run this.
#
#   tools/bench-policy.sh [ITERS] [TORCH_ITERS]
set -euo pipefail
cd "$(dirname "$0")/.."
ITERS=${1:-10}
TORCH_ITERS=${2:-3}
if [ ! -x build/tools/pp_bench_policy ]; then
  cmake -S . -B build -DCMAKE_BUILD_TYPE=Release >/dev/null
fi
cmake --build build -j"$(nproc)" --target pp_bench_policy pp_bench_encoder >/dev/null
KEEP=$(mktemp -d /tmp/pp-bench-policy.XXXXXX)
trap 'rm -rf "$KEEP"' EXIT
# OPENBLAS_CORETYPE=Haswell (set on this workplace) forces AVX2 kernels: both sides run without it.
echo "== ours (pp_bench_policy, float32), OPENBLAS_* unset"
env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE build/tools/pp_bench_policy --iters "$ITERS" --keep "$KEEP"
if build/tools/pp_bench_encoder --iters 1 --warmup 0 --models vits --threads 1 --precision bf16 > /dev/null 2>&1; then
  echo "== ours, bf16 (oneDNN products, float32 norms, softmax and sampler), OPENBLAS_* unset"
  env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE build/tools/pp_bench_policy --iters "$ITERS" --precision bf16
else
  echo "== ours, bf16: not on this CPU (no AVX-512 BF16 or AMX)"
fi
if /usr/bin/python3 -c "import torch" 2>/dev/null; then
  # PyTorch allocates every activation afresh; with glibc malloc the large ones
  # are mmap'ed and first-touch page faults (expensive in this VM) cost 2-7x.
  # With jemalloc retaining freed memory (Debian libjemalloc2) PyTorch runs at
  # its best here, so that is the baseline; without it, the default allocator.
  JEMALLOC=/usr/lib/x86_64-linux-gnu/libjemalloc.so.2
  PRELOAD=()
  if [ -e "$JEMALLOC" ]; then
    PRELOAD=(LD_PRELOAD="$JEMALLOC" MALLOC_CONF="retain:true,dirty_decay_ms:-1,muzzy_decay_ms:-1")
    ALLOC="jemalloc, memory retained"
  else
    ALLOC="glibc malloc (apt-get install libjemalloc2 for PyTorch's best case)"
  fi
  echo "== PyTorch $(/usr/bin/python3 -c 'import torch; print(torch.__version__)') eager, reference implementation, same checkpoints, $ALLOC"
  env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE "${PRELOAD[@]}" /usr/bin/python3 tools/torch_policy_baseline.py --dir "$KEEP" --iters "$TORCH_ITERS"
else
  echo "== PyTorch baseline skipped: python3-torch is not installed (apt-get install python3-torch)"
fi
