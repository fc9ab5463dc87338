#!/usr/bin/python3
"""Trivial baselines for a training run's held-out action error.

    tools/eval/action_baselines.py RUN_DIR [--chunk 10]

For every held-out window of RUN_DIR (its training.json: dataset, demo split,
action normalisation), the error of predicting the next `chunk` actions as
the current commanded action repeated ("hold"), in the normalised units
pp_train.py reports as val_action_mse (mean over steps and action
dimensions, pinned dimensions included). A policy whose val_action_mse is
not far below this has learnt little beyond staying where it is.
"""
import argparse
import json
import os
import sys

import h5py
import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run")
    ap.add_argument("--chunk", type=int, default=10)
    a = ap.parse_args()
    path = os.path.join(a.run, "training.json")
    try:
        j = json.load(open(path))
        norm = j["normalization"]["action"]
        scale, offset = np.array(norm["scale"]), np.array(norm["offset"])
        pinned = np.array(norm["pinned"], dtype=bool)
        val, dataset = j["split"]["val"], j["dataset"]["path"]
        start = j["options"].get("action_start", 1)
    except (OSError, KeyError, ValueError) as e:
        print(f"action_baselines.py: {path}: {e}", file=sys.stderr)
        return 2
    errs = []
    with h5py.File(dataset, "r") as f:
        for k in val:
            act = f["data"][k]["actions"][:] * scale + offset
            act[:, pinned] = 0.0
            for t in range(len(act) - a.chunk - start + 1):
                target = act[t + start:t + start + a.chunk]
                errs.append(((target - act[t]) ** 2).mean())
    final = j.get("final_losses", {}).get("policy", {}).get("val_action_mse")
    print(f"{a.run}: {len(errs)} held-out windows of {len(val)} demos")
    print(f"hold the current command: action MSE {np.mean(errs):.4f} (normalised units)")
    if final is not None:
        print(f"the policy (training.json val_action_mse): {final:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
