#!/usr/bin/python3
"""Train a Patch Policy checkpoint on a recorded dataset and its features.

    tools/pp_train.py --dataset DIR/dataset.hdf5 --features DIR/features_ID.hdf5 \
        --head vqbet|diffusion --out RUN_DIR [--steps N] [--batch B] [--lr LR] [--seed S]
        [--frames T] [--chunk W] [--tokens patches|cls|pooled]
        [--compress none|avg_pool:KxK|conv:k:s:C] [--mask block_causal|full|token_causal]
        [--no-proprio] [--goal none|image] [--d-model E --layers L --heads H]
        [--val-demos K] [--device cpu|cuda] [--encoder-fingerprint 0x...]
        [--skip-bad-demos] [--export CKPT_DIR [--policy-id ID] [--force]]
    tools/pp_train.py --out RUN_DIR --resume [--steps N]
    tools/pp_train.py export RUN_DIR --out CKPT_DIR [--policy-id ID] [--force]
    tools/pp_train.py parity RUN_DIR --checkpoint CKPT_DIR \
        [--pp-policy-run build/tools/pp_policy_run] [--windows 8]

RUN_DIR gets run.json (options, policy config, normalisation, demo split),
state.pt (everything needed to --resume), training.json, losses.csv and
losses.png. `export` writes the C++ checkpoint folder (config.json,
model.safetensors) with training.json and registration.pbtxt (the
policy-trunk `policies { ... }` entry); `--export CKPT_DIR` does the same when
training ends. Defaults are the paper's real-robot configuration; see
`tools/pp_train.py --help` and tools/patch_policy/train.py.

Memory: with all patch tokens (T = 2, 2 views x 256 patches, trunk 8 x 384)
training holds about 0.5 GB of activations per window of the batch (the
reference attention keeps every score), so the default --batch 64 wants a
GPU (--device cuda); on a CPU use --batch 8 or fewer tokens (--tokens cls,
--compress avg_pool:4x4). tools/bench_training.py measures steps/s.

Bad input exits 2 with one message naming the file, the HDF5 path, the
expected and the actual value. Needs Debian's python3-torch, python3-numpy,
python3-h5py, python3-tqdm and python3-matplotlib."""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

if __name__ == "__main__":
    try:
        from patch_policy.train import main
    except ImportError as e:
        print(f"pp_train.py: error: {e} (Debian: apt-get install python3-torch python3-numpy python3-h5py "
              f"python3-tqdm python3-matplotlib)", file=sys.stderr)
        sys.exit(2)
    sys.exit(main())
