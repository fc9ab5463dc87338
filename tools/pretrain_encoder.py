#!/usr/bin/python3
"""Self-supervised pretraining of a frozen encoder for the simulated cell.

Pretrained weights cannot be downloaded here, and a random-init ViT's global
tokens carry no object positions (issue 17), so the CLS and average-pool
baselines would be degenerate. This trains a DINOv2-architecture ViT (HF key
names, served by the C++ camera-encoder as any Dinov2Model folder) on frames
of the simulated cell that are not demonstrations (tools/sim/pp_sim_frames),
without labels:

- masked image modelling (SimMIM): half of each batch has --mask-ratio of its
  patches replaced by embeddings.mask_token; a linear head predicts the
  per-patch normalised pixels of the masked patches from their output tokens;
- global reconstruction: the other half is seen whole; two small MLP decoders
  reconstruct the image at 1/4 resolution, one from the CLS token, one from
  the average of the patch tokens, so that both global tokens must describe
  the whole scene. The target holds the average, the maximum and the minimum
  of each 4x4 block and channel: at 1/4 resolution an average alone washes
  out a cube a few pixels wide (the front camera sees one as 3 px at 112 px),
  its extremes keep it. Each block's error is weighted by the rarity of its
  rarest colour over the pretraining frames (--rare-colour-power: the inverse
  power of the colour's frequency in an 8x8x8 RGB histogram, normalised to a
  mean weight of 1, clipped at 30): a label-free saliency prior, without which
  the table, the wall and the arm (nearly every pixel) decide the loss and a
  cube of a few pixels does not matter. Runs without the extremes and without
  the weighting left the global tokens unable to locate the cubes (linear and
  MLP probes R^2 <= 0.25, as random init; docs/EVALUATION.md).

Only the encoder is written; the heads and decoders are discarded.

  pretrain_encoder.py --frames FRAMES.hdf5 --out DIR [--random-out DIR] [--minutes 10] [--steps N]
                      [--hidden 192] [--layers 6] [--heads 3] [--size 112] [--batch 64] [--seed 0]

DIR gets config.json, preprocessor_config.json, model.safetensors and
pretraining.json (objective, steps, losses, frames, wall time). --random-out
writes the initial weights (N(0, 0.02), layer scale 0.1) as a second,
random-init encoder of the same architecture. Both are labelled in their
config.json ("pp_label") and model.safetensors metadata.
"""
import argparse
import json
import math
import os
import sys
import time

import h5py
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from encoders_reference.dinov2 import Dinov2, init_random, preprocess  # noqa: E402
from encoders_reference.safetensors_io import write_safetensors  # noqa: E402

MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def config_of(a):
    return {
        "architectures": ["Dinov2Model"],
        "model_type": "dinov2",
        "hidden_size": a.hidden,
        "num_hidden_layers": a.layers,
        "num_attention_heads": a.heads,
        "mlp_ratio": 4,
        "patch_size": 14,
        "image_size": a.size,
        "num_channels": 3,
        "layer_norm_eps": 1e-06,
        "hidden_act": "gelu",
        "qkv_bias": True,
        "layerscale_value": 0.1,
        "use_swiglu_ffn": False,
        "torch_dtype": "float32",
    }


def preprocessor_of(size):
    # BitImageProcessor at the encoder's own size: the cell renders size x size,
    # so resize and crop change nothing there; other inputs are resized as usual.
    return {
        "image_processor_type": "BitImageProcessor",
        "do_resize": True,
        "size": {"shortest_edge": size},
        "resample": 3,
        "do_center_crop": True,
        "crop_size": {"height": size, "width": size},
        "do_rescale": True,
        "rescale_factor": 1 / 255,
        "do_normalize": True,
        "image_mean": list(MEAN),
        "image_std": list(STD),
        "do_convert_rgb": True,
    }


def save(model, folder, cfg, label, meta):
    os.makedirs(folder, exist_ok=True)
    tensors = {k: v.detach().float().contiguous() for k, v in model.state_dict().items()}
    write_safetensors(os.path.join(folder, "model.safetensors.tmp"), tensors, {"format": "pt", "pp_label": label})
    os.replace(os.path.join(folder, "model.safetensors.tmp"), os.path.join(folder, "model.safetensors"))
    with open(os.path.join(folder, "config.json"), "w") as f:
        json.dump(dict(cfg, pp_label=label), f, indent=2)
    with open(os.path.join(folder, "preprocessor_config.json"), "w") as f:
        json.dump(preprocessor_of(cfg["image_size"]), f, indent=2)
    with open(os.path.join(folder, "pretraining.json"), "w") as f:
        json.dump(meta, f, indent=2)


class Heads(nn.Module):
    def __init__(self, d, patch, size):
        super().__init__()
        self.mim = nn.Linear(d, patch * patch * 3)
        self.low = size // 4
        out = 9 * self.low * self.low

        def decoder():
            return nn.Sequential(nn.Linear(d, 512), nn.GELU(), nn.Linear(512, 512), nn.GELU(), nn.Linear(512, out))

        self.from_cls = decoder()
        self.from_pool = decoder()


def patchify(x, p):
    b, c, h, w = x.shape
    x = x.reshape(b, c, h // p, p, w // p, p).permute(0, 2, 4, 3, 5, 1)
    return x.reshape(b, (h // p) * (w // p), p * p * c)


def load_frames(path, size):
    with h5py.File(path, "r") as f:
        views = sorted(k for k in f.keys() if k.startswith("images_"))
        if not views:
            raise SystemExit(f"{path}: no images_<view> datasets (write it with pp_sim_frames)")
        ims = []
        for v in views:
            a = f[v][()]
            if a.ndim != 4 or a.shape[1] != size or a.shape[2] != size or a.shape[3] != 3:
                raise SystemExit(f"{path}: {v}: expected [N, {size}, {size}, 3] uint8, got {list(a.shape)}")
            ims.append(a)
        seeds = f["seed"][()]
    return np.concatenate(ims, 0), views, int(seeds.min()), int(seeds.max())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--random-out")
    ap.add_argument("--minutes", type=float, default=10.0, help="wall-time budget (stops at --steps or this)")
    ap.add_argument("--steps", type=int, default=100000)
    ap.add_argument("--hidden", type=int, default=192)
    ap.add_argument("--layers", type=int, default=6)
    ap.add_argument("--heads", type=int, default=3)
    ap.add_argument("--size", type=int, default=112)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--mask-ratio", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
    ap.add_argument("--rare-colour-power", type=float, default=1.0,
                    help="weight of a colour in the global reconstruction: frequency^-power (0: unweighted)")
    a = ap.parse_args()
    if a.size % 14:
        raise SystemExit(f"--size: expected a multiple of the patch size 14, got {a.size}")
    if a.size % 4:
        raise SystemExit(f"--size: expected a multiple of 4, got {a.size}")
    if a.threads:
        torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    images, views, s0, s1 = load_frames(a.frames, a.size)
    cfg = config_of(a)
    model = init_random(Dinov2(cfg), a.seed)
    base = {"frames": os.path.abspath(a.frames), "views": views, "frame_seeds": [s0, s1], "images": int(len(images)),
            "architecture": {k: cfg[k] for k in ("hidden_size", "num_hidden_layers", "num_attention_heads", "patch_size", "image_size")},
            "init": "every weight N(0, 0.02), norms 1/0, layer scale 0.1", "init_seed": a.seed}
    if a.random_out:
        save(model, a.random_out, cfg, "random-init ViT (DINOv2 architecture, not pretrained; made here)",
             dict(base, objective="none: the initial weights of the pretraining run", steps=0))
        print(f"pretrain_encoder: wrote the random-init encoder to {a.random_out}")

    # colour rarity over the frames (a subsample of pixels is plenty)
    sub = images[:: max(1, len(images) // 500)]
    codes = (sub[..., 0] // 32).astype(np.int64) * 64 + (sub[..., 1] // 32) * 8 + (sub[..., 2] // 32)
    freq = np.bincount(codes.ravel(), minlength=512).astype(np.float64) / codes.size
    lut = (freq + 1e-6) ** (-a.rare_colour_power)
    lut /= (lut[codes.ravel()]).mean()
    lut = torch.tensor(np.minimum(lut, 30.0), dtype=torch.float32)
    base["rare_colour_weighting"] = {"power": a.rare_colour_power, "histogram": "8x8x8 RGB bins", "clip": 30.0}

    heads = Heads(a.hidden, 14, a.size)
    params = list(model.parameters()) + list(heads.parameters())
    opt = torch.optim.AdamW(params, lr=a.lr, weight_decay=0.05, betas=(0.9, 0.95))
    g = torch.Generator().manual_seed(a.seed + 1)
    n = len(images)
    grid = (a.size // 14) ** 2
    t0 = time.time()
    budget = a.minutes * 60.0
    warm = 100
    log, step = [], 0
    ema = None
    while step < a.steps and time.time() - t0 < budget:
        # warm-up, then a cosine over whichever ends first: the steps or the wall-time budget
        progress = min(1.0, max(step / a.steps, (time.time() - t0) / budget))
        lr = a.lr * min(1.0, (step + 1) / warm) * (0.5 * (1 + math.cos(math.pi * progress)))
        for pg in opt.param_groups:
            pg["lr"] = lr
        idx = torch.randint(0, n, (a.batch,), generator=g)
        raw = images[idx.numpy()]
        x = preprocess(raw, MEAN, STD)
        h = a.batch // 2
        xm, xg = x[:h], x[h:]
        mask = torch.rand(h, grid, generator=g) < a.mask_ratio
        tm = model(xm, mask)
        target = patchify(xm, 14)
        target = (target - target.mean(-1, keepdim=True)) / (target.var(-1, keepdim=True) + 1e-6).sqrt()
        pred = heads.mim(tm[:, 1:])
        l_mim = ((pred - target) ** 2).mean(-1)[mask].mean()
        tg = model(xg)
        low = torch.cat([F.avg_pool2d(xg, 4), F.max_pool2d(xg, 4), -F.max_pool2d(-xg, 4)], 1)
        rg = torch.as_tensor(raw[h:]).long() // 32
        wmap = lut[rg[..., 0] * 64 + rg[..., 1] * 8 + rg[..., 2]].unsqueeze(1)  # [h, 1, H, W]
        wmap = F.max_pool2d(wmap, 4).expand_as(low).flatten(1)
        low = low.flatten(1)

        def wmse(pred):
            return (wmap * (pred - low) ** 2).sum() / wmap.sum()

        l_cls = wmse(heads.from_cls(tg[:, 0]))
        l_pool = wmse(heads.from_pool(tg[:, 1:].mean(1)))
        loss = l_mim + l_cls + l_pool
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 3.0)
        opt.step()
        cur = np.array([loss.item(), l_mim.item(), l_cls.item(), l_pool.item()])
        ema = cur if ema is None else 0.95 * ema + 0.05 * cur
        step += 1
        if step % 25 == 0 or step == 1:
            el = time.time() - t0
            print(f"pretrain_encoder: step {step}  {el:6.0f} s  loss {ema[0]:.3f} (mim {ema[1]:.3f}, cls {ema[2]:.3f}, "
                  f"pool {ema[3]:.3f})  lr {lr:.2e}", flush=True)
            log.append({"step": step, "s": round(el, 1), "loss": float(ema[0]), "mim": float(ema[1]),
                        "cls_recon": float(ema[2]), "pool_recon": float(ema[3])})
    wall = time.time() - t0
    model.eval()
    save(model, a.out, cfg, "pretrained here: self-supervised (SimMIM + global reconstruction) on simulated-cell frames; "
         "not a DINOv2 checkpoint",
         dict(base, objective={"mim": f"SimMIM, mask ratio {a.mask_ratio}, linear head to per-patch normalised pixels",
                               "global": f"MLP decoders from CLS and from the patch average to the image at 1/4 "
                                         f"resolution ({a.size // 4}x{a.size // 4}): average, maximum and minimum "
                                         f"of each 4x4 block and channel, weighted by colour rarity (power {a.rare_colour_power})"},
              steps=step, batch=a.batch, lr=a.lr, wall_s=round(wall, 1), threads=torch.get_num_threads(),
              final_loss=log[-1] if log else None, log=log))
    print(f"pretrain_encoder: {step} steps in {wall:.0f} s; wrote {a.out}")


if __name__ == "__main__":
    main()
