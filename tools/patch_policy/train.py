"""Training of Patch Policy checkpoints on precomputed features (the CLI is
tools/pp_train.py; run `tools/pp_train.py --help`).

VQ-BeT (as jayLEE0301/vq_bet_official trains it):
  stage 1 ("vqvae"): a residual VQ-VAE on normalised action chunks
    [W x A]: encoder MLP (W*A -> 128 -> 128 -> latent, ReLU, orthogonal init)
    -> residual VQ of `groups` codebooks of `codes` entries with EMA
    codebook updates (decay 0.8, Laplace smoothing eps 1e-5, as
    vector_quantize_pytorch's defaults) -> decoder MLP (= the head's
    `decoder`); loss L1(reconstruction) + 5 x the summed commitment losses;
    Adam lr 1e-3, weight decay 1e-4, batch 1024.
  stage 2 ("policy"): trunk + bin/offset heads with the VQ-VAE (decoder,
    codebooks, encoder) frozen. Targets are the codes of every frame's
    chunk; loss = 5 x focal(group 0) + secondary_code_multiplier (0.5) x
    focal(other groups) (focal gamma 2) + offset_loss_multiplier x
    L1(decoder(sampled codes) + offsets at the sampled codes, target chunk).
    Codes are sampled from the predicted distribution as the official code
    does. AdamW (lr 5.5e-5, weight decay 2e-4, betas 0.9/0.999); the trunk and
    the bin head are updated during the first half of the steps, the offset
    head during all of them (the official optimizer1/optimizer2 split).
Diffusion (as real-stanford/diffusion_policy trains TransformerForDiffusion):
  epsilon prediction, DDPM forward noising with the head's
  squaredcos_cap_v2 betas (schedulers.py), timesteps uniform in
  [0, train_steps), MSE over the whole horizon; AdamW lr 1e-4, betas
  0.9/0.95, weight decay 1e-3 on Linear/Conv weights only; diffusers' cosine
  schedule with linear warmup (1000 steps, at most a tenth of the run); EMA
  weights (EMAModel: inv_gamma 1, power 0.75, max 0.9999) used for
  validation and export.

Normalisation: actions and proprioception min-max to [-1, 1] from the
training demos (Diffusion Policy's LinearNormalizer "limits", range_eps
1e-4: a constant dimension maps to 0; for actions with scale 2 / 1e-4, so
that no output moves a dimension the demonstrations held constant). At export the action
statistics become config action.scale/offset and the proprio statistics
are folded into trunk.input's weight and bias (the engine has no proprio
normalisation).

Everything random comes from seeded torch.Generators saved in state.pt, so
the same seed and data give the same losses and a resumed run continues
exactly as an uninterrupted one would."""
import argparse
import copy
import csv
import json
import math
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from . import data as D
from .checkpoint import load_policy, read_safetensors, save_policy, write_safetensors
from .model import Policy, compressed_grid, mlp_forward, tokens_per_frame
from .schedulers import squaredcos_cap_v2

STATE_VERSION = 1
ACTION_SPACES = ("ee_delta_pose", "ee_absolute_pose", "joint_position", "joint_velocity")
RANGE_EPS = 1e-4


class TrainError(Exception):
    """A training, export or parity problem; the message says what and where."""


# ---------------------------------------------------------------------------
# options

# The paper's real-robot configuration (../shared/reference/MODELS.md, and
# vqbet_real_robot_config() in common/models/src/policy_config.cpp): window 2,
# 2 views of DINOv2 ViT-S/14 16x16x384, trunk 8 layers / 8 heads / 384, VQ-BeT
# latent 512, 16 codes, 2 groups, chunk 10; Diffusion head 8 layers / 4 heads
# / 256, horizon 16, 8 executed actions (Diffusion Policy's real-robot setting).
DEFAULTS = {
    "head": "vqbet", "steps": None, "batch": 64, "lr": None, "weight_decay": None, "seed": 0,
    "frames": 2, "chunk": None, "tokens": "patches", "compress": "none", "mask": "block_causal",
    "no_proprio": False, "proprio_dim": 8, "goal": "none",
    "d_model": 384, "layers": 8, "heads": 8, "mlp_hidden": 0, "output_dim": 0,
    "val_demos": None, "val_windows": 32, "val_every": 500, "save_every": 1000,
    "device": "cpu", "threads": 0, "encoder_fingerprint": None, "skip_bad_demos": False, "lazy": "auto",
    "max_memory_gb": 16.0,
    # VQ-BeT
    "vq_groups": 2, "vq_codes": 16, "vq_latent": 512, "sequential_select": False, "vq_hidden": 1024,
    "vq_decoder_hidden": 128, "vqvae_steps": 10000, "vqvae_batch": 1024, "vqvae_lr": 1e-3,
    "offset_loss_weight": 100.0, "secondary_code_weight": 0.5, "focal_gamma": 2.0, "trunk_train_frac": 0.5,
    # Diffusion
    "dp_d_model": 256, "dp_layers": 8, "dp_heads": 4, "horizon": None, "action_start": None,
    "train_timesteps": 100, "scheduler": "ddim", "inference_steps": 10, "warmup": 1000, "ema_power": 0.75,
}
HEAD_DEFAULTS = {
    "vqbet": {"steps": 20000, "lr": 5.5e-5, "weight_decay": 2e-4, "chunk": 10},
    "diffusion": {"steps": 20000, "lr": 1e-4, "weight_decay": 1e-3, "chunk": 8},
}
# options that may differ when a run is resumed
RESUMABLE = {"steps", "vqvae_steps", "device", "threads", "val_every", "save_every", "dataset", "features", "lazy",
             "max_memory_gb", "quiet", "stop_at", "export", "policy_id", "force", "resume", "out",
             "encoder_fingerprint", "skip_bad_demos"}


def train_parser():
    ap = argparse.ArgumentParser(
        prog="pp_train.py",
        description="Train a Patch Policy checkpoint (VQ-BeT or Diffusion head) on a pp_dataset and its "
                    "precomputed features file. Subcommands: `pp_train.py export RUN_DIR --out CKPT_DIR` writes "
                    "the C++ checkpoint folder; `pp_train.py parity RUN_DIR --checkpoint CKPT_DIR "
                    "--pp-policy-run BIN` compares it with the trained model.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    a = ap.add_argument
    a("--dataset", help="DIR/dataset.hdf5 (required unless --resume)")
    a("--features", help="DIR/features_<ID>.hdf5 (required unless --resume)")
    a("--out", required=True, help="the run folder (state.pt, run.json, training.json, losses.csv/png)")
    a("--resume", action="store_true", help="continue the run in --out from its state.pt")
    a("--head", choices=["vqbet", "diffusion"])
    a("--steps", type=int, help="policy steps (VQ-BeT stage 2; default 20000)")
    a("--batch", type=int, help="windows per step (64)")
    a("--lr", type=float, help="learning rate (VQ-BeT 5.5e-5, Diffusion 1e-4)")
    a("--weight-decay", type=float, help="AdamW weight decay (VQ-BeT 2e-4, Diffusion 1e-3)")
    a("--seed", type=int, help="seed of everything random (0)")
    a("--frames", type=int, help="window T (2)")
    a("--chunk", type=int, help="action chunk W (VQ-BeT 10; Diffusion: executed actions, 8)")
    a("--tokens", choices=list(D.TOKENS), help="patches (all patch tokens) | cls | pooled (one token per view)")
    a("--compress", help="none | avg_pool:KxK | conv:k:s:C[:gelu]")
    a("--mask", choices=["block_causal", "full", "token_causal"], help="trunk attention mask (block_causal)")
    a("--no-proprio", action="store_true", default=None, help="no proprioception (proprio_dim 0)")
    a("--proprio-dim", type=int, choices=[0, 7, 8], help="8: joint_pos + gripper_width; 7: joint_pos")
    a("--goal", choices=["none", "image"], help="image: the features of the demo's last frame as an image goal")
    a("--d-model", type=int, help="trunk width (384)")
    a("--layers", type=int, help="trunk layers (8)")
    a("--heads", type=int, help="trunk heads (8)")
    a("--mlp-hidden", type=int, help="trunk MLP width (0: 4 x d_model)")
    a("--output-dim", type=int, help="trunk lm_head width (0: none)")
    a("--val-demos", type=int, help="held-out demos (default 5%%, at least 1 when there are 2 or more)")
    a("--val-windows", type=int, help="validation windows evaluated every --val-every steps (32)")
    a("--val-every", type=int, help="steps between validations (500)")
    a("--save-every", type=int, help="steps between saves of state.pt (1000)")
    a("--device", choices=["cpu", "cuda"], help="cpu | cuda")
    a("--threads", type=int, help="torch CPU threads (0: torch's default)")
    a("--encoder-fingerprint", help="refuse features whose encoder_fingerprint differs (0x + 16 hex)")
    a("--skip-bad-demos", action="store_true", default=None, help="leave bad demos out with a warning")
    a("--lazy", choices=["auto", "yes", "no"], help="read features from the file per batch (auto: above "
                                                   "--max-memory-gb)")
    a("--max-memory-gb", type=float, help="features above this size are read lazily (16)")
    a("--quiet", action="store_true", default=None, help="no progress bar")
    a("--stop-at", type=int, help="stop (saving state.pt, as if interrupted) after this many steps in all")
    a("--export", metavar="CKPT_DIR", help="export the checkpoint folder when training ends")
    a("--policy-id", help="with --export: the checkpoint's policy_id (default: the folder's name)")
    a("--force", action="store_true", default=None, help="with --export: overwrite an existing checkpoint")
    g = ap.add_argument_group("VQ-BeT")
    g.add_argument("--vq-groups", type=int, help="residual VQ groups (2)")
    g.add_argument("--vq-codes", type=int, help="codes per group (16)")
    g.add_argument("--vq-latent", type=int, help="latent width (512)")
    g.add_argument("--sequential-select", action="store_true", default=None, help="bin1/bin2 heads (2 groups)")
    g.add_argument("--vq-hidden", type=int, help="bin and offset MLP width (1024)")
    g.add_argument("--vq-decoder-hidden", type=int, help="VQ-VAE encoder/decoder MLP width (128)")
    g.add_argument("--vqvae-steps", type=int, help="stage 1 steps (10000)")
    g.add_argument("--vqvae-batch", type=int, help="stage 1 batch of action chunks (1024)")
    g.add_argument("--vqvae-lr", type=float, help="stage 1 Adam learning rate (1e-3)")
    g.add_argument("--offset-loss-weight", type=float, help="offset_loss_multiplier (100, the official kitchen "
                                                             "value for unit-scale actions)")
    g.add_argument("--secondary-code-weight", type=float, help="secondary_code_multiplier (0.5)")
    g.add_argument("--focal-gamma", type=float, help="focal loss gamma (2)")
    g.add_argument("--trunk-train-frac", type=float, help="fraction of the steps in which trunk and bin head "
                                                           "are updated (0.5, as the official)")
    g = ap.add_argument_group("Diffusion")
    g.add_argument("--dp-d-model", type=int, help="denoiser width (256)")
    g.add_argument("--dp-layers", type=int, help="denoiser layers (8)")
    g.add_argument("--dp-heads", type=int, help="denoiser heads (4)")
    g.add_argument("--horizon", type=int, help="denoised actions (max(16, T-1+chunk))")
    g.add_argument("--action-start", type=int, help="first executed action in the horizon (T-1)")
    g.add_argument("--train-timesteps", type=int, help="diffusion steps in training (100)")
    g.add_argument("--scheduler", choices=["ddim", "ddpm"], help="inference scheduler of the checkpoint (ddim)")
    g.add_argument("--inference-steps", type=int, help="denoising steps at inference (10)")
    g.add_argument("--warmup", type=int, help="LR warmup steps (1000, at most steps/10)")
    g.add_argument("--ema-power", type=float, help="EMA warmup power (0.75)")
    return ap


def resolve_options(given):
    """Fills the defaults into the explicitly given options (None = not given)."""
    o = dict(DEFAULTS)
    for k, v in given.items():
        if v is not None:
            o[k] = v
    head = o["head"]
    for k, v in HEAD_DEFAULTS[head].items():
        if given.get(k) is None:
            o[k] = v
    if o["no_proprio"]:
        o["proprio_dim"] = 0
    if o["horizon"] is None and head == "diffusion":
        o["horizon"] = max(16, o["frames"] - 1 + o["chunk"])
    if o["action_start"] is None:
        o["action_start"] = o["frames"] - 1
    for k in ("steps", "batch", "frames", "chunk", "d_model", "layers", "heads", "vqvae_batch", "train_timesteps",
              "inference_steps", "vq_groups", "vq_codes", "vq_latent", "val_windows", "val_every", "save_every"):
        if o[k] is not None and o[k] < 1:
            raise TrainError(f"--{k.replace('_', '-')}: expected a positive integer, got {o[k]}")
    if o["vqvae_steps"] < 0:
        raise TrainError(f"--vqvae-steps: expected >= 0, got {o['vqvae_steps']}")
    if not 0.0 <= o["trunk_train_frac"] <= 1.0:
        raise TrainError(f"--trunk-train-frac: expected 0..1, got {o['trunk_train_frac']}")
    return o


def parse_compress(s):
    s = (s or "none").strip()
    if s == "none":
        return {"type": "none"}
    p = s.split(":")
    if p[0] == "avg_pool" and len(p) == 2:
        m = re.fullmatch(r"(\d+)x(\d+)", p[1])
        if m:
            return {"type": "avg_pool", "grid_h": int(m.group(1)), "grid_w": int(m.group(2))}
    if p[0] == "conv" and len(p) in (4, 5) and all(x.isdigit() for x in p[1:4]):
        act = p[4] if len(p) == 5 else "none"
        if act in ("none", "gelu"):
            return {"type": "conv", "kernel": int(p[1]), "stride": int(p[2]), "channels": int(p[3]),
                    "activation": act}
    raise TrainError(f"--compress: expected none, avg_pool:KxK (e.g. avg_pool:4x4) or conv:k:s:C[:gelu] "
                     f"(e.g. conv:4:4:384), got {s!r}")


def build_config(o, meta):
    """The policy config (the C++ checkpoint format) for options o and the
    data's meta (encoder, grid, cameras, action width...). Action scale/offset
    stay 1/0 here: the trained network works on normalised actions."""
    T, W, A = o["frames"], o["chunk"], meta["action_dim"]
    if o["goal"] == "vector":
        raise TrainError("--goal vector: the dataset format has no goal vectors (use --goal image or none)")
    compress = parse_compress(o["compress"])
    if compress["type"] != "none" and o["tokens"] != "patches":
        raise TrainError(f"--compress {o['compress']}: only with --tokens patches (there is no grid with "
                         f"--tokens {o['tokens']})")
    if compress["type"] == "avg_pool" and (compress["grid_h"] > meta["grid_h"] or compress["grid_w"] > meta["grid_w"]
                                           or compress["grid_h"] < 1 or compress["grid_w"] < 1):
        raise TrainError(f"--compress {o['compress']}: expected a grid within the encoder's "
                         f"{meta['grid_h']}x{meta['grid_w']}")
    if compress["type"] == "conv" and (compress["kernel"] > min(meta["grid_h"], meta["grid_w"])
                                       or compress["kernel"] < 1 or compress["stride"] < 1
                                       or compress["channels"] < 1):
        raise TrainError(f"--compress {o['compress']}: expected 1 <= kernel <= "
                         f"{min(meta['grid_h'], meta['grid_w'])}, stride >= 1, channels >= 1")
    space = meta["action_space"]
    if space not in ACTION_SPACES:
        raise TrainError(f"{meta['dataset_path']}: attribute 'action_space': expected one of "
                         f"{', '.join(ACTION_SPACES)}, got {space!r}")
    dt = float(meta["action_dt"])
    if not 1e-4 <= dt <= 10.0:
        raise TrainError(f"{meta['dataset_path']}: attribute 'action_dt_s': expected 1e-4..10 s, got {dt}")
    if A > 64:
        raise TrainError(f"{meta['dataset_path']}: actions: expected at most 64 columns, got {A}")
    obs = {"frames": T, "views": len(meta["cameras"]), "tokens": o["tokens"], "grid_h": meta["grid_h"],
           "grid_w": meta["grid_w"], "token_dim": meta["token_dim"], "goal": o["goal"], "goal_dim": 0,
           "proprio_dim": o["proprio_dim"], "compress": compress}
    if obs["views"] > 8:
        raise TrainError(f"{meta['features_path']}: cameras: expected at most 8 views, got {obs['views']}")
    e = o["d_model"]
    if e % o["heads"]:
        raise TrainError(f"--heads {o['heads']}: expected a divisor of --d-model {e}")
    trunk = {"d_model": e, "layers": o["layers"], "heads": o["heads"], "mlp_hidden": o["mlp_hidden"] or 4 * e,
             "activation": "gelu_tanh", "eps": 1e-5, "mask": o["mask"],
             "max_positions": T * tokens_per_frame(obs), "final_norm": True, "output_dim": o["output_dim"]}
    if o["head"] == "vqbet":
        h = o["vq_hidden"]
        head = {"type": "vqbet", "groups": o["vq_groups"], "codes": o["vq_codes"], "latent": o["vq_latent"],
                "act_scale": 1.0, "sequential_select": bool(o["sequential_select"]),
                "bin_hidden": [h, h], "offset_hidden": [h, h],
                "decoder_hidden": [o["vq_decoder_hidden"], o["vq_decoder_hidden"]]}
        if o["sequential_select"]:
            if o["vq_groups"] != 2:
                raise TrainError(f"--sequential-select: expects --vq-groups 2, got {o['vq_groups']}")
            head["bin1_hidden"] = [h // 2, h // 2]
            head["bin2_hidden"] = [h // 2]
    else:
        d = o["dp_d_model"]
        if d % 2 or d % o["dp_heads"]:
            raise TrainError(f"--dp-d-model {d}: expected an even multiple of --dp-heads {o['dp_heads']}")
        if o["action_start"] + W > o["horizon"]:
            raise TrainError(f"--horizon {o['horizon']}: expected at least --action-start {o['action_start']} + "
                             f"--chunk {W}")
        if not 1 <= o["inference_steps"] <= o["train_timesteps"]:
            raise TrainError(f"--inference-steps: expected 1..{o['train_timesteps']}, got {o['inference_steps']}")
        head = {"type": "diffusion", "d_model": d, "layers": o["dp_layers"], "heads": o["dp_heads"],
                "mlp_hidden": 4 * d, "horizon": o["horizon"], "action_start": o["action_start"],
                "causal_attn": True, "cond_encoder": "mlp", "cond_obs_emb": True,
                "train_steps": o["train_timesteps"], "beta_schedule": "squaredcos_cap_v2", "prediction": "epsilon",
                "clip_sample": True, "scheduler": o["scheduler"], "inference_steps": o["inference_steps"],
                "eps": 1e-5}
    cfg = {"format": "patch_policy", "format_version": 1, "policy_id": "training", "pp_random_weights": False,
           "encoder": {"id": meta["encoder_id"], "fingerprint": meta["encoder_fingerprint"]},
           "observation": obs,
           "action": {"dim": A, "chunk": W, "dt": dt, "space": space, "scale": [1.0] * A, "offset": [0.0] * A},
           "trunk": trunk, "head": head}
    try:
        Policy(copy.deepcopy(cfg))
    except (ValueError, KeyError) as e:
        raise TrainError(f"invalid policy configuration: {e}") from None
    return cfg


# ---------------------------------------------------------------------------
# normalisation


def limits_normalizer(x, pin_constant=False):
    """Diffusion Policy's LinearNormalizer 'limits' fit to [-1, 1] over rows of x.
    A constant dimension (range < RANGE_EPS) maps to 0 with scale 1, as DP does;
    with pin_constant (actions) its scale is 2 / RANGE_EPS instead, so any
    output in [-1, 1] un-normalises to within RANGE_EPS / 2 of the constant:
    a dimension the demonstrations never varied (a gripper that stays
    closed, a fixed yaw) cannot be varied by an undertrained head."""
    x = np.asarray(x, dtype=np.float64)
    lo, hi = x.min(axis=0), x.max(axis=0)
    rng = hi - lo
    ignore = rng < RANGE_EPS
    if pin_constant:
        scale = np.where(ignore, 2.0 / RANGE_EPS, 2.0 / np.where(ignore, 1.0, rng))
        offset = np.where(ignore, -scale * (lo + hi) / 2, -1.0 - scale * lo)
        return {"min": lo.tolist(), "max": hi.tolist(), "scale": scale.tolist(), "offset": offset.tolist(),
                "pinned": ignore.tolist()}
    rng = np.where(ignore, 2.0, rng)
    scale = 2.0 / rng
    offset = np.where(ignore, -lo, -1.0 - scale * lo)
    return {"min": lo.tolist(), "max": hi.tolist(), "scale": scale.tolist(), "offset": offset.tolist()}


class Norm:
    def __init__(self, stats, device="cpu"):
        self.stats = stats
        self.a_scale = torch.tensor(stats["action"]["scale"], dtype=torch.float32, device=device)
        self.a_offset = torch.tensor(stats["action"]["offset"], dtype=torch.float32, device=device)
        p = stats.get("proprio")
        self.p_scale = torch.tensor(p["scale"], dtype=torch.float32, device=device) if p else None
        self.p_offset = torch.tensor(p["offset"], dtype=torch.float32, device=device) if p else None

    def actions(self, a):
        return a * self.a_scale + self.a_offset

    def unactions(self, n):
        return (n - self.a_offset) / self.a_scale

    def proprio(self, p):
        if self.p_scale is None or p is None:
            return None
        return p * self.p_scale + self.p_offset


def fit_norm(data, demo_ids, proprio_dim):
    acts = np.concatenate([data.demos[k].actions for k in demo_ids])
    stats = {"action": limits_normalizer(acts, pin_constant=True),
             "method": "min-max to [-1, 1] (Diffusion Policy LinearNormalizer 'limits', range_eps 1e-4; constant "
                       "action dimensions pinned: scale 2 / 1e-4); normalized = x * scale + offset"}
    if proprio_dim:
        prop = np.concatenate([data.demos[k].proprio[:, :proprio_dim] for k in demo_ids])
        stats["proprio"] = limits_normalizer(prop)
        stats["proprio"]["columns"] = (["joint_pos"] * 7 + ["gripper_width"])[:proprio_dim]
    return stats


# ---------------------------------------------------------------------------
# initialisation


def sincos_1d(pos, n):
    half = n // 2
    omega = 1.0 / 10000.0 ** (np.arange(half, dtype=np.float64) / max(half, 1))
    a = np.asarray(pos, dtype=np.float64)[:, None] * omega[None, :]
    return np.concatenate([np.sin(a), np.cos(a)], axis=1)


def sincos_pos_embed(cfg):
    """[max_positions, d_model]: sin-cos codes of (row, column) in the view's
    (compressed) patch grid, the view and the frame of each token of the
    flattened T x P sequence, each in its own quarter of the channels (MAE's
    2-D sin-cos plus a view and a temporal part). Tokens of cls/pooled
    windows have row = column = 0."""
    obs, t = cfg["observation"], cfg["trunk"]
    e, T = t["d_model"], obs["frames"]
    gh, gw = compressed_grid(obs) if obs.get("tokens", "patches") == "patches" else (1, 1)
    per_view = gh * gw
    P = tokens_per_frame(obs)
    n = np.arange(T * P)
    f, v, rc = n // P, (n % P) // per_view, n % per_view
    r, c = rc // gw, rc % gw
    q = (e // 8) * 2
    out = np.zeros((t["max_positions"], e), dtype=np.float64)
    if q == 0:
        raise TrainError(f"--d-model {e}: expected at least 8 (the sin-cos position code needs 2 channels per part)")
    for j, pos in enumerate((r, c, v, f)):
        out[: T * P, j * q:(j + 1) * q] = sincos_1d(pos, q)
    return torch.tensor(out, dtype=torch.float32)


def init_policy(policy, cfg):
    """nanoGPT init of the trunk (VQ-BeT's GPT: Linear N(0, 0.02), residual
    projections N(0, 0.02/sqrt(2 layers)), zero biases) with the sin-cos
    position code; Diffusion Policy's init of the denoiser (Linear N(0, 0.02),
    zero biases, position embeddings N(0, 0.02)); VQ-BeT's decoder
    orthogonal. Uses the global torch RNG (seeded by the caller)."""
    L = cfg["trunk"]["layers"]
    with torch.no_grad():
        for name, m in policy.trunk.named_modules():
            if isinstance(m, nn.Linear):
                std = 0.02 / math.sqrt(2 * L) if name.endswith("c_proj") else 0.02
                nn.init.normal_(m.weight, 0.0, std)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        policy.trunk.pos_embed.copy_(sincos_pos_embed(cfg))
        h = policy.head
        if cfg["head"]["type"] == "diffusion":
            for m in h.modules():
                if isinstance(m, nn.Linear):
                    nn.init.normal_(m.weight, 0.0, 0.02)
                    nn.init.zeros_(m.bias)
            nn.init.normal_(h.pos_emb, 0.0, 0.02)
            nn.init.normal_(h.time_pos_emb, 0.0, 0.02)
        else:
            for m in h.decoder:
                nn.init.orthogonal_(m.weight)
                nn.init.zeros_(m.bias)
            nn.init.kaiming_uniform_(h.codebooks.view(-1, h.latent))


# ---------------------------------------------------------------------------
# VQ-VAE (stage 1)


class VqVae(nn.Module):
    """Encoder MLP + residual VQ with EMA codebooks. The codebooks and the
    decoder are the policy head's (head.codebooks, head.decoder)."""

    def __init__(self, head, hidden, decay=0.8, eps=1e-5):
        super().__init__()
        self.G, self.C, self.L = head.G, head.C, head.latent
        self.inp = head.W * head.A
        self.encoder = nn.ModuleList([nn.Linear(self.inp, hidden), nn.Linear(hidden, hidden),
                                      nn.Linear(hidden, self.L)])
        with torch.no_grad():
            for m in self.encoder:
                nn.init.orthogonal_(m.weight)
                nn.init.zeros_(m.bias)
        self.decay, self.eps = decay, eps
        self.register_buffer("cluster_size", torch.zeros(self.G, self.C))
        self.register_buffer("embed_avg", head.codebooks.detach().clone())

    def encode(self, x):
        return mlp_forward(self.encoder, x)

    def quantize(self, z, codebooks, update):
        """Residual VQ of z [N, L]: (straight-through sum, codes [N, G],
        summed commitment loss). update: EMA codebook update (in place)."""
        residual, out, codes, commit = z, torch.zeros_like(z), [], z.new_zeros(())
        for g in range(self.G):
            e = codebooks[g].detach()
            r = residual.detach()
            dist = (r * r).sum(1, keepdim=True) - 2.0 * r @ e.t() + (e * e).sum(1)[None, :]
            idx = dist.argmin(dim=1)
            q = e[idx]
            if update:
                onehot = F.one_hot(idx, self.C).to(r.dtype)
                self.cluster_size[g].mul_(self.decay).add_(onehot.sum(0), alpha=1 - self.decay)
                self.embed_avg[g].mul_(self.decay).add_(onehot.t() @ r, alpha=1 - self.decay)
                n = self.cluster_size[g].sum()
                cs = (self.cluster_size[g] + self.eps) / (n + self.C * self.eps) * n
                codebooks.data[g].copy_(self.embed_avg[g] / cs[:, None])
            commit = commit + F.mse_loss(q, residual)
            q_st = residual + (q - residual).detach()
            out = out + q_st
            residual = residual - q_st.detach()
            codes.append(idx)
        return out, torch.stack(codes, dim=1), commit

    @torch.no_grad()
    def codes(self, x, codebooks):
        return self.quantize(self.encode(x), codebooks, update=False)[1]


def focal_loss(logits, target, gamma):
    logp = F.log_softmax(logits, dim=-1).gather(1, target[:, None])[:, 0]
    return (-((1 - logp.exp()) ** gamma) * logp).mean()


# ---------------------------------------------------------------------------
# optimisation helpers


def decay_groups(modules, wd):
    """AdamW groups: weight decay on Linear/Conv weights only (nanoGPT's and
    Diffusion Policy's get_optim_groups)."""
    decay, no_decay, seen = [], [], set()
    for mod in modules:
        for m in mod.modules():
            for pn, p in m.named_parameters(recurse=False):
                if id(p) in seen or not p.requires_grad:
                    continue
                seen.add(id(p))
                if pn == "weight" and isinstance(m, (nn.Linear, nn.Conv2d)):
                    decay.append(p)
                else:
                    no_decay.append(p)
    groups = []
    if decay:
        groups.append({"params": decay, "weight_decay": wd})
    if no_decay:
        groups.append({"params": no_decay, "weight_decay": 0.0})
    return groups


def cosine_lambda(step, warmup, total):
    """diffusers get_cosine_schedule_with_warmup (num_cycles 0.5)."""
    if step < warmup:
        return step / max(1, warmup)
    progress = (step - warmup) / max(1, total - warmup)
    return max(0.0, 0.5 * (1.0 + math.cos(math.pi * progress)))


class Ema:
    """Diffusion Policy's EMAModel (update_after_step 0, inv_gamma 1, min 0,
    max 0.9999)."""

    def __init__(self, model, power=0.75, max_value=0.9999):
        self.model = copy.deepcopy(model).eval()
        self.model.requires_grad_(False)
        self.power, self.max_value = power, max_value
        self.optimization_step = 0

    def decay(self, opt_step):
        step = max(0, opt_step - 1)
        if step <= 0:
            return 0.0
        return max(0.0, min(1 - (1 + step) ** -self.power, self.max_value))

    @torch.no_grad()
    def step(self, model):
        d = self.decay(self.optimization_step)
        for p, e in zip(model.parameters(), self.model.parameters()):
            if not p.requires_grad:
                e.copy_(p)
            else:
                e.mul_(d).add_(p.detach(), alpha=1 - d)
        self.optimization_step += 1


class EpochSampler:
    """Shuffled epochs of row indices, resumable (the permutation and the
    position are saved)."""

    def __init__(self, n, gen):
        self.n, self.gen = n, gen
        self.perm, self.pos = None, 0

    def next(self, b):
        out = []
        while len(out) < b:
            if self.perm is None or self.pos >= self.n:
                self.perm = torch.randperm(self.n, generator=self.gen)
                self.pos = 0
            take = min(b - len(out), self.n - self.pos)
            out.extend(self.perm[self.pos:self.pos + take].tolist())
            self.pos += take
        return out

    def state(self):
        return {"perm": self.perm, "pos": self.pos}

    def load(self, s):
        self.perm, self.pos = s["perm"], s["pos"]


# ---------------------------------------------------------------------------
# the run


def _atomic_torch_save(obj, path):
    tmp = path + ".tmp"
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _atomic_json(obj, path):
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


def _torch_load(path):
    kw = {"map_location": "cpu"}
    try:
        return torch.load(path, weights_only=False, **kw)
    except TypeError:
        return torch.load(path, **kw)


def split_demos(names, k, seed):
    n = len(names)
    if k is None:
        k = 0 if n < 2 else max(1, int(round(0.05 * n)))
    if not 0 <= k < n:
        raise TrainError(f"--val-demos {k}: expected 0..{n - 1} (the dataset has {n} usable demos)")
    perm = np.random.default_rng(seed).permutation(n)
    val = sorted(perm[:k].tolist())
    train = sorted(perm[k:].tolist())
    return train, val


def load_data(o, run=None, log=print):
    lazy = {"auto": None, "yes": True, "no": False}[o.get("lazy", "auto") or "auto"]
    expected, source = o.get("encoder_fingerprint"), "--encoder-fingerprint"
    if run is not None:
        if expected is not None and D._norm_fingerprint(expected, source) != run["encoder"]["fingerprint"]:
            raise TrainError(f"--encoder-fingerprint {expected}: the run being resumed was trained on "
                             f"{run['encoder']['fingerprint']} ({run['encoder']['id']})")
        expected, source = run["encoder"]["fingerprint"], "the run being resumed, " + run["_path"]
    demos = None
    if run is not None:
        demos = sorted(run["split"]["train"] + run["split"]["val"], key=lambda s: int(s.split("_")[1]))
    data = D.load(o["dataset"], o["features"], tokens=o["tokens"], proprio_dim=o["proprio_dim"],
                  expected_fingerprint=expected, fingerprint_source=source,
                  skip_bad_demos=bool(o.get("skip_bad_demos")) and run is None, lazy=lazy,
                  max_memory_gb=o.get("max_memory_gb", 16.0), demos=demos)
    if run is not None and data.dataset_id != run["dataset_id"]:
        raise TrainError(f"{data.dataset_path}: pp_dataset_id {data.dataset_id!r} differs from the run's "
                         f"{run['dataset_id']!r} ({run['_path']})")
    for w in data.warnings:
        log(f"warning: {w}")
    return data


def data_meta(data):
    return {"dataset_path": data.dataset_path, "features_path": data.features_path, "dataset_id": data.dataset_id,
            "encoder_id": data.encoder_id, "encoder_fingerprint": data.encoder_fingerprint,
            "model_type": data.model_type, "cameras": data.cameras, "grid_h": data.grid_h, "grid_w": data.grid_w,
            "token_dim": data.token_dim, "has_cls": data.has_cls, "action_dim": data.action_dim,
            "action_space": data.action_space, "action_dt": data.action_dt}


class Trainer:
    def __init__(self, o, run_dir, data, run, state=None, log=print):
        self.o, self.run_dir, self.data, self.run, self.log = o, run_dir, data, run, log
        self.cfg = run["config"]
        self.kind = self.cfg["head"]["type"]
        self.device = torch.device(o["device"])
        self.T = self.cfg["observation"]["frames"]
        self.W = self.cfg["action"]["chunk"]
        self.pd = self.cfg["observation"]["proprio_dim"]
        self.goal = self.cfg["observation"]["goal"]
        names = [d.name for d in data.demos]
        self.train_ids = [names.index(n) for n in run["split"]["train"]]
        self.val_ids = [names.index(n) for n in run["split"]["val"]]
        H = self.cfg["head"]["horizon"] if self.kind == "diffusion" else 0
        self.train_w = D.Windows(data, self.train_ids, self.T, vq_chunk=self.W if self.kind == "vqbet" else 0,
                                 horizon=H, goal=self.goal)
        self.val_w = D.Windows(data, self.val_ids, self.T, vq_chunk=self.W if self.kind == "vqbet" else 0,
                               horizon=H, goal=self.goal) if self.val_ids else None
        self.norm = Norm(run["norm"], self.device)
        seed = run["seed"]
        torch.manual_seed(seed)
        self.policy = Policy(copy.deepcopy(self.cfg))
        init_policy(self.policy, self.cfg)
        self.policy.to(self.device)
        self.g_data = torch.Generator().manual_seed(seed * 1000003 + 1)
        self.g_model = torch.Generator().manual_seed(seed * 1000003 + 2)
        self.sampler = EpochSampler(len(self.train_w), self.g_data)
        self.history = []
        self.stage = "vqvae" if self.kind == "vqbet" and o["vqvae_steps"] > 0 else "policy"
        self.step = 0  # within the stage
        self.vq_done = 0
        self.code_tables = None
        self.ema = None
        if self.kind == "vqbet":
            self.vqvae = VqVae(self.policy.head, o["vq_decoder_hidden"]).to(self.device)
            self.vq_opt = torch.optim.Adam(list(self.vqvae.encoder.parameters())
                                           + list(self.policy.head.decoder.parameters()),
                                           lr=o["vqvae_lr"], weight_decay=1e-4)
            self.vq_chunks = self._chunks(self.train_ids)
            self.vq_sampler = EpochSampler(len(self.vq_chunks), self.g_data)
            h = self.policy.head
            bins = [h.bin1, h.bin2] if h.sequential else [h.bin]
            betas = (0.9, 0.999)
            self.opt1 = torch.optim.AdamW(decay_groups([self.policy.trunk] + bins, o["weight_decay"]), lr=o["lr"],
                                          betas=betas)
            self.opt2 = torch.optim.AdamW(decay_groups([h.offset], o["weight_decay"]), lr=o["lr"], betas=betas)
        else:
            self.opt = torch.optim.AdamW(decay_groups([self.policy], o["weight_decay"]), lr=o["lr"],
                                         betas=(0.9, 0.95))
            self.ema = Ema(self.policy, power=o["ema_power"])
            h = self.cfg["head"]
            self.alphas_cumprod = torch.cumprod(1.0 - squaredcos_cap_v2(h["train_steps"]), dim=0)
        self.val_rows = None
        if self.val_w is not None and len(self.val_w):
            rng = np.random.default_rng(seed + 7)
            k = min(o["val_windows"], len(self.val_w))
            self.val_rows = sorted(rng.choice(len(self.val_w), size=k, replace=False).tolist())
        if state is not None:
            self.load_state(state)
        if self.kind == "vqbet" and self.stage == "policy" and self.code_tables is None:
            self.code_tables = self._code_tables()
        self.freeze_vqvae(self.stage == "policy")

    # -- helpers -------------------------------------------------------------
    def _chunks(self, ids):
        rows = []
        for k in ids:
            d = self.data.demos[k]
            idx = np.clip(np.arange(d.n)[:, None] + np.arange(self.W)[None, :], 0, d.n - 1)
            rows.append(d.actions[idx].reshape(d.n, -1))
        x = torch.tensor(np.concatenate(rows), dtype=torch.float32)
        A = self.cfg["action"]["dim"]
        return self.norm.actions(x.view(-1, self.W, A).to(self.device)).reshape(x.shape[0], -1)

    def _code_tables(self):
        tables = {}
        for k in sorted(set(self.train_ids + self.val_ids)):
            x = self._chunks([k])
            tables[k] = self.vqvae.codes(x / self.policy.head.act_scale, self.policy.head.codebooks).cpu()
        return tables

    def code_usage(self):
        """Per group: codes used by the training chunks, and the norms of the
        used / unused codebook rows."""
        if self.code_tables is None:
            return None
        codes = torch.cat([self.code_tables[k] for k in self.train_ids])
        cb = self.policy.head.codebooks.detach().cpu()
        out = []
        for g in range(cb.shape[0]):
            used = torch.unique(codes[:, g])
            mask = torch.zeros(cb.shape[1], dtype=torch.bool)
            mask[used] = True
            norms = cb[g].norm(dim=1)
            out.append({"used": int(mask.sum()), "of": int(cb.shape[1]),
                        "max_norm_used": float(norms[mask].max()),
                        "max_norm_unused": float(norms[~mask].max()) if (~mask).any() else 0.0})
        return out

    def report_codes(self):
        use = self.code_usage()
        self.log("VQ-VAE codes used by the training chunks: "
                 + ", ".join(f"group {g} {u['used']}/{u['of']}" for g, u in enumerate(use)))
        for g, u in enumerate(use):
            if u["max_norm_unused"] > 10 * max(u["max_norm_used"], 1e-6):
                self.log(f"warning: group {g}: unused codes have norms up to {u['max_norm_unused']:.3g} (used: "
                         f"{u['max_norm_used']:.3g}); the EMA has not settled them yet: more --vqvae-steps?")

    def freeze_vqvae(self, frozen):
        if self.kind != "vqbet":
            return
        h = self.policy.head
        h.codebooks.requires_grad_(False)
        for p in list(h.decoder.parameters()):
            p.requires_grad_(not frozen)
        for p in self.vqvae.encoder.parameters():
            p.requires_grad_(not frozen)

    def to_dev(self, b):
        dev = self.device
        out = {"features": torch.from_numpy(b["features"]).to(dev),
               "proprio": torch.from_numpy(b["proprio"][..., :self.pd]).to(dev) if self.pd else None,
               "valid": torch.from_numpy(b["valid"]).to(dev)}
        out["proprio_n"] = self.norm.proprio(out["proprio"])
        out["goal"] = torch.from_numpy(b["goal"]).to(dev) if "goal" in b else None
        if "vq_actions" in b:
            out["vq_actions"] = self.norm.actions(torch.from_numpy(b["vq_actions"]).to(dev))
            items = b["items"]
            T = self.T
            codes = np.zeros((len(items), T, self.policy.head.G), dtype=np.int64)
            if self.code_tables is not None:
                for j, (k, i) in enumerate(items):
                    tab = self.code_tables[int(k)]
                    for t in range(T):
                        s = int(i) - T + 1 + t
                        if s >= 0:
                            codes[j, t] = tab[s].numpy()
            out["codes"] = torch.from_numpy(codes).to(dev)
        if "dp_actions" in b:
            out["dp_actions"] = self.norm.actions(torch.from_numpy(b["dp_actions"]).to(dev))
        return out

    def lr_factor(self, step):
        if self.kind == "diffusion":
            total = self.o["steps"]
            warm = min(self.o["warmup"], total // 10)
            return cosine_lambda(step, warm, total)
        return 1.0

    # -- losses ----------------------------------------------------------------
    def vqvae_loss(self, x, update):
        vq = self.vqvae
        h = self.policy.head
        z = vq.encode(x / h.act_scale)
        zq, _, commit = vq.quantize(z, h.codebooks, update)
        rec = mlp_forward(h.decoder, zq)
        recon = (x / h.act_scale - rec).abs().mean()
        return recon + 5.0 * commit, {"recon": recon.item(), "commit": commit.item()}

    def vqbet_loss(self, b, gen, train_trunk=True, metrics=False):
        o, h, T, W = self.o, self.policy.head, self.T, self.W
        B = b["features"].shape[0]
        with torch.set_grad_enabled(train_trunk and torch.is_grad_enabled()):
            out = self.policy.trunk(b["features"], b["goal"], b["proprio_n"])
            R = self.policy.trunk.readout(out, T)
        valid = b["valid"].clone()
        if self.cfg["trunk"]["mask"] == "full":  # earlier frames see later ones: only the newest frame
            valid[:, :-1] = False
        sel = valid.reshape(-1)
        r = R.reshape(B * T, -1)[sel]
        A = self.cfg["action"]["dim"]
        target = b["vq_actions"].unfold(1, W, 1).permute(0, 1, 3, 2)  # [B, T, W, A]
        target = target.reshape(B * T, W * A)[sel]
        codes = b["codes"].reshape(B * T, -1)[sel]
        n = r.shape[0]
        with torch.set_grad_enabled(train_trunk and torch.is_grad_enabled()):
            if h.sequential:
                l1 = mlp_forward(h.bin1, r)
                l2 = mlp_forward(h.bin2, torch.cat([r, F.one_hot(codes[:, 0], h.C).to(r.dtype)], dim=1))
                logits = torch.stack([l1, l2], dim=1)
            else:
                logits = mlp_forward(h.bin, r).view(n, h.G, h.C)
            weights = [5.0] + [o["secondary_code_weight"]] * (h.G - 1)
            focal = sum(w * focal_loss(logits[:, g], codes[:, g], o["focal_gamma"]) for g, w in enumerate(weights))
        with torch.no_grad():
            if h.sequential:
                s1 = torch.multinomial(torch.softmax(logits[:, 0].detach().float().cpu(), -1), 1, generator=gen)[:, 0]
                s1 = s1.to(r.device)
                l2s = mlp_forward(h.bin2, torch.cat([r.detach(), F.one_hot(s1, h.C).to(r.dtype)], dim=1))
                s2 = torch.multinomial(torch.softmax(l2s.float().cpu(), -1), 1, generator=gen)[:, 0].to(r.device)
                sampled = torch.stack([s1, s2], dim=1)
            else:
                p = torch.softmax(logits.detach().float().cpu(), -1).reshape(n * h.G, h.C)
                sampled = torch.multinomial(p, 1, generator=gen)[:, 0].view(n, h.G).to(r.device)
        offsets = mlp_forward(h.offset, r).view(n, h.G, h.C, W * A)
        rows = torch.arange(n, device=r.device)[:, None]
        groups = torch.arange(h.G, device=r.device)[None, :]

        def decode(cs):
            with torch.no_grad():
                return mlp_forward(h.decoder, h.codebooks[groups, cs].sum(dim=1)) * h.act_scale

        pred = decode(sampled) + offsets[rows, groups, sampled].sum(dim=1)
        offset_loss = (pred - target).abs().mean()
        loss = focal + o["offset_loss_weight"] * offset_loss
        parts = {"focal": focal.item(), "offset": offset_loss.item()}
        if metrics:  # argmax codes, newest frame
            with torch.no_grad():
                am = logits.argmax(-1)
                if h.sequential:
                    l2a = mlp_forward(h.bin2, torch.cat([r, F.one_hot(am[:, 0], h.C).to(r.dtype)], dim=1))
                    am = torch.stack([am[:, 0], l2a.argmax(-1)], dim=1)
                pa = decode(am) + offsets[rows, groups, am].sum(dim=1)
                newest = torch.zeros_like(valid)
                newest[:, -1] = True
                keep = newest.reshape(-1)[sel]
                parts["action_mse"] = F.mse_loss(pa[keep], target[keep]).item()
        return loss, parts

    def diffusion_loss(self, model, b, gen):
        h = model.head
        x0 = b["dp_actions"]
        B = x0.shape[0]
        ts = torch.randint(0, self.cfg["head"]["train_steps"], (B,), generator=gen)
        noise = torch.randn(x0.shape, generator=gen).to(x0.device)
        ab = self.alphas_cumprod[ts].to(x0.device)
        noisy = ab.sqrt()[:, None, None] * x0 + (1 - ab).sqrt()[:, None, None] * noise
        out = model.trunk(b["features"], b["goal"], b["proprio_n"])
        pred = h.denoise(noisy, ts.to(x0.device), h.memory(out))
        loss = F.mse_loss(pred, noise)
        return loss, {}

    @torch.no_grad()
    def validate(self):
        if self.val_rows is None:
            return None
        gen = torch.Generator().manual_seed(self.run["seed"] + 99)
        b = self.to_dev(self.val_w.batch(self.val_rows))
        if self.stage == "vqvae":
            rows = []
            for k in self.val_ids:
                rows.append(self._chunks([k]))
            loss, parts = self.vqvae_loss(torch.cat(rows), update=False)
            return {"val_loss": loss.item()}
        if self.kind == "vqbet":
            loss, parts = self.vqbet_loss(b, gen, train_trunk=False, metrics=True)
            return {"val_loss": loss.item(), "val_action_mse": parts["action_mse"]}
        model = self.ema.model
        loss, _ = self.diffusion_loss(model, b, gen)
        # the executed chunk by the checkpoint's scheduler, fixed noise
        h = self.cfg["head"]
        steps = h["inference_steps"]
        noise = torch.randn((b["features"].shape[0], 1 + steps, h["horizon"], self.cfg["action"]["dim"]),
                            generator=gen)
        pred = model.predict(b["features"], b["goal"], b["proprio_n"], noise=noise)["actions"]
        s = h["action_start"]
        tgt = b["dp_actions"][:, s:s + self.W]
        return {"val_loss": loss.item(), "val_action_mse": F.mse_loss(pred, tgt).item()}

    # -- state -------------------------------------------------------------------
    def state(self):
        s = {"version": STATE_VERSION, "stage": self.stage, "step": self.step, "vq_done": self.vq_done,
             "policy": self.policy.state_dict(), "g_data": self.g_data.get_state(),
             "g_model": self.g_model.get_state(), "sampler": self.sampler.state(), "history": self.history}
        if self.kind == "vqbet":
            s.update({"vqvae": self.vqvae.state_dict(), "vq_opt": self.vq_opt.state_dict(),
                      "vq_sampler": self.vq_sampler.state(), "opt1": self.opt1.state_dict(),
                      "opt2": self.opt2.state_dict(), "code_tables": self.code_tables})
        else:
            s.update({"opt": self.opt.state_dict(), "ema": self.ema.model.state_dict(),
                      "ema_step": self.ema.optimization_step})
        return s

    def load_state(self, s):
        if s.get("version") != STATE_VERSION:
            raise TrainError(f"{self.run_dir}/state.pt: version {s.get('version')} (expected {STATE_VERSION})")
        self.stage, self.step, self.vq_done = s["stage"], s["step"], s["vq_done"]
        self.policy.load_state_dict(s["policy"])
        self.g_data.set_state(s["g_data"])
        self.g_model.set_state(s["g_model"])
        self.sampler.load(s["sampler"])
        self.history = s["history"]
        if self.kind == "vqbet":
            self.vqvae.load_state_dict(s["vqvae"])
            self.vq_opt.load_state_dict(s["vq_opt"])
            self.vq_sampler.load(s["vq_sampler"])
            self.opt1.load_state_dict(s["opt1"])
            self.opt2.load_state_dict(s["opt2"])
            self.code_tables = s["code_tables"]
        else:
            self.opt.load_state_dict(s["opt"])
            self.ema.model.load_state_dict(s["ema"])
            self.ema.optimization_step = s["ema_step"]

    def save(self):
        _atomic_torch_save(self.state(), os.path.join(self.run_dir, "state.pt"))
        write_losses(self.run_dir, self.history)
        self.write_training_json()

    def global_step(self):
        """Steps done in all stages."""
        return self.step if self.stage == "vqvae" else self.vq_done + self.step

    # -- loops -------------------------------------------------------------------
    def fit(self, stop_at=None, quiet=False):
        """Runs to the end (or to stop_at global steps). Returns True when done."""
        try:
            from tqdm import tqdm
        except ImportError:  # pragma: no cover
            tqdm = None
        o = self.o
        if self.kind == "vqbet" and self.stage == "vqvae":
            total = o["vqvae_steps"]
            if not self._loop("vqvae", total, stop_at, quiet, tqdm):
                return False
            self.vq_done = total
            self.stage, self.step = "policy", 0
            self.code_tables = self._code_tables()
            self.freeze_vqvae(True)
            self.report_codes()
            self.save()
        return self._loop("policy", o["steps"], stop_at, quiet, tqdm)

    def _loop(self, stage, total, stop_at, quiet, tqdm):
        o = self.o
        bar = None
        if tqdm is not None and not quiet and self.step < total:
            bar = tqdm(total=total, initial=self.step, desc=f"{self.kind} {stage}", dynamic_ncols=True,
                       file=sys.stderr)
        try:
            while self.step < total:
                if stop_at is not None and self.global_step() >= stop_at:
                    self.save()
                    return False
                rec = self.train_step(stage, total)
                self.step += 1
                if self.val_rows is not None and (self.step % o["val_every"] == 0 or self.step == total):
                    rec.update(self.validate())
                self.history.append(rec)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{rec['loss']:.4g}", refresh=False)
                if self.step % o["save_every"] == 0 or self.step == total:
                    self.save()
        except KeyboardInterrupt:
            if bar is not None:
                bar.close()
            self.save()
            raise
        if bar is not None:
            bar.close()
        return True

    def train_step(self, stage, total):
        o = self.o
        self.policy.train()
        if stage == "vqvae":
            rows = self.vq_sampler.next(min(o["vqvae_batch"], len(self.vq_chunks)))
            x = self.vq_chunks[torch.tensor(rows, device=self.vq_chunks.device)]
            loss, parts = self.vqvae_loss(x, update=True)
            self.vq_opt.zero_grad(set_to_none=True)
            loss.backward()
            self.vq_opt.step()
            return {"step": self.step + 1, "stage": "vqvae",
                    "loss": loss.item(), "lr": o["vqvae_lr"], **parts}
        b = self.to_dev(self.train_w.batch(self.sampler.next(o["batch"])))
        if self.kind == "vqbet":
            train_trunk = self.step < o["trunk_train_frac"] * total
            loss, parts = self.vqbet_loss(b, self.g_model, train_trunk=train_trunk)
            self.opt1.zero_grad(set_to_none=True)
            self.opt2.zero_grad(set_to_none=True)
            loss.backward()
            if train_trunk:
                self.opt1.step()
            self.opt2.step()
            lr = o["lr"]
        else:
            lr = o["lr"] * self.lr_factor(self.step)
            for g in self.opt.param_groups:
                g["lr"] = lr
            loss, parts = self.diffusion_loss(self.policy, b, self.g_model)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            self.ema.step(self.policy)
        if not math.isfinite(loss.item()):
            raise TrainError(f"step {self.step + 1}: the loss is not finite ({loss.item()}); lower --lr?")
        return {"step": self.step + 1, "stage": "policy", "loss": loss.item(), "lr": lr, **parts}

    # -- outputs ----------------------------------------------------------------
    def final_losses(self):
        out = {}
        for stage in ("vqvae", "policy"):
            h = [r for r in self.history if r["stage"] == stage]
            if not h:
                continue
            last = h[-min(50, len(h)):]
            d = {"steps": len(h), "train_loss_last50": float(np.mean([r["loss"] for r in last]))}
            for k in ("focal", "offset", "recon", "commit"):
                if k in last[-1]:
                    d[f"train_{k}_last50"] = float(np.mean([r[k] for r in last]))
            vals = [r for r in h if "val_loss" in r]
            if vals:
                d["val_loss"] = vals[-1]["val_loss"]
                if "val_action_mse" in vals[-1]:
                    d["val_action_mse"] = vals[-1]["val_action_mse"]
                d["val_step"] = vals[-1]["step"]
            out[stage] = d
        return out

    def write_training_json(self):
        run = self.run
        done = self.stage == "policy" and self.step >= self.o["steps"]
        t = {"format": "patch_policy_training", "format_version": 1,
             "head": self.kind, "finished": done,
             "stage": self.stage, "steps_done": {"vqvae": self.vq_done if self.stage == "policy" else self.step,
                                                 "policy": self.step if self.stage == "policy" else 0}
             if self.kind == "vqbet" else {"policy": self.step},
             "steps_planned": {"vqvae": self.o["vqvae_steps"], "policy": self.o["steps"]}
             if self.kind == "vqbet" else {"policy": self.o["steps"]},
             "seed": run["seed"], "command_lines": run["command_lines"],
             "dataset": {"path": self.data.dataset_path, "id": run["dataset_id"]},
             "features": {"path": self.data.features_path},
             "encoder": run["encoder"], "cameras": run["cameras"], "tokens": self.cfg["observation"]["tokens"],
             "split": run["split"], "normalization": run["norm"], "options": run["options"],
             "final_losses": self.final_losses(), "skipped_demos": run.get("skipped", []),
             "vqvae_code_usage": self.code_usage() if self.kind == "vqbet" else None,
             "weights_exported": "ema" if self.kind == "diffusion" else "trained",
             "torch": torch.__version__, "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        _atomic_json(t, os.path.join(self.run_dir, "training.json"))


def write_losses(run_dir, history):
    cols = ["step", "stage", "loss", "focal", "offset", "recon", "commit", "lr", "val_loss", "val_action_mse"]
    tmp = os.path.join(run_dir, "losses.csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in history:
            w.writerow(["" if r.get(c) is None else (f"{r[c]:.8g}" if isinstance(r[c], float) else r[c])
                        for c in cols])
    os.replace(tmp, os.path.join(run_dir, "losses.csv"))
    try:
        plot_losses(run_dir, history)
    except Exception as e:  # noqa: BLE001 - a missing plot must not stop training
        print(f"warning: losses.png not written: {type(e).__name__}: {e}", file=sys.stderr)


def plot_losses(run_dir, history):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    stages = [s for s in ("vqvae", "policy") if any(r["stage"] == s for r in history)]
    if not stages:
        return
    fig, axes = plt.subplots(1, len(stages), figsize=(6 * len(stages), 4), squeeze=False)
    for ax, stage in zip(axes[0], stages):
        h = [r for r in history if r["stage"] == stage]
        x = np.array([r["step"] for r in h])
        y = np.array([r["loss"] for r in h])
        ax.plot(x, y, color="tab:blue", alpha=0.3, lw=0.8, label="train")
        if len(y) >= 10:
            k = max(5, len(y) // 50)
            sm = np.convolve(y, np.ones(k) / k, mode="valid")
            ax.plot(x[k - 1:], sm, color="tab:blue", lw=1.5, label=f"train (mean of {k})")
        v = [(r["step"], r["val_loss"]) for r in h if "val_loss" in r]
        if v:
            ax.plot([a for a, _ in v], [b for _, b in v], "o-", color="tab:orange", ms=3, label="validation")
        ax.set_title(f"{stage}")
        ax.set_xlabel("step")
        ax.set_ylabel("loss")
        if np.all(y > 0):
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    tmp = os.path.join(run_dir, "losses.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, os.path.join(run_dir, "losses.png"))


# ---------------------------------------------------------------------------
# the trained model in its training form, and export


class TrainedModel:
    """The network as trained (actions and proprio normalised outside it):
    predict() takes RAW proprio, normalises it explicitly, runs the reference
    forward and un-normalises the actions explicitly."""

    def __init__(self, policy, norm_stats, device="cpu"):
        self.policy = policy.eval()
        self.norm = Norm(norm_stats, device)

    @torch.no_grad()
    def predict(self, features, proprio=None, goal=None, codes=None, noise=None, argmax=False):
        pn = self.norm.proprio(proprio) if proprio is not None else None
        out = self.policy.predict(features, goal, pn, codes=codes, noise=noise, argmax=argmax)
        res = dict(out)
        res["actions"] = self.norm.unactions(out["actions"])
        return res


def open_run(run_dir):
    run_dir = os.path.abspath(run_dir)
    rp = os.path.join(run_dir, "run.json")
    sp = os.path.join(run_dir, "state.pt")
    if not os.path.isfile(rp) or not os.path.isfile(sp):
        raise TrainError(f"{run_dir}: not a training run (expected run.json and state.pt)")
    with open(rp) as f:
        run = json.load(f)
    run["_path"] = rp
    return run, _torch_load(sp)


def trained_model(run, state, ema=True):
    """TrainedModel from a run (EMA weights for Diffusion unless ema=False)."""
    policy = Policy(copy.deepcopy(run["config"]))
    if state["stage"] != "policy":
        raise TrainError(f"{run['_path']}: the run is still in stage 1 (the VQ-VAE); train the policy first")
    sd = state["ema"] if (run["config"]["head"]["type"] == "diffusion" and ema) else state["policy"]
    policy.load_state_dict(sd)
    return TrainedModel(policy, run["norm"])


def fold_proprio(sd, cfg, norm):
    """trunk.input acting on normalised proprio p*s+o -> on raw proprio:
    W' = W diag(s) on the proprio columns, b' = b + W_p o (float64)."""
    pd = cfg["observation"]["proprio_dim"]
    if not pd:
        return sd
    s = torch.tensor(norm["proprio"]["scale"], dtype=torch.float64)
    o = torch.tensor(norm["proprio"]["offset"], dtype=torch.float64)
    w = sd["trunk.input.weight"].double()
    b = sd["trunk.input.bias"].double()
    wp = w[:, -pd:]
    b2 = b + wp @ o
    w2 = w.clone()
    w2[:, -pd:] = wp * s[None, :]
    sd = dict(sd)
    sd["trunk.input.weight"] = w2.float()
    sd["trunk.input.bias"] = b2.float()
    return sd


def policy_id_for(path):
    base = os.path.basename(os.path.normpath(path)) or "policy"
    pid = re.sub(r"[^A-Za-z0-9_.-]", "-", base)[:63]
    return pid or "policy"


EXPORT_FILES = ("config.json", "model.safetensors", "training.json", "registration.pbtxt")


def export(run_dir, out_dir, policy_id=None, force=False, ema=True, log=print):
    """Writes the checkpoint folder (config.json, model.safetensors) plus
    training.json and registration.pbtxt. Returns the exported Policy."""
    run, state = open_run(run_dir)
    tm = trained_model(run, state, ema=ema)
    out_dir = os.path.abspath(out_dir)
    if os.path.exists(out_dir):
        if not os.path.isdir(out_dir):
            raise TrainError(f"{out_dir}: exists and is not a folder")
        present = [f for f in os.listdir(out_dir)]
        if present and not force:
            raise TrainError(f"{out_dir}: exists and is not empty ({', '.join(sorted(present)[:5])}); "
                             f"--force overwrites {', '.join(EXPORT_FILES)} in it")
    pid = policy_id or policy_id_for(out_dir)
    if not 1 <= len(pid) <= 63:
        raise TrainError(f"--policy-id: expected 1 to 63 characters, got {len(pid)}")
    cfg = copy.deepcopy(run["config"])
    cfg["policy_id"] = pid
    cfg["pp_random_weights"] = False
    cfg["encoder"] = dict(run["encoder"])
    cfg["action"]["scale"] = [float(x) for x in run["norm"]["action"]["scale"]]
    cfg["action"]["offset"] = [float(x) for x in run["norm"]["action"]["offset"]]
    sd = fold_proprio({k: v.detach().cpu().float() for k, v in tm.policy.state_dict().items()}, cfg, run["norm"])
    policy = Policy(cfg)
    policy.load_state_dict(sd, strict=True)
    for k, v in policy.state_dict().items():
        if not torch.isfinite(v).all():
            raise TrainError(f"tensor {k} has non-finite values; the run diverged")
    # self-check on random inputs: the folded export equals the training form
    err = export_selfcheck(tm, policy, run)
    if err > 1e-4:
        raise TrainError(f"internal: the exported network differs from the trained one by {err:.3g}")
    os.makedirs(out_dir, exist_ok=True)
    save_policy(policy, out_dir)
    tj = os.path.join(run_dir, "training.json")
    with open(tj) as f:
        training = json.load(f)
    training["export"] = {"policy_id": pid, "checkpoint_dir": out_dir, "weights": "ema" if (
        cfg["head"]["type"] == "diffusion" and ema) else "trained", "proprio_normalization": "folded into "
        "trunk.input (weight columns scaled, bias shifted)", "selfcheck_max_abs_diff": err,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    _atomic_json(training, os.path.join(out_dir, "training.json"))
    with open(os.path.join(out_dir, "registration.pbtxt"), "w") as f:
        f.write(registration_text(cfg, out_dir))
    if not training.get("finished", True):
        log(f"warning: {run_dir}: the run has not finished (steps {training.get('steps_done')} of "
            f"{training.get('steps_planned')}); exported its current weights")
    log(f"exported {out_dir} (policy_id {pid}, encoder {cfg['encoder']['id']} {cfg['encoder']['fingerprint']}, "
        f"self-check {err:.2g})")
    return policy


def registration_text(cfg, out_dir):
    e = cfg["encoder"]
    return ("# policy-trunk registration of this checkpoint: paste into the `policies` of\n"
            "# deploy/policy_trunk.pbtxt (services/policy_trunk/config/policy_trunk.proto)\n"
            f"policies {{ encoder_id: {json.dumps(e['id'])} encoder_fingerprint: {e['fingerprint']} "
            f"checkpoint_dir: {json.dumps(out_dir)} }}\n")


def _random_inputs(cfg, norm, gen, frames=None):
    obs = cfg["observation"]
    T = frames or obs["frames"]
    P = obs.get("views", 1) * (obs["grid_h"] * obs["grid_w"] if obs.get("tokens", "patches") == "patches" else 1)
    feats = torch.randn(1, T, P, obs["token_dim"], generator=gen)
    prop = None
    if obs.get("proprio_dim", 0):
        lo = torch.tensor(norm["proprio"]["min"], dtype=torch.float32)
        hi = torch.tensor(norm["proprio"]["max"], dtype=torch.float32)
        prop = lo + (hi - lo) * torch.rand(1, T, obs["proprio_dim"], generator=gen)
    goal = torch.randn(1, P, obs["token_dim"], generator=gen) if obs.get("goal") == "image" else None
    return feats, prop, goal


def _random_injection(cfg, gen, batch=1):
    h = cfg["head"]
    if h["type"] == "vqbet":
        return {"codes": torch.randint(0, h["codes"], (batch, h["groups"]), generator=gen)}
    steps = h["inference_steps"]
    return {"noise": torch.randn(batch, 1 + steps, h["horizon"], cfg["action"]["dim"], generator=gen)}


def export_selfcheck(tm, policy, run, n=2):
    gen = torch.Generator().manual_seed(1234)
    err = 0.0
    policy.eval()
    for _ in range(n):
        feats, prop, goal = _random_inputs(run["config"], run["norm"], gen)
        inj = _random_injection(run["config"], gen)
        a = tm.predict(feats, prop, goal, **inj)["actions"]
        b = policy.predict(feats, goal, prop, **inj)["actions"]
        err = max(err, (a - b).abs().max().item())
    return err


# ---------------------------------------------------------------------------
# parity with the C++ engine


def check_export_matches(run, cfg, ckpt_dir):
    """The checkpoint's config must be the run's (up to the identity and the
    action normalisation, which export fills in)."""
    def strip(c):
        c = copy.deepcopy(c)
        for k in ("policy_id", "pp_random_weights", "encoder"):
            c.pop(k, None)
        c["action"].pop("scale", None)
        c["action"].pop("offset", None)
        return c
    a, b = strip(run["config"]), strip(cfg)
    if a != b:
        diff = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        raise TrainError(f"{ckpt_dir}/config.json: not exported from the run in {os.path.dirname(run['_path'])} "
                         f"(differs in {', '.join(diff)}); export it with `pp_train.py export`")
    if cfg.get("encoder") != run["encoder"]:
        raise TrainError(f"{ckpt_dir}/config.json: encoder {cfg.get('encoder')} differs from the run's "
                         f"{run['encoder']}")


def parity(run_dir, ckpt_dir, binary, windows=8, tol=1e-4, dataset=None, features=None, log=print):
    run, state = open_run(run_dir)
    tm = trained_model(run, state)
    if not os.path.isfile(binary) or not os.access(binary, os.X_OK):
        raise TrainError(f"--pp-policy-run {binary}: not an executable file (build it: cmake --build build "
                         f"--target pp_policy_run)")
    if not os.path.isfile(os.path.join(ckpt_dir, "config.json")):
        raise TrainError(f"--checkpoint {ckpt_dir}: no config.json (not a checkpoint folder)")
    exported = load_policy(ckpt_dir)
    check_export_matches(run, exported.cfg, ckpt_dir)
    o = dict(run["options"])
    o["dataset"] = dataset or run["dataset_path"]
    o["features"] = features or run["features_path"]
    o["lazy"] = "yes"
    data = load_data(o, run=run, log=log)
    names = [d.name for d in data.demos]
    use = run["split"]["val"] or run["split"]["train"]
    which = "held-out" if run["split"]["val"] else "training (the run has no held-out demos)"
    cfg = run["config"]
    T = cfg["observation"]["frames"]
    w = D.Windows(data, [names.index(n) for n in use], T, goal=cfg["observation"]["goal"])
    n = len(w)
    pick = sorted(set(np.linspace(0, n - 1, num=min(windows, n)).round().astype(int).tolist()))
    gen = torch.Generator().manual_seed(4321)
    pd = cfg["observation"]["proprio_dim"]
    worst, worst_export, rows = 0.0, 0.0, []
    with tempfile.TemporaryDirectory(prefix="pp-parity-") as tmp:
        for j, r in enumerate(pick):
            b = w.batch([r])
            k, i = b["items"][0]
            feats = torch.from_numpy(b["features"])
            prop = torch.from_numpy(b["proprio"][..., :pd]) if pd else None
            goal = torch.from_numpy(b["goal"]) if "goal" in b else None
            if i < T - 1:  # episode start: give only the real frames, both sides pad
                feats, prop = feats[:, T - 1 - i:], (prop[:, T - 1 - i:] if prop is not None else None)
            inj = _random_injection(cfg, gen)
            ref = tm.predict(feats, prop, goal, **inj)
            exp = exported.predict(feats, goal, prop, **inj)
            tensors = {"features": feats[0].contiguous()}
            if prop is not None:
                tensors["proprio"] = prop[0].contiguous()
            if goal is not None:
                tensors["goal"] = goal[0].contiguous()
            if "codes" in inj:
                tensors["codes"] = inj["codes"][0].to(torch.int64)
            else:
                tensors["noise"] = inj["noise"][0].contiguous()
            fin, fout = os.path.join(tmp, f"in{j}.safetensors"), os.path.join(tmp, f"out{j}.safetensors")
            write_safetensors(fin, tensors)
            p = subprocess.run([binary, "--checkpoint", ckpt_dir, "--in", fin, "--out", fout],
                               capture_output=True, text=True)
            if p.returncode != 0:
                raise TrainError(f"{binary} failed (exit {p.returncode}): {p.stderr.strip() or p.stdout.strip()}")
            got = read_safetensors(fout)
            diff = (got["actions"] - ref["actions"][0]).abs().max().item()
            dexp = (exp["actions"] - ref["actions"]).abs().max().item()
            extra = ""
            if "code_logits" in got:
                dl = (got["code_logits"] - ref["code_logits"][0]).abs().max().item()
                extra = f", code logits {dl:.2e}"
                diff = max(diff, dl)
            rows.append((data.demos[int(k)].name, int(i), feats.shape[1], diff, dexp))
            log(f"  {data.demos[int(k)].name} sample {int(i)} ({feats.shape[1]} frame(s)): C++ vs trained "
                f"{diff:.2e}{extra}; Python export vs trained {dexp:.2e}")
            worst, worst_export = max(worst, diff), max(worst_export, dexp)
    data.close()
    ok = worst <= tol
    log(f"parity on {len(pick)} {which} window(s), {cfg['head']['type']} head: max |C++ - trained| = {worst:.3e}, "
        f"max |Python export - trained| = {worst_export:.3e} (tolerance {tol:g}): {'OK' if ok else 'FAILED'}")
    return ok, worst


# ---------------------------------------------------------------------------
# CLI


def _log(msg):
    print(msg, file=sys.stderr)


def main_train(argv):
    ap = train_parser()
    ns = ap.parse_args(argv)
    given = {k: v for k, v in vars(ns).items()}
    run_dir = os.path.abspath(ns.out)
    cmdline = " ".join(shlex.quote(a) for a in [sys.argv[0]] + list(argv))
    if ns.resume:
        run, state = open_run(run_dir)
        saved = run["options"]
        for k, v in given.items():
            if v is None or k in RESUMABLE or k not in saved:
                continue
            if saved[k] != v:
                raise TrainError(f"--{k.replace('_', '-')} {v}: the run in {run_dir} uses {saved[k]!r} "
                                 f"(only {', '.join(sorted('--' + x.replace('_', '-') for x in RESUMABLE))} "
                                 f"may change on --resume)")
        o = dict(saved)
        for k in ("steps", "vqvae_steps", "device", "threads", "val_every", "save_every", "lazy", "max_memory_gb"):
            if given.get(k) is not None:
                o[k] = given[k]
        o["dataset"] = given.get("dataset") or run["dataset_path"]
        o["features"] = given.get("features") or run["features_path"]
        if o["head"] == "vqbet" and o["vqvae_steps"] != saved["vqvae_steps"] and state["stage"] == "policy":
            raise TrainError(f"--vqvae-steps: stage 1 of {run_dir} is finished ({saved['vqvae_steps']} steps)")
        run["options"] = o
        run["command_lines"].append(cmdline)
    else:
        if os.path.exists(os.path.join(run_dir, "state.pt")):
            raise TrainError(f"{run_dir}: holds a run already (state.pt); --resume continues it, or choose "
                             f"another --out")
        if not ns.dataset or not ns.features:
            raise TrainError("--dataset and --features are required (unless --resume)")
        if given.get("head") is None:
            given["head"] = "vqbet"
        o = resolve_options({k: v for k, v in given.items() if k in DEFAULTS or k in ("dataset", "features")})
        o["dataset"], o["features"] = os.path.abspath(ns.dataset), os.path.abspath(ns.features)
        state = None
        run = None
    if o["device"] == "cuda" and not torch.cuda.is_available():
        raise TrainError("--device cuda: torch.cuda is not available here (no GPU, or a CPU-only torch)")
    if o.get("threads"):
        torch.set_num_threads(o["threads"])
    data = load_data(o, run=run, log=_log)
    if run is None:
        meta = data_meta(data)
        cfg = build_config(o, meta)
        names = [d.name for d in data.demos]
        tr, va = split_demos(names, o["val_demos"], o["seed"])
        norm = fit_norm(data, tr, o["proprio_dim"])
        os.makedirs(run_dir, exist_ok=True)
        run = {"format": "patch_policy_run", "format_version": 1, "options": o, "config": cfg, "norm": norm,
               "seed": o["seed"], "split": {"train": [names[k] for k in tr], "val": [names[k] for k in va]},
               "dataset_path": data.dataset_path, "features_path": data.features_path,
               "dataset_id": data.dataset_id, "encoder": {"id": data.encoder_id,
                                                          "fingerprint": data.encoder_fingerprint},
               "cameras": data.cameras, "skipped": data.warnings, "command_lines": [cmdline]}
        run["_path"] = os.path.join(run_dir, "run.json")
        _log(f"{len(tr)} training / {len(va)} held-out demos, {sum(data.demos[k].n for k in tr)} training windows, "
             f"{cfg['observation']['views']} view(s) {data.cameras}, {tokens_per_frame(cfg['observation'])} tokens "
             f"per frame, encoder {data.encoder_id} {data.encoder_fingerprint}"
             + (" (features read lazily)" if data.lazy else ""))
    run["dataset_path"], run["features_path"] = data.dataset_path, data.features_path
    _atomic_json({k: v for k, v in run.items() if k != "_path"}, os.path.join(run_dir, "run.json"))
    trainer = Trainer(o, run_dir, data, run, state, log=_log)
    try:
        done = trainer.fit(stop_at=given.get("stop_at"), quiet=bool(given.get("quiet")))
    except KeyboardInterrupt:
        _log(f"interrupted: state saved in {run_dir}/state.pt (continue with --resume)")
        return 130
    finally:
        data.close()
    trainer.save()
    if not done:
        _log(f"stopped at step {trainer.global_step()}: state saved in {run_dir}/state.pt (continue with --resume)")
        return 0
    fl = trainer.final_losses()
    _log("finished: " + json.dumps(fl))
    if given.get("export"):
        export(run_dir, given["export"], policy_id=given.get("policy_id"), force=bool(given.get("force")), log=_log)
    return 0


def main_export(argv):
    ap = argparse.ArgumentParser(prog="pp_train.py export",
                                 description="Write the C++ checkpoint folder (config.json, model.safetensors) of a "
                                             "run, with training.json and registration.pbtxt (a policy-trunk "
                                             "`policies { ... }` entry). Diffusion exports the EMA weights.")
    ap.add_argument("run_dir")
    ap.add_argument("--out", required=True, help="the checkpoint folder")
    ap.add_argument("--policy-id", help="1..63 characters (default: the folder's name)")
    ap.add_argument("--force", action="store_true", help="overwrite an existing checkpoint folder's files")
    ap.add_argument("--no-ema", action="store_true", help="Diffusion: the raw weights instead of the EMA")
    ns = ap.parse_args(argv)
    export(ns.run_dir, ns.out, policy_id=ns.policy_id, force=ns.force, ema=not ns.no_ema, log=_log)
    return 0


def main_parity(argv):
    ap = argparse.ArgumentParser(prog="pp_train.py parity",
                                 description="Run held-out windows through the trained model (PyTorch, training "
                                             "form, EMA weights for Diffusion) and the exported checkpoint "
                                             "(pp_policy_run) with the same injected codes/noise; exit 1 when the "
                                             "actions differ by more than --tol.")
    ap.add_argument("run_dir")
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--pp-policy-run", default=os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
        os.path.abspath(__file__)))), "build", "tools", "pp_policy_run"))
    ap.add_argument("--windows", type=int, default=8)
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--dataset", help="the dataset, if it moved since training")
    ap.add_argument("--features", help="the features file, if it moved since training")
    ns = ap.parse_args(argv)
    ok, _ = parity(ns.run_dir, ns.checkpoint, ns.pp_policy_run, ns.windows, ns.tol, ns.dataset, ns.features,
                   log=lambda m: print(m))
    return 0 if ok else 1


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    prog = "pp_train.py"
    try:
        if argv and argv[0] == "export":
            return main_export(argv[1:])
        if argv and argv[0] == "parity":
            return main_parity(argv[1:])
        return main_train(argv)
    except (D.DatasetError, TrainError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
