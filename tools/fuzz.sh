#!/usr/bin/env bash
# Fuzzes the readers of untrusted input with clang's libFuzzer under
# AddressSanitizer and UndefinedBehaviorSanitizer (tests/fuzz/README.md).
#
#   tools/fuzz.sh [--seconds N | --runs N [--seed S]] [--out DIR] [--build DIR] [TARGET...]
#
# TARGET: safetensors json_configs textproto messages (default: all). Builds
# DIR (default build-fuzz) with CC=clang CXX=clang++ -DPP_FUZZ=ON
# -DPP_SANITIZE=address,undefined, then runs each target N seconds (default
# 60) on a copy of its committed corpus (tests/fuzz/corpus/TARGET): the
# committed corpus is never changed. --runs N --seed S instead: N inputs per
# target with libFuzzer's seed S, the same inputs every time (what .ci/run does). Writes OUT (default /tmp/pp-fuzz):
# corpus/TARGET (the grown corpus), TARGET.log, crash-* artifacts and
# summary.md (runs, execs/s, coverage, corpus size, crashes). Exit 1 when a
# target crashed, hung or leaked; the artifact names the input, and adding it
# to tests/fuzz/corpus/TARGET (as regress_*) makes ctest replay it.
set -euo pipefail

SRC="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SECONDS_PER_TARGET=60
RUNS=""
SEED=""
OUT=/tmp/pp-fuzz
BUILD="$SRC/build-fuzz"
TARGETS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seconds) SECONDS_PER_TARGET="$2"; shift 2 ;;
    --runs) RUNS="$2"; shift 2 ;;
    --seed) SEED="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --build) BUILD="$2"; shift 2 ;;
    -h|--help) sed -n '2,19p' "$0"; exit 0 ;;
    -*) echo "fuzz.sh: unknown option $1" >&2; exit 2 ;;
    *) TARGETS+=("$1"); shift ;;
  esac
done
ALL=(safetensors json_configs textproto messages)
[ ${#TARGETS[@]} -eq 0 ] && TARGETS=("${ALL[@]}")
for t in "${TARGETS[@]}"; do
  case " ${ALL[*]} " in *" $t "*) ;; *) echo "fuzz.sh: unknown target '$t' (expected one of: ${ALL[*]})" >&2; exit 2 ;; esac
done
command -v clang++ >/dev/null || { echo "fuzz.sh: clang++ not found (Debian: apt-get install clang)" >&2; exit 2; }

if [ ! -f "$BUILD/CMakeCache.txt" ]; then
  CC=clang CXX=clang++ cmake -S "$SRC" -B "$BUILD" -DCMAKE_BUILD_TYPE=Release -DPP_FUZZ=ON \
    -DPP_SANITIZE=address,undefined -DPP_BUILD_TESTS=OFF -DPP_CUDA=OFF -DPP_FASTDDS_INTEROP=OFF >/dev/null
fi
cmake --build "$BUILD" -j"$(nproc)" --target pp_fuzz_all

mkdir -p "$OUT"
export ASAN_OPTIONS="${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1:symbolize=1}"
export UBSAN_OPTIONS="${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1:suppressions=$SRC/tests/sanitizers/ubsan.supp}"
export LSAN_OPTIONS="${LSAN_OPTIONS:-suppressions=$SRC/tests/sanitizers/lsan.supp}"
failed=0
{
  echo "| target | seconds | runs | execs/s | coverage (edges) | features | corpus (files / bytes) | crashes |"
  echo "| --- | --- | --- | --- | --- | --- | --- | --- |"
} > "$OUT/summary.md"
for t in "${TARGETS[@]}"; do
  # --runs: the committed corpus alone, so the same inputs run every time
  [ -n "$RUNS" ] && rm -rf "$OUT/corpus/$t"
  mkdir -p "$OUT/corpus/$t"
  cp -n "$SRC/tests/fuzz/corpus/$t"/* "$OUT/corpus/$t"/ 2>/dev/null || true
  find "$OUT" -maxdepth 1 -name "$t-*" -type f -delete
  if [ -n "$RUNS" ]; then
    budget=(-runs="$RUNS" ${SEED:+-seed="$SEED"})
    echo "fuzz.sh: $t for $RUNS inputs${SEED:+ (seed $SEED)}"
  else
    budget=(-max_total_time="$SECONDS_PER_TARGET" ${SEED:+-seed="$SEED"})
    echo "fuzz.sh: $t for ${SECONDS_PER_TARGET} s"
  fi
  rc=0
  start=$(date +%s)
  "$BUILD/fuzz/pp_fuzz_$t" "${budget[@]}" -timeout=20 -rss_limit_mb=4096 -max_len=1048576 \
    -print_final_stats=1 -artifact_prefix="$OUT/$t-" "$OUT/corpus/$t" > "$OUT/$t.log" 2>&1 || rc=$?
  done_line="$(grep -E '^#[0-9]+[[:space:]].*cov: ' "$OUT/$t.log" | tail -1 || true)"
  runs="$(grep -E '^stat::number_of_executed_units' "$OUT/$t.log" | tail -1 | awk '{print $2}' || true)"
  eps="$(grep -E '^stat::average_exec_per_sec' "$OUT/$t.log" | tail -1 | awk '{print $2}' || true)"
  cov="$(sed -nE 's/.* cov: ([0-9]+).*/\1/p' <<<"$done_line")"
  ft="$(sed -nE 's/.* ft: ([0-9]+).*/\1/p' <<<"$done_line")"
  corp="$(sed -nE 's/.* corp: ([0-9]+\/[0-9]+[a-zA-Z]*).*/\1/p' <<<"$done_line")"
  took=$(( $(date +%s) - start ))
  crashes="$(find "$OUT" -maxdepth 1 -name "$t-*" -type f | wc -l)"
  if [ "$rc" -ne 0 ] || [ "$crashes" -ne 0 ]; then
    failed=1
    echo "fuzz.sh: $t FAILED (exit $rc); see $OUT/$t.log" >&2
    grep -E "ERROR|SUMMARY|runtime error|Test unit written" "$OUT/$t.log" | head -5 >&2 || true
  fi
  echo "| $t | $took | ${runs:-?} | ${eps:-?} | ${cov:-?} | ${ft:-?} | ${corp:-?} | $crashes |" >> "$OUT/summary.md"
done
cat "$OUT/summary.md"
exit $failed
