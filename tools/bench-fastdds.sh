#!/usr/bin/env bash
# PatchFeatures loss of a Fast DDS consumer, side by side with a Cyclone
# reader of the same stream in the same run (docs/DEPLOY.md, "Reading the
# topics with Fast DDS"; BENCHMARKS.md).
#
#   tools/bench-fastdds.sh [SECONDS]       (default 10; needs the default build in build/)
#
# Streams: a real camera-encoder at 30 Hz (four synthetic 320x240 cameras
# through dinov2_tiny_reg4 from ../shared/golden: 396 kB samples) and
# pp_test_peer's synthetic 2 MB samples at 30 Hz. Fast DDS profiles:
# deploy/dds/fastdds_loopback.xml as shipped, and the same file without its
# socket buffer sizes (Linux's default, what a Fast DDS user gets without
# tuning). Readers: best effort and reliable (profiles pp_features_*), each
# run alone with a Cyclone reader (pp_test_peer read-features) beside it.
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_RUN=${1:-10}
B=${BUILD:-build}
DOMAIN=${PP_BENCH_DOMAIN:-213}
LISTEN=$B/tests/interop/pp_fastdds_listen
PEER=$B/tests/pp_test_peer
ENC=$B/services/camera_encoder/pp_camera_encoder
MODEL=${PP_SHARED_DIR:-$PWD/../shared}/golden/dinov2_tiny_reg4
CYC=$PWD/deploy/dds/loopback.xml
for f in "$LISTEN" "$PEER" "$ENC"; do [ -x "$f" ] || { echo "$f: not built (cmake --build $B)"; exit 1; }; done
[ -d "$MODEL" ] || { echo "$MODEL: not found (set PP_SHARED_DIR)"; exit 1; }
tmp=$(mktemp -d)
started=()  # ends only the processes this script started
stop_started() {
  for pid in "${started[@]}"; do kill "$pid" 2>/dev/null || true; done
  for pid in "${started[@]}"; do wait "$pid" 2>/dev/null || true; done
  started=()
}
trap 'stop_started; rm -rf "$tmp"' EXIT
grep -v "receiveBufferSize\|sendBufferSize" deploy/dds/fastdds_loopback.xml > "$tmp/fastdds_default_buffers.xml"
cat > "$tmp/enc.pbtxt" <<CFG
identity { service_id: "enc_bench" cell_id: "cell0" }
dds { domain_id: $DOMAIN partition: "bench-fastdds" cyclone_config: "$CYC" }
log { level: "warn" }
cameras { id: "cam0" width: 320 height: 240 fps: 30 seed: 1 }
cameras { id: "cam1" width: 320 height: 240 fps: 30 seed: 2 }
cameras { id: "cam2" width: 320 height: 240 fps: 30 seed: 3 }
cameras { id: "cam3" width: 320 height: 240 fps: 30 seed: 4 }
encoder { model_dir: "$MODEL" threads: 1 }
rate_hz: 30
CFG
dds=(--domain "$DOMAIN" --partition bench-fastdds)
echo "| stream | Fast DDS profile | Fast DDS reader | Fast DDS received | rate Hz | Cyclone reader received (same run) |"
echo "| --- | --- | --- | --- | --- | --- |"
for stream in encoder synthetic2MB; do
  for prof in shipped default_buffers; do
    xml=deploy/dds/fastdds_loopback.xml
    [ "$prof" = default_buffers ] && xml="$tmp/fastdds_default_buffers.xml"
    for reader in pp_features_best_effort pp_features_reliable; do
      if [ "$stream" = encoder ]; then
        "$ENC" --config "$tmp/enc.pbtxt" > "$tmp/enc.log" 2>&1 & started+=($!)
        "$PEER" read-features --duration-s $((SECONDS_RUN + 4)) "${dds[@]}" --cyclone "$CYC" > "$tmp/cyc.txt" 2>&1 &
        cyc_pid=$!; started+=($cyc_pid)
        sleep 2  # the encoder loads and publishes; the window starts at the first sample either reader sees
        "$LISTEN" features --profile "$xml" --reader "$reader" "${dds[@]}" --seconds "$SECONDS_RUN" --wait-s 20 \
          --min-fraction 0 > "$tmp/fd.txt" 2>&1 || true
      else
        n=$((SECONDS_RUN * 30))
        "$PEER" read-features --duration-s $((SECONDS_RUN + 8)) "${dds[@]}" --cyclone "$CYC" > "$tmp/cyc.txt" 2>&1 &
        cyc_pid=$!; started+=($cyc_pid)
        "$PEER" features-stream --views 4 --grid 16 --dim 512 --rate 30 --duration-s "$SECONDS_RUN" "${dds[@]}" \
          --cyclone "$CYC" > /dev/null 2>&1 & started+=($!)
        "$LISTEN" features --profile "$xml" --reader "$reader" "${dds[@]}" --expect "$n" --synthetic 4,16,512 \
          --wait-s 20 --min-fraction 0 > "$tmp/fd.txt" 2>&1 || true
      fi
      wait "$cyc_pid" 2>/dev/null || true  # the Cyclone reader ends on its own
      stop_started
      fd=$(grep -m1 '^FEATURES' "$tmp/fd.txt" | sed -E 's/.*received=([0-9]+) expected=([0-9]+) \(([0-9.]+) %\) rate_hz=([0-9.]+).*/\1 of \2 (\3 %)|\4/' || echo "none|-")
      cyc=$(sed -nE 's/received ([0-9]+) of seq ([0-9]+)\.\.([0-9]+)/\1 of \2..\3/p' "$tmp/cyc.txt" | head -1)
      [ "$stream" = synthetic2MB ] && cyc="$(echo "$cyc" | awk '{print $1}') of $((SECONDS_RUN * 30))"
      echo "| $stream | $prof | ${reader#pp_features_} | ${fd%|*} | ${fd#*|} | ${cyc:-none} |"
    done
  done
done
