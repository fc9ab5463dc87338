#!/usr/bin/env bash
# Builds the project with sanitizers and runs the test suite under them
# (docs/SAFETY.md, "Sanitizers").
#
#   tools/sanitize.sh [address,undefined|thread] [--build DIR] [-- CTEST_ARGS...]
#
# Default address,undefined into build-asan (thread: build-tsan), CUDA off.
# Run-time options: ASan aborts on the first error, LeakSanitizer checks at
# exit, UBSan aborts on undefined behaviour (the build has no recovery), TSan
# stops at the first race; third-party reports are suppressed by the named,
# commented entries of tests/sanitizers/*.supp. Exit status: ctest's.
set -euo pipefail

SRC="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
KIND=address,undefined
BUILD=""
if [ $# -gt 0 ] && [[ "$1" != -* ]]; then KIND="$1"; shift; fi
while [ $# -gt 0 ]; do
  case "$1" in
    --build) BUILD="$2"; shift 2 ;;
    --) shift; break ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    *) echo "sanitize.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
case "$KIND" in
  address,undefined|address|undefined) BUILD="${BUILD:-$SRC/build-asan}" ;;
  thread) BUILD="${BUILD:-$SRC/build-tsan}" ;;
  *) echo "sanitize.sh: expected address,undefined, address, undefined or thread, not '$KIND'" >&2; exit 2 ;;
esac

cmake -S "$SRC" -B "$BUILD" -DCMAKE_BUILD_TYPE=Release -DPP_SANITIZE="$KIND" -DPP_CUDA=OFF >/dev/null
cmake --build "$BUILD" -j"$(nproc)"

SUP="$SRC/tests/sanitizers"
export ASAN_OPTIONS="${ASAN_OPTIONS:-abort_on_error=1:detect_leaks=1:strict_string_checks=1:detect_stack_use_after_return=0}"
export LSAN_OPTIONS="${LSAN_OPTIONS:-suppressions=$SUP/lsan.supp:print_suppressions=0}"
export UBSAN_OPTIONS="${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1:suppressions=$SUP/ubsan.supp}"
export TSAN_OPTIONS="${TSAN_OPTIONS:-halt_on_error=1:second_deadlock_stack=1:suppressions=$SUP/tsan.supp}"
cd "$BUILD"
ctest --output-on-failure -j"$(nproc)" "$@"
