#!/usr/bin/env bash
# ViT encoder latency: our CPU backend (pp_bench_encoder, -march=native build)
# next to PyTorch eager on the same machine, same shapes, same batch sizes
# and thread counts, in one run. The PyTorch half needs Debian's
# python3-torch (not installed by tools/install-deps.sh; CI does not run it).
#
#   tools/bench-encoder.sh [ITERS]
set -euo pipefail
cd "$(dirname "$0")/.."
ITERS=${1:-20}
if [ ! -x build-bench/tools/pp_bench_encoder ]; then
  cmake -S . -B build-bench -DCMAKE_BUILD_TYPE=Release -DPP_NATIVE=ON -DPP_BUILD_TESTS=OFF >/dev/null
fi
cmake --build build-bench -j"$(nproc)" --target pp_bench_encoder >/dev/null
echo "== ours (pp_bench_encoder, Eigen GEMM + OpenMP, float32)"
build-bench/tools/pp_bench_encoder --iters "$ITERS"
if /usr/bin/python3 -c "import torch" 2>/dev/null; then
  echo "== PyTorch $(/usr/bin/python3 -c 'import torch; print(torch.__version__)') eager (same shapes, random weights)"
  /usr/bin/python3 tools/torch_vit_baseline.py --iters "$ITERS"
else
  echo "== PyTorch baseline skipped: python3-torch is not installed (apt-get install python3-torch)"
fi
