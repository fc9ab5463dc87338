#!/usr/bin/env bash
# PatchFeatures over our DDS layer next to Cyclone's ddsperf, same sizes, same
# Cyclone config, same QoS (reliable keep-last-1), same machine, alternating
# runs. Prints one-way latency p50/p99 (half the round trip, as ddsperf
# reports it) and keep-last-1 throughput, with the ratio ours/ddsperf.
#
#   tools/bench-dds.sh [SECONDS_PER_RUN] [ROUNDS]
#
# Each per-second window after the first is one observation; the table holds
# the median over all windows of all rounds of each window's p50 and p99.
# Builds the benchmark in build/ (the default build, -march=native) when needed.
set -euo pipefail
cd "$(dirname "$0")/.."
DUR=${1:-5}
ROUNDS=${2:-3}
SIZES=(393216 786432 2097152)
DOMAIN=${PP_BENCH_DOMAIN:-211}
export CYCLONEDDS_URI="file://$PWD/deploy/dds/loopback.xml"
BENCH="${PP_DDS_BENCH:-build/tools/pp_dds_bench}"  # PP_DDS_BENCH: the binary of another build
if [ ! -x "$BENCH" ]; then
  cmake -S . -B build -DCMAKE_BUILD_TYPE=Release >/dev/null
  cmake --build build -j"$(nproc)" --target pp_dds_bench >/dev/null
fi
command -v ddsperf >/dev/null || { echo "ddsperf not found (Debian package cyclonedds-tools)"; exit 1; }
tmp=$(mktemp -d)
# Ends only the processes this script started (their PIDs), never others'
# by name: a lab host is shared.
started=()
stop_started() {
  for pid in "${started[@]}"; do kill "$pid" 2>/dev/null || true; done
  for pid in "${started[@]}"; do wait "$pid" 2>/dev/null || true; done
  started=()
}
trap 'stop_started; rm -rf "$tmp"' EXIT

median() { sort -n | awk '{a[NR]=$1} END {if (NR==0) {print "nan"} else if (NR%2) {print a[(NR+1)/2]} else {print (a[NR/2]+a[NR/2+1])/2}}'; }

for size in "${SIZES[@]}"; do
  : > "$tmp/dp_lat_$size"; : > "$tmp/pp_lat_$size"; : > "$tmp/dp_thr_$size"; : > "$tmp/pp_thr_$size"
  for ((r = 0; r < ROUNDS; r++)); do
    # ddsperf latency: pong in another process, ping reports one-way (RTT/2).
    timeout $((DUR + 4)) ddsperf -i $DOMAIN -D$((DUR + 2)) pong waitset >/dev/null 2>&1 &
    started+=($!)
    sleep 0.5
    timeout $((DUR + 4)) ddsperf -i $DOMAIN -D"$DUR" ping size "$size" waitset 2>/dev/null |
      grep " size $size " | tail -n +2 | sed -E 's/.* 50% ([0-9.]+)us .* 99% ([0-9.]+)us .*/\1 \2/' >> "$tmp/dp_lat_$size" || true
    stop_started
    # ours
    "$BENCH" latency --size "$size" --duration-s "$DUR" --domain $DOMAIN 2>/dev/null |
      tail -n +2 | sed -E 's/.*one-way 50% ([0-9.]+)us .* 99% ([0-9.]+)us rtt.*/\1 \2/' >> "$tmp/pp_lat_$size" || true
    # throughput, keep-last-1 both (ddsperf -k 1)
    timeout $((DUR + 5)) ddsperf -i $DOMAIN -k 1 -D$((DUR + 2)) sub waitset 2>/dev/null > "$tmp/dp_sub" &
    started+=($!)
    sleep 0.5
    timeout $((DUR + 4)) ddsperf -i $DOMAIN -k 1 -D"$DUR" pub size "$size" >/dev/null 2>&1 || true
    for pid in "${started[@]}"; do wait "$pid" 2>/dev/null || true; done
    started=()
    grep " size $size total" "$tmp/dp_sub" | tail -n +2 | head -n -1 |
      sed -E 's/.* rate ([0-9.]+) kS\/s ([0-9.]+) Mb\/s.*/\1 \2/' | awk '{print $1*1000, $2/8}' >> "$tmp/dp_thr_$size" || true
    "$BENCH" throughput --size "$size" --duration-s "$DUR" --domain $DOMAIN 2>/dev/null | tail -n +2 | head -n -1 |
      sed -E 's/.*samples\/s ([0-9.]+) MB\/s ([0-9.]+) .*/\1 \2/' >> "$tmp/pp_thr_$size" || true
  done
done

printf '\n%-9s | %-27s | %-27s | %-13s\n' "" "one-way latency p50 (us)" "one-way latency p99 (us)" "throughput"
printf '%-9s | %8s %8s %8s | %8s %8s %8s | %6s %6s\n' "payload" "ours" "ddsperf" "ratio" "ours" "ddsperf" "ratio" "ours" "ddsperf"
for size in "${SIZES[@]}"; do
  op50=$(cut -d' ' -f1 "$tmp/pp_lat_$size" | median); dp50=$(cut -d' ' -f1 "$tmp/dp_lat_$size" | median)
  op99=$(cut -d' ' -f2 "$tmp/pp_lat_$size" | median); dp99=$(cut -d' ' -f2 "$tmp/dp_lat_$size" | median)
  othr=$(cut -d' ' -f2 "$tmp/pp_thr_$size" | median); dthr=$(cut -d' ' -f2 "$tmp/dp_thr_$size" | median)
  printf '%-9s | %8.1f %8.1f %7.2fx | %8.1f %8.1f %7.2fx | %4.0f MB/s %4.0f MB/s\n' "$size" "$op50" "$dp50" \
    "$(awk -v a="$op50" -v b="$dp50" 'BEGIN{print a/b}')" "$op99" "$dp99" "$(awk -v a="$op99" -v b="$dp99" 'BEGIN{print a/b}')" "$othr" "$dthr"
done
echo "(windows: ours $(cat "$tmp"/pp_lat_* | wc -l), ddsperf $(cat "$tmp"/dp_lat_* | wc -l); ${DUR}s x ${ROUNDS} rounds per size; $(nproc) cores; $(uname -r))"
