#!/usr/bin/env bash
# The patch-tokens-against-global-features comparison of RESULTS.md, from
# nothing to success rates, on this machine (CPU). Every stage writes under
# WORK (default /tmp/pp-comparison) and is skipped when its output exists,
# so the stages can be run one at a time or all at once:
#
#   tools/eval/run_comparison.sh encoder                    # frames, pretraining, probes
#   tools/eval/run_comparison.sh task push_cube             # record, encode, train, evaluate every head x observation
#   tools/eval/run_comparison.sh policy push_cube vqbet patches   # one cell of the table (train, then eval)
#   tools/eval/run_comparison.sh train|eval push_cube vqbet patches   # its halves (WAIT=1 eval waits for
#                                                           # the checkpoint: train and evaluate side by side)
#   tools/eval/run_comparison.sh summary                    # WORK/RESULTS.table.md and WORK/comparison.png
#
# Environment: WORK, BUILD (default ./build), ENCODER (a Hugging Face
# DINOv2 folder to use instead of the one pretrained here; the same
# commands serve a real facebook/dinov2-* folder), DEMOS (100), ROLLOUTS
# (50), FIRST_EVAL_SEED (1000; demonstrations use seeds 0..DEMOS-1, the
# pretraining frames 100000.., the probe frames 200000..), SIZE (112:
# cameras render SIZE x SIZE), STEPS_VQBET (6000), STEPS_DP (6000),
# PRETRAIN_MINUTES (12), TIME (simulated | realtime), FRAMES (2: the
# trunk's window), DATA_TAG (the dataset WORK/data/TASK$DATA_TAG), TAG
# (appended to policy names), TRAIN_SEED (0: the training seed, for a
# replicate of a row: TRAIN_SEED=1 TAG=_seed1).
#
# Observations: patches_all = all patch tokens (8x8 per view); patches = the patch tokens, each 2x2 block of the encoder's
# 8x8 grid averaged (avg_pool:4x4, the paper's compression study: a 4x4 grid
# of tokens per view, what this CPU trains in minutes); cls = the CLS token
# of each view; pool = the average of each view's patch tokens. Trunk: 4
# layers, width 128, batch 32 (the paper's is 8 x 384), the same for all.
set -euo pipefail

SRC="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
BUILD="${BUILD:-$SRC/build}"
WORK="${WORK:-/tmp/pp-comparison}"
DEMOS="${DEMOS:-100}"
ROLLOUTS="${ROLLOUTS:-50}"
FIRST_EVAL_SEED="${FIRST_EVAL_SEED:-1000}"
SIZE="${SIZE:-112}"
STEPS_VQBET="${STEPS_VQBET:-6000}"
STEPS_DP="${STEPS_DP:-6000}"
PRETRAIN_MINUTES="${PRETRAIN_MINUTES:-12}"
TIME="${TIME:-simulated}"
FRAMES="${FRAMES:-2}"
DATA_TAG="${DATA_TAG:-}"   # record into WORK/data/TASK$DATA_TAG (e.g. a larger set beside the first)
TAG="${TAG:-}"             # appended to the policy names (runs with other settings side by side)
TRAIN_SEED="${TRAIN_SEED:-0}"
PY=/usr/bin/python3
mkdir -p "$WORK"

log() { printf '[%s] %s\n' "$(date +%H:%M:%S)" "$*"; }
timed() {  # timed NAME CMD...: runs CMD, appends "NAME seconds" to WORK/times.txt
  local name="$1"; shift
  local t0; t0=$(date +%s)
  "$@"
  echo "$name $(( $(date +%s) - t0 ))" >> "$WORK/times.txt"
}

encoder_dir() { echo "${ENCODER:-$WORK/encoders/sim-vit-s112-pretrained}"; }

stage_encoder() {
  if [ -n "${ENCODER:-}" ]; then log "ENCODER=$ENCODER: no pretraining"; else
    [ -f "$WORK/frames_pretrain.hdf5" ] || timed frames_pretrain "$BUILD/tools/pp_sim_frames" --out "$WORK/frames_pretrain.hdf5" \
      --frames 3000 --first-seed 100000 --size "$SIZE"
    [ -f "$WORK/encoders/sim-vit-s112-pretrained/model.safetensors" ] || timed pretrain "$PY" "$SRC/tools/pretrain_encoder.py" \
      --frames "$WORK/frames_pretrain.hdf5" --out "$WORK/encoders/sim-vit-s112-pretrained" \
      --random-out "$WORK/encoders/sim-vit-s112-random" --size "$SIZE" --minutes "$PRETRAIN_MINUTES"
  fi
  [ -f "$WORK/frames_probe.hdf5" ] || timed frames_probe "$BUILD/tools/pp_sim_frames" --out "$WORK/frames_probe.hdf5" \
    --frames 1000 --first-seed 200000 --size "$SIZE"
  local encs=(--encoder "$(encoder_dir)")
  [ -z "${ENCODER:-}" ] && encs+=(--encoder "$WORK/encoders/sim-vit-s112-random")
  for view in front wrist; do
    [ -f "$WORK/probe_$view.json" ] || timed "probe_$view" "$PY" "$SRC/tools/probe_encoder.py" --frames "$WORK/frames_probe.hdf5" \
      "${encs[@]}" --view "$view" --out "$WORK/probe_$view.json" --md "$WORK/probe_$view.md"
    cat "$WORK/probe_$view.md"
  done
}

stage_data() {  # stage_data TASK
  local task="$1" enc; enc="$(encoder_dir)"
  local ds="$WORK/data/$task$DATA_TAG"
  if [ ! -f "$ds/dataset.hdf5" ]; then
    log "$task: recording $DEMOS expert demonstrations (seeds 0..$((DEMOS - 1)))"
    timed "record_$task$DATA_TAG" "$BUILD/tools/pp_loopback_demo" --world "$task" --episodes "$DEMOS" --seed 0 --image-size "$SIZE" \
      --record "$ds" --run-dir "$WORK/runs/record_$task" --quiet
  fi
  local id; id="$(basename "$enc")"
  if [ ! -f "$ds/features_$id.hdf5" ]; then
    log "$task: features of $id"
    timed "encode_${task}${DATA_TAG}_$id" "$BUILD/tools/pp_encode" --model "$enc" --threads 2 --dataset "$ds/dataset.hdf5"
  fi
}

obs_flags() {
  case "$1" in
    patches) echo "--tokens patches --compress avg_pool:4x4" ;;
    patches_all) echo "--tokens patches" ;;
    cls) echo "--tokens cls" ;;
    pool) echo "--tokens pooled" ;;
    *) echo "unknown observation '$1' (expected patches, patches_all, cls or pool)" >&2; return 2 ;;
  esac
}

head_flags() {
  case "$1" in
    vqbet) echo "--steps $STEPS_VQBET --vqvae-steps 1500 --vq-latent 64 --vq-hidden 256 --vq-decoder-hidden 128 --lr 3e-4 --trunk-train-frac 1.0" ;;
    diffusion) echo "--steps $STEPS_DP --dp-d-model 128 --dp-layers 4 --dp-heads 4 --inference-steps 10 --lr 3e-4" ;;
    *) echo "unknown head '$1' (expected vqbet or diffusion)" >&2; return 2 ;;
  esac
}

policy_name() { echo "${1}_${2}_${3}_$(basename "$(encoder_dir)")$TAG"; }

stage_train() {  # stage_train TASK HEAD OBS
  local task="$1" head="$2" obs="$3" id; id="$(basename "$(encoder_dir)")"
  stage_data "$task"
  local name; name="$(policy_name "$@")"
  local run="$WORK/train/$name" ckpt="$WORK/ckpt/$name"
  if [ ! -f "$ckpt.done" ]; then
    log "$name: training"
    # shellcheck disable=SC2046
    timed "train_$name" "$PY" "$SRC/tools/pp_train.py" --dataset "$WORK/data/$task$DATA_TAG/dataset.hdf5" \
      --features "$WORK/data/$task$DATA_TAG/features_$id.hdf5" --head "$head" $(obs_flags "$obs") $(head_flags "$head") \
      --frames "$FRAMES" --chunk 10 --d-model 128 --layers 4 --heads 4 --batch 32 --seed "$TRAIN_SEED" --threads 2 --quiet \
      --out "$run" --export "$ckpt" --policy-id "$name" --force
    touch "$ckpt.done"
  fi
}

stage_eval() {  # stage_eval TASK HEAD OBS (waits for the checkpoint when WAIT=1)
  local task="$1" enc; enc="$(encoder_dir)"
  local name; name="$(policy_name "$@")"
  local ckpt="$WORK/ckpt/$name" out="$WORK/eval/${name}_$TIME"
  while [ "${WAIT:-0}" = 1 ] && [ ! -f "$ckpt.done" ]; do sleep 20; done
  if [ ! -f "$out/results.json" ]; then
    log "$name: $ROLLOUTS rollouts from seed $FIRST_EVAL_SEED ($TIME time)"
    timed "eval_${name}_$TIME" "$BUILD/tools/pp_eval" --task "$task" --checkpoint "$ckpt" --encoder-model "$enc" \
      --rollouts "$ROLLOUTS" --first-seed "$FIRST_EVAL_SEED" --time "$TIME" --image-size "$SIZE" --out "$out" \
      --run-dir "$WORK/runs/eval_${name}_$TIME"
  fi
  tail -n 3 "$out/results.md"
}

stage_summary() {
  local files=()
  while IFS= read -r f; do files+=("$f"); done < <(ls "$WORK"/eval/*/results.json 2>/dev/null | sort)
  [ ${#files[@]} -gt 0 ] || { echo "no results under $WORK/eval"; return 1; }
  "$PY" - "$WORK" "${files[@]}" <<'EOF'
import json, os, sys
work, files = sys.argv[1], sys.argv[2:]
times = {}
if os.path.exists(os.path.join(work, "times.txt")):
    for line in open(os.path.join(work, "times.txt")):
        k, v = line.split()
        times[k] = int(v)
rows = ["| task | head | observation | encoder | time | rollouts | success | 95 % CI | frame-to-chunk p50 / p99 ms | rejected / holds | train s | eval s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
for f in files:
    r = json.load(open(f))
    name = r["policy_id"]
    task, rest = r["task"], name[len(r["task"]) + 1:] if name.startswith(r["task"] + "_") else name
    head, _, rest = rest.partition("_")
    obs = next((o for o in ("patches_all", "patches", "cls", "pool") if rest.startswith(o + "_")), "?")
    enc = rest[len(obs) + 1:] if obs != "?" else rest
    lat = r.get("latency_ms", {}).get("frame_to_chunk", {})
    rej = sum(x["chunks_rejected"] for x in r["rollouts"])
    holds = sum(x["hold_requests"] for x in r["rollouts"])
    rows.append(f"| {task} | {head} | {obs} | {enc} | {r['time']} | {r['ended']} | {100 * r['success_rate']:.0f} % "
                f"({r['successes']}/{r['ended']}) | {100 * r['ci95'][0]:.0f}-{100 * r['ci95'][1]:.0f} % | "
                f"{lat.get('p50', 0):.0f} / {lat.get('p99', 0):.0f} | {rej} / {holds} | {times.get('train_' + name, '')} | "
                f"{times.get('eval_' + name + '_' + r['time'], '')} |")
open(os.path.join(work, "RESULTS.table.md"), "w").write("\n".join(rows) + "\n")
print("\n".join(rows))
EOF
  "$PY" "$SRC/tools/eval/plot_eval.py" --out "$WORK/comparison.png" --title "closed-loop success, $(basename "$(encoder_dir)")" "${files[@]}"
}

case "${1:-}" in
  encoder) stage_encoder ;;
  data) stage_data "${2:?task}" ;;
  train) stage_train "${2:?task}" "${3:?head}" "${4:?observation}" ;;
  eval) stage_eval "${2:?task}" "${3:?head}" "${4:?observation}" ;;
  policy) stage_train "${2:?task}" "${3:?head}" "${4:?observation}"; stage_eval "$2" "$3" "$4" ;;
  task)
    for head in vqbet diffusion; do for obs in patches cls pool; do
      stage_train "$2" "$head" "$obs"; stage_eval "$2" "$head" "$obs"
    done; done ;;
  summary) stage_summary ;;
  *) sed -n '2,28p' "$0"; exit 2 ;;
esac
