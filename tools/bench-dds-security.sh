#!/usr/bin/env bash
# The cost of the `secure` profile (docs/SECURITY.md) on PatchFeatures:
# pp_dds_bench latency (ping-pong between two processes, one-way = rtt / 2)
# with the plain loopback profile and with DDS Security (authentication,
# access control, AES-GCM encryption of every sample), side by side, for
# each size; identities made in a temporary folder.
#
#   tools/bench-dds-security.sh [--duration-s N] [SIZE...]   (default 10 s; 393216 786432 2097152)
set -euo pipefail
SRC="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BUILD="${BUILD:-$SRC/build}"
DUR=10
if [ "${1:-}" = "--duration-s" ]; then DUR="$2"; shift 2; fi
SIZES=("$@")
[ ${#SIZES[@]} -eq 0 ] && SIZES=(393216 786432 2097152)
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
"$SRC/tools/security/pp_pki.sh" --out "$TMP/pki" --identity bench:bench --domains 0-230 >/dev/null
BASE="$SRC/deploy/dds/loopback.xml"
DOMAIN="${DOMAIN:-93}"
echo "| size (bytes) | profile | one-way p50 us | p90 us | p99 us | round trips |"
echo "| --- | --- | --- | --- | --- | --- |"
for size in "${SIZES[@]}"; do
  for profile in plain secure; do
    cfg="$BASE"
    [ "$profile" = secure ] && cfg="$BASE,$TMP/pki/bench/security.xml"
    # the last full line of the run (one line per second)
    line="$("$BUILD/tools/pp_dds_bench" latency --size "$size" --duration-s "$DUR" --domain "$DOMAIN" --cyclone "$cfg" 2>/dev/null |
            grep '^latency' | tail -n 2 | head -n 1 || true)"
    if [ -z "$line" ]; then echo "bench-dds-security.sh: no latency line from pp_dds_bench ($profile, $size B)" >&2; exit 1; fi
    read -r p50 p90 p99 cnt < <(sed -E 's/.*50% ([0-9.]+)us 90% ([0-9.]+)us 99% ([0-9.]+)us .*cnt ([0-9]+).*/\1 \2 \3 \4/' <<<"$line")
    echo "| $size | $profile | $p50 | $p90 | $p99 | $cnt per s |"
  done
done
