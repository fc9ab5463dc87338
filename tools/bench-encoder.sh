#!/usr/bin/env bash
# ViT encoder latency of the paper's five encoders (DINOv2 ViT-S/14, WebSSL
# ViT-L/14, DINOv3 ViT-S/16+, SigLIP 2 B/16, V-JEPA 2 ViT-L/16, at 224): our
# CPU backend (pp_bench_encoder, the default build; float32, and bf16 where
# the CPU has it) next to PyTorch eager (float32 and bf16 autocast) on
# the same machine, same shapes, same batch sizes and thread counts, in one
# run. The PyTorch half needs Debian's
# python3-torch and, for its BLAS, libopenblas0-pthread (the reference BLAS
# that python3-torch pulls in without recommends is ~40x slower); neither is
# installed by tools/install-deps.sh and CI does not run this.
#
#   tools/bench-encoder.sh [ITERS] [MODELS]     MODELS: vits,vitl,dinov3,siglip,vjepa2 (default all)
set -euo pipefail
cd "$(dirname "$0")/.."
ITERS=${1:-20}
MODELS=${2:-vits,vitl,dinov3,siglip,vjepa2}
if [ ! -x build/tools/pp_bench_encoder ]; then
  cmake -S . -B build -DCMAKE_BUILD_TYPE=Release >/dev/null
fi
cmake --build build -j"$(nproc)" --target pp_bench_encoder >/dev/null
# This workplace sets OPENBLAS_CORETYPE=Haswell / OPENBLAS_L2_SIZE for old
# OpenBLAS builds; they force AVX2 kernels. Both sides run without them (the
# parity tests pass either way with Debian 12's OpenBLAS 0.3.21); ours is also
# shown with them, as the tests and CI run.
echo "== ours (pp_bench_encoder: single-threaded OpenBLAS sgemm inside our OpenMP regions, float32), OPENBLAS_* unset"
env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE build/tools/pp_bench_encoder --iters "$ITERS" --models "$MODELS"
if build/tools/pp_bench_encoder --iters 1 --warmup 0 --models vits --threads 1 --precision bf16 > /dev/null 2>&1; then
  echo "== ours, bf16 (oneDNN products, float32 norms and softmax), OPENBLAS_* unset"
  env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE build/tools/pp_bench_encoder --iters "$ITERS" --models "$MODELS" --precision bf16
else
  echo "== ours, bf16: not on this CPU (no AVX-512 BF16 or AMX)"
fi
echo "== ours with the environment as set here (OPENBLAS_CORETYPE=${OPENBLAS_CORETYPE:-unset})"
build/tools/pp_bench_encoder --iters "$ITERS" --models vits
if /usr/bin/python3 -c "import torch" 2>/dev/null; then
  # PyTorch allocates every activation afresh; with glibc malloc the large
  # ones are mmap'ed and first-touch page faults (expensive in this VM) cost
  # 2-7x. With jemalloc retaining freed memory PyTorch runs at its best here.
  JEMALLOC=/usr/lib/x86_64-linux-gnu/libjemalloc.so.2
  PRELOAD=()
  ALLOC="glibc malloc (apt-get install libjemalloc2 for PyTorch's best case)"
  if [ -e "$JEMALLOC" ]; then
    PRELOAD=(LD_PRELOAD="$JEMALLOC" MALLOC_CONF="retain:true,dirty_decay_ms:-1,muzzy_decay_ms:-1")
    ALLOC="jemalloc, memory retained"
  fi
  echo "== PyTorch $(/usr/bin/python3 -c 'import torch; print(torch.__version__)') eager (same shapes, random weights), $ALLOC"
  # OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE may be set on this workplace to work around old
  # OpenBLAS builds; they select slow kernels, so the baseline runs without them.
  env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE "${PRELOAD[@]}" /usr/bin/python3 tools/torch_vit_baseline.py \
    --iters "$ITERS" --models "$MODELS"
else
  echo "== PyTorch baseline skipped: python3-torch is not installed (apt-get install python3-torch)"
fi
