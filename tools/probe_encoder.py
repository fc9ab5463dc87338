#!/usr/bin/python3
"""Linear probes: how well do an encoder's CLS token, its average-pooled patch
token and its patch tokens locate the objects of the simulated cell?

For each encoder (a Hugging Face DINOv2 folder: one pretrained here, the
random-init one, or a real facebook/dinov2-* folder) and each feature, a ridge
regression from the features of one camera view to the labelled positions of
pp_sim_frames (first cube x y, second cube or target x y, TCP x y z, and
the first cube relative to the TCP, x y: what a wrist camera shows), fitted
on the first 80 % of the frames and scored on the last 20 %. The ridge
strength is picked per feature on a validation split of the fitting frames
(last quarter of them), never on the scored frames.

  probe_encoder.py --frames PROBE.hdf5 --encoder DIR [--encoder DIR ...] [--view front]
                   [--out probe.json] [--md probe.md] [--interpolation size|hub]

Images whose size differs from the encoder's input are resized (bicubic, as a
tensor; the C++ preprocessing uses PIL's bicubic, which differs slightly).
Reports R^2 (mean over the target coordinates) and the position RMSE in mm.
"""
import argparse
import json
import os
import sys

import h5py
import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from encoders_reference.common import load_strict, read_config  # noqa: E402
from encoders_reference.dinov2 import Dinov2, preprocess  # noqa: E402

TARGETS = [("object 1 xy", slice(0, 2)), ("object 2 xy", slice(2, 4)), ("tcp xyz", slice(4, 7)),
           ("object 1 - tcp xy", slice(7, 9))]
LAMBDAS = [1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0]


def input_size(folder):
    p = os.path.join(folder, "preprocessor_config.json")
    if os.path.exists(p):
        with open(p) as f:
            j = json.load(f)
        c = j.get("crop_size", 224)
        return (c["height"], c["width"]) if isinstance(c, dict) else (c, c), j.get("image_mean"), j.get("image_std")
    return (224, 224), None, None


def features(folder, images, interpolation, batch=64):
    model = Dinov2.from_folder(folder, interpolation)
    load_strict(model, folder)
    model.eval()
    (h, w), mean, std = input_size(folder)
    kw = {}
    if mean and std:
        kw = {"mean": tuple(mean), "std": tuple(std)}
    cls, pool, patches = [], [], []
    with torch.no_grad():
        for i in range(0, len(images), batch):
            x = preprocess(images[i:i + batch], **kw)
            if x.shape[-2:] != (h, w):
                x = F.interpolate(x, size=(h, w), mode="bicubic", align_corners=False)
            c, p = model.split(model(x))
            cls.append(c.numpy())
            pool.append(p.mean(1).numpy())
            patches.append(p.reshape(p.shape[0], -1).numpy())
    return {"cls": np.concatenate(cls), "avg_pool": np.concatenate(pool), "patches": np.concatenate(patches)}


def ridge_fit(x, y, lam):
    """Dual-form ridge (works for more features than samples); x, y centred by the caller."""
    k = x @ x.T
    alpha = np.linalg.solve(k + lam * np.eye(len(x)) * (np.trace(k) / len(x)), y)
    return x.T @ alpha


def probe(x, y):
    n = len(x)
    fit_n = int(0.8 * n)
    val_n = fit_n // 4
    xs = x.astype(np.float64)
    mu, sd = xs[:fit_n].mean(0), xs[:fit_n].std(0) + 1e-6
    xs = (xs - mu) / sd
    ym = y[:fit_n].mean(0)
    yc = y - ym

    def score(w, xa, ya):
        pred = xa @ w
        ss = ((ya - pred) ** 2).sum(0)
        tot = ((ya - ya.mean(0)) ** 2).sum(0)
        return pred, 1 - ss / tot

    a, b = xs[:fit_n - val_n], yc[:fit_n - val_n]
    best = max(LAMBDAS, key=lambda lam: score(ridge_fit(a, b, lam), xs[fit_n - val_n:fit_n], yc[fit_n - val_n:fit_n])[1].mean())
    w = ridge_fit(xs[:fit_n], yc[:fit_n], best)
    pred, _ = score(w, xs[fit_n:], yc[fit_n:])
    out = {"lambda": best}
    for name, sl in TARGETS:
        ya, pa = yc[fit_n:, sl], pred[:, sl]
        r2 = 1 - ((ya - pa) ** 2).sum(0) / np.maximum(((ya - ya.mean(0)) ** 2).sum(0), 1e-12)
        out[name] = {"r2": float(r2.mean()), "rmse_mm": float(1000 * np.sqrt(((ya - pa) ** 2).sum(1).mean()))}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", required=True)
    ap.add_argument("--encoder", action="append", required=True)
    ap.add_argument("--view", default="front")
    ap.add_argument("--out")
    ap.add_argument("--md")
    ap.add_argument("--interpolation", default="size", choices=["size", "hub"])
    a = ap.parse_args()
    with h5py.File(a.frames, "r") as f:
        key = "images_" + a.view
        if key not in f:
            raise SystemExit(f"{a.frames}: no dataset {key} (views: {[k[7:] for k in f if k.startswith('images_')]})")
        images = f[key][()]
        objects = f["objects"][()].astype(np.float64)
        tcp = f["tcp"][()].astype(np.float64)
        seeds = f["seed"][()]
    y = np.concatenate([objects[:, 0, :2], objects[:, 1, :2], tcp, objects[:, 0, :2] - tcp[:, :2]], 1)
    result = {"frames": os.path.abspath(a.frames), "view": a.view, "n": int(len(images)),
              "seeds": [int(seeds.min()), int(seeds.max())], "split": "fit first 80 %, score last 20 %", "encoders": {}}
    md = (f"{a.view} view\n\n| encoder | feature | object 1 xy R^2 | object 1 RMSE mm | object 2 xy R^2 | object 2 RMSE mm | "
          "TCP xyz R^2 | TCP RMSE mm | object 1 - TCP xy R^2 | object 1 - TCP RMSE mm |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n")
    for folder in a.encoder:
        cfg = read_config(folder)
        name = os.path.basename(os.path.normpath(folder))
        print(f"probe_encoder: {name}: features of {len(images)} {a.view} frames", flush=True)
        feats = features(folder, images, a.interpolation)
        result["encoders"][name] = {"folder": os.path.abspath(folder), "label": cfg.get("pp_label", ""), "probes": {}}
        for kind in ("cls", "avg_pool", "patches"):
            r = probe(feats[kind], y)
            result["encoders"][name]["probes"][kind] = r
            md += f"| {name} | {kind} | " + " | ".join(
                f"{r[t]['r2']:.2f} | {r[t]['rmse_mm']:.0f}" for t, _ in TARGETS) + " |\n"
            print(f"probe_encoder: {name} {kind:8s} " + "  ".join(
                f"{t} R^2 {r[t]['r2']:.2f} ({r[t]['rmse_mm']:.0f} mm)" for t, _ in TARGETS), flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(result, f, indent=2)
    if a.md:
        with open(a.md, "w") as f:
            f.write(md)
    print(md)


if __name__ == "__main__":
    main()
