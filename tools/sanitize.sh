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
# dlclose does nothing in the tested processes (tests/sanitizers/no_dlclose.c,
# built by the tree as libpp_no_dlclose.so)
export LD_PRELOAD="$BUILD/libpp_no_dlclose.so${LD_PRELOAD:+:$LD_PRELOAD}"
# new_delete_type_mismatch=0: Fast DDS 2.9 deletes its RTPSReader through a
# base of another size (inside libfastrtps, RTPSReader::~RTPSReader, seen
# when the interop listener exits); ASan cannot suppress that by name. Our
# own code is covered by -Wnon-virtual-dtor / -Wdelete-non-virtual-dtor.
# verify_asan_link_order=0: the no-dlclose library is preloaded before the
# ASan runtime (the binaries link it; Python, which starts some of them, does not).
export ASAN_OPTIONS="${ASAN_OPTIONS:-abort_on_error=1:detect_leaks=1:strict_string_checks=1:detect_stack_use_after_return=0:new_delete_type_mismatch=0:verify_asan_link_order=0}"
export LSAN_OPTIONS="${LSAN_OPTIONS:-suppressions=$SUP/lsan.supp:print_suppressions=0}"
export UBSAN_OPTIONS="${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1:suppressions=$SUP/ubsan.supp}"
export TSAN_OPTIONS="${TSAN_OPTIONS:-halt_on_error=1:second_deadlock_stack=1:suppressions=$SUP/tsan.supp}"
cd "$BUILD"
ctest --output-on-failure -j"$(nproc)" "$@"
