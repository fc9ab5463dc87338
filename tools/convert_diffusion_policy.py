#!/usr/bin/python3
"""Converts a diffusion_policy (real-stanford/diffusion_policy)
TransformerForDiffusion checkpoint into a Patch Policy checkpoint folder
(config.json + model.safetensors) with a "diffusion" head, for one
conditioning vector per observation step (P = 1).

Input: the model's state_dict saved with torch.save, or a diffusion_policy
workspace checkpoint (.ckpt: the model under ["state_dicts"]["model"], or
["ema_model"] with --use-ema, keys prefixed `model.`). Only obs_as_cond=True,
time_as_cond=True and n_cond_layers=0 models are supported.

The mapping is exact: our trunk has no layers and is just the official
cond_obs_emb plus the observation part of cond_pos_emb; the time token's
position embedding, the MLP condition encoder and the decoder go to the head.
Sizes come from the tensor shapes; n_head and n_action_steps are flags (or
are read from a workspace checkpoint's cfg when it can be read). A
workspace checkpoint's LinearNormalizer (`normalizer.params_dict.action.*`
and, for low-dim policies, `.obs.*`) is applied: the action part becomes our
action.scale/offset, the obs part is folded into the input layer.

    tools/convert_diffusion_policy.py --checkpoint latest.ckpt --use-ema \\
        --n-head 4 --n-action-steps 8 --out ckpt/dp-pusht

See docs/CONVERTERS.md."""
import argparse
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from convert_common import (ConvertError, StateDict, config_header, is_mapping, load_torch_file, policy_id_for,  # noqa: E402
                            run_main, save_checkpoint, shape_str)

NORM = "normalizer.params_dict."


def cfg_get(cfg, *paths):
    """The first of the dotted `paths` present in a mapping-like cfg (a dict or
    an OmegaConf DictConfig), else None."""
    for p in paths:
        node = cfg
        try:
            for part in p.split("."):
                if not is_mapping(node) or part not in node:
                    raise KeyError(part)
                node = node[part]
        except Exception:
            continue
        return node
    return None


def _source(src, origin, use_ema, log):
    """-> (StateDict of the TransformerForDiffusion keys, all tensors, cfg, origin)."""
    if isinstance(src, (str, os.PathLike)):
        origin = os.fspath(src)
        src = load_torch_file(origin)
    if not is_mapping(src):
        raise ConvertError(f"{origin}: expected a state dict or a diffusion_policy workspace checkpoint dict, got "
                           f"{type(src).__name__}")
    cfg = None
    if "state_dicts" in src:
        sds = src["state_dicts"]
        which = "ema_model" if use_ema else "model"
        if not is_mapping(sds) or which not in sds:
            have = sorted(sds.keys()) if is_mapping(sds) else type(sds).__name__
            raise ConvertError(f"{origin}: missing key ['state_dicts']['{which}'] (have {have})"
                               + ("; without --use-ema the non-EMA weights are taken" if use_ema else ""))
        cfg = src.get("cfg")
        if cfg is not None and not is_mapping(cfg):
            log(f"note: {origin}: the workspace cfg ({type(cfg).__name__}) could not be read (omegaconf not "
                f"installed?); pass --n-head, --n-action-steps and the scheduler flags")
            cfg = None
        tensors, origin = sds[which], f"{origin}[state_dicts][{which}]"
    else:
        if use_ema:
            raise ConvertError(f"{origin}: --use-ema needs a workspace checkpoint (with ['state_dicts']['ema_model']); "
                               f"this is a plain state dict")
        tensors = src
    keys = [str(k) for k in tensors.keys()]
    if "input_emb.weight" in keys:
        prefix = ""
    elif "model.input_emb.weight" in keys:
        prefix = "model."
    else:
        if any(k.startswith("model.diffusion_step_encoder") or k.startswith("diffusion_step_encoder")
               for k in keys):
            raise ConvertError(f"{origin}: a ConditionalUnet1D (UNet) diffusion policy: only TransformerForDiffusion "
                               f"checkpoints are supported")
        raise ConvertError(f"{origin}: missing key 'model.input_emb.weight' (or 'input_emb.weight'): not a "
                           f"TransformerForDiffusion state dict")
    return StateDict(tensors, origin, prefix), tensors, cfg, origin


def _normalizer(tensors, origin, key):
    s, o = f"{NORM}{key}.scale", f"{NORM}{key}.offset"
    if s in tensors and o in tensors:
        return (tensors[s].detach().float().reshape(-1), tensors[o].detach().float().reshape(-1))
    return None


def _check_mask(sd, key, expected, what):
    m = sd.get(key, list(expected.shape), what)
    allowed = m == 0
    bad = m[~allowed]
    if not torch.equal(allowed, expected) or (bad.numel() and not torch.isinf(bad).all()):
        raise ConvertError(f"{sd.origin}: key '{sd.full(key)}': not the official {what} (0 where allowed, -inf "
                           f"elsewhere)")


def convert(src, *, n_head=None, n_action_steps=None, n_obs_steps=None, action_start=None, causal_attn=None,
            use_ema=False, num_train_timesteps=None, num_inference_steps=None, scheduler=None, clip_sample=None,
            action_scale=None, action_offset=None, obs_scale=None, obs_offset=None, use_normalizer=True, dt=0.1,
            action_space="ee_delta_pose", policy_id="diffusion-policy", encoder_id="none", encoder_fingerprint="0",
            origin="state dict", log=None):
    """Converts a TransformerForDiffusion state dict or workspace checkpoint.

    src: a path (torch.save file) or the loaded object. n_head: the model's
    n_head; n_action_steps: the policy's n_action_steps (our action.chunk);
    both may come from a workspace cfg. n_obs_steps: optional check (it is
    cond_pos_emb's length - 1). action_start: first returned step of the
    horizon (default n_obs_steps - 1, as the official predict_action; 0 for
    pred_action_steps_only). causal_attn: None infers it from the `mask`
    buffer. scheduler "ddpm"|"ddim", num_train_timesteps (100),
    num_inference_steps, clip_sample (True): the noise scheduler; None takes
    the workspace cfg's value or the default. action_scale/offset,
    obs_scale/offset: LinearNormalizer parameters (normalized = x * scale +
    offset) as lists; None takes the checkpoint's normalizer (unless
    use_normalizer is False) or identity.

    Returns (config dict, state dict of our tensor names -> float32 tensors).
    Raises ConvertError with the file, the key, expected and actual shape."""
    log = log or (lambda msg: None)
    sd, tensors, cfg, origin = _source(src, origin, use_ema, log)
    if cfg is not None:
        target = cfg_get(cfg, "policy._target_")
        if target is not None and "Transformer" not in str(target):
            raise ConvertError(f"{origin}: cfg policy._target_ {target}: only TransformerForDiffusion policies are "
                               f"supported")
        if cfg_get(cfg, "policy.obs_as_cond") is False:
            raise ConvertError(f"{origin}: cfg policy.obs_as_cond is false: inpainting-conditioned policies are "
                               f"unsupported (obs_as_cond=True only)")
        for k in ("policy.model.time_as_cond", "policy.time_as_cond"):
            if cfg_get(cfg, k) is False:
                raise ConvertError(f"{origin}: cfg {k} is false: unsupported (time_as_cond=True only)")
        if (cfg_get(cfg, "policy.model.n_cond_layers", "policy.n_cond_layers") or 0) > 0:
            raise ConvertError(f"{origin}: cfg n_cond_layers > 0 (a TransformerEncoder condition encoder) is "
                               f"unsupported (n_cond_layers=0 only)")

    w_in = sd.get("input_emb.weight", [None, None], "input_emb (action_dim -> n_emb)")
    e, a = int(w_in.shape[0]), int(w_in.shape[1])
    if e % 2:
        raise ConvertError(f"{sd.origin}: key '{sd.full('input_emb.weight')}': n_emb {e} must be even (sinusoidal "
                           f"time embedding)")
    st = {"head.input_emb.weight": w_in, "head.input_emb.bias": sd.get("input_emb.bias", [e])}
    pos = sd.get("pos_emb", [1, None, e], "pos_emb [1, horizon, n_emb]")
    horizon = int(pos.shape[1])
    st["head.pos_emb"] = pos[0]
    if not sd.has("cond_pos_emb"):
        raise ConvertError(f"{sd.origin}: missing key '{sd.full('cond_pos_emb')}': time_as_cond=False (encoder-only "
                           f"BERT) models are unsupported")
    if not sd.has("cond_obs_emb.weight"):
        raise ConvertError(f"{sd.origin}: missing key '{sd.full('cond_obs_emb.weight')}': obs_as_cond=False "
                           f"(cond_dim 0, inpainting) models are unsupported")
    cpos = sd.get("cond_pos_emb", [1, None, e], "cond_pos_emb [1, 1 + n_obs_steps, n_emb]")
    t_cond = int(cpos.shape[1])
    n_obs = t_cond - 1
    if n_obs < 1:
        raise ConvertError(f"{sd.origin}: key '{sd.full('cond_pos_emb')}': expected at least 2 positions (time + "
                           f"observation steps), got {t_cond}")
    if n_obs_steps is None:
        n_obs_steps = cfg_get(cfg, "policy.n_obs_steps", "n_obs_steps") if cfg is not None else None
        if n_obs_steps is not None and int(n_obs_steps) != n_obs:
            raise ConvertError(f"{sd.origin}: key '{sd.full('cond_pos_emb')}': expected 1 + n_obs_steps = "
                               f"{1 + int(n_obs_steps)} positions (cfg n_obs_steps), got {t_cond}")
    elif int(n_obs_steps) != n_obs:
        raise ConvertError(f"{sd.origin}: key '{sd.full('cond_pos_emb')}': expected shape [1, {1 + int(n_obs_steps)}, "
                           f"{e}] (1 + --n-obs-steps {n_obs_steps}), got {shape_str(cpos.shape)}")
    w_obs = sd.get("cond_obs_emb.weight", [e, None], "cond_obs_emb (cond_dim -> n_emb)")
    b_obs = sd.get("cond_obs_emb.bias", [e], "cond_obs_emb")
    cond_dim = int(w_obs.shape[1])

    # condition encoder
    if sd.keys_under("encoder.layers."):
        raise ConvertError(f"{sd.origin}: key '{sd.full(sd.keys_under('encoder.layers.')[0])}': a TransformerEncoder "
                           f"condition encoder (n_cond_layers > 0) is unsupported; only n_cond_layers=0 (the MLP "
                           f"encoder) is")
    if sd.keys_under("encoder."):
        st["head.cond_encoder.0.weight"] = sd.get("encoder.0.weight", [4 * e, e], "condition encoder Linear 1")
        st["head.cond_encoder.0.bias"] = sd.get("encoder.0.bias", [4 * e], "condition encoder Linear 1")
        st["head.cond_encoder.1.weight"] = sd.get("encoder.2.weight", [e, 4 * e], "condition encoder Linear 2")
        st["head.cond_encoder.1.bias"] = sd.get("encoder.2.bias", [e], "condition encoder Linear 2")
        cond_encoder = "mlp"
    else:
        cond_encoder = "none"

    # decoder
    layers = sd.indices("decoder.layers")
    if not layers:
        raise ConvertError(f"{sd.origin}: missing key '{sd.full('decoder.layers.0.self_attn.in_proj_weight')}'")
    if layers != list(range(len(layers))):
        raise ConvertError(f"{sd.origin}: decoder layers are not numbered 0..n-1: {layers}")
    if sd.keys_under("decoder.norm."):
        raise ConvertError(f"{sd.origin}: key '{sd.full('decoder.norm.weight')}': a final norm inside the "
                           f"TransformerDecoder is unsupported")
    mlp_hidden = int(sd.get("decoder.layers.0.linear1.weight", [None, e], "decoder feed-forward linear1").shape[0])
    m = mlp_hidden
    for i in layers:
        p, q = f"decoder.layers.{i}.", f"head.layers.{i}."
        what = f"decoder layer {i}"
        for n in ("q_proj_weight", "k_proj_weight", "v_proj_weight"):
            for att in ("self_attn", "multihead_attn"):
                if sd.has(p + f"{att}.{n}"):
                    raise ConvertError(f"{sd.origin}: key '{sd.full(p + att + '.' + n)}': separate q/k/v projections "
                                       f"(kdim/vdim != d_model) are unsupported")
        st[q + "self_attn.qkv.weight"] = sd.get(p + "self_attn.in_proj_weight", [3 * e, e], what)
        st[q + "self_attn.qkv.bias"] = sd.get(p + "self_attn.in_proj_bias", [3 * e], what)
        st[q + "self_attn.out.weight"] = sd.get(p + "self_attn.out_proj.weight", [e, e], what)
        st[q + "self_attn.out.bias"] = sd.get(p + "self_attn.out_proj.bias", [e], what)
        cw = sd.get(p + "multihead_attn.in_proj_weight", [3 * e, e], what)
        cb = sd.get(p + "multihead_attn.in_proj_bias", [3 * e], what)
        st[q + "cross_attn.q.weight"], st[q + "cross_attn.q.bias"] = cw[:e].clone(), cb[:e].clone()
        st[q + "cross_attn.kv.weight"], st[q + "cross_attn.kv.bias"] = cw[e:].clone(), cb[e:].clone()
        st[q + "cross_attn.out.weight"] = sd.get(p + "multihead_attn.out_proj.weight", [e, e], what)
        st[q + "cross_attn.out.bias"] = sd.get(p + "multihead_attn.out_proj.bias", [e], what)
        for n in ("norm1", "norm2", "norm3"):
            st[q + n + ".weight"] = sd.get(p + n + ".weight", [e], what)
            st[q + n + ".bias"] = sd.get(p + n + ".bias", [e], what)
        st[q + "ff1.weight"] = sd.get(p + "linear1.weight", [m, e], what)
        st[q + "ff1.bias"] = sd.get(p + "linear1.bias", [m], what)
        st[q + "ff2.weight"] = sd.get(p + "linear2.weight", [e, m], what)
        st[q + "ff2.bias"] = sd.get(p + "linear2.bias", [e], what)
    st["head.ln_f.weight"] = sd.get("ln_f.weight", [e], "final LayerNorm ln_f")
    st["head.ln_f.bias"] = sd.get("ln_f.bias", [e], "final LayerNorm ln_f")
    hw = sd.get("head.weight", [None, e], "output head (n_emb -> output_dim)")
    if hw.shape[0] != a:
        raise ConvertError(f"{sd.origin}: key '{sd.full('head.weight')}': expected shape [{a}, {e}] (output_dim = "
                           f"input_dim = action_dim, obs_as_cond=True), got {shape_str(hw.shape)}")
    st["head.head.weight"] = hw
    st["head.head.bias"] = sd.get("head.bias", [a], "output head")

    # attention masks
    has_mask = sd.has("mask")
    if has_mask:
        t = torch.arange(horizon)
        _check_mask(sd, "mask", t[None, :] <= t[:, None], "causal self-attention mask [horizon, horizon]")
        if not sd.has("memory_mask"):
            raise ConvertError(f"{sd.origin}: missing key '{sd.full('memory_mask')}' (present with 'mask' when "
                               f"time_as_cond and obs_as_cond)")
        s = torch.arange(t_cond)
        _check_mask(sd, "memory_mask", t[:, None] >= (s[None, :] - 1), "memory mask [horizon, 1 + n_obs_steps]")
    elif sd.has("memory_mask"):
        raise ConvertError(f"{sd.origin}: key '{sd.full('memory_mask')}' without 'mask'")
    if causal_attn is None:
        causal_attn = has_mask
    elif bool(causal_attn) != has_mask:
        log(f"note: causal_attn={bool(causal_attn)} given; the checkpoint {'has' if has_mask else 'has no'} "
            f"mask buffer")
    sd.ignore("_dummy_variable")
    left = sd.unused()
    if left:
        raise ConvertError(f"{sd.origin}: unexpected key(s): {', '.join(left[:8])}"
                           + (f" (+{len(left) - 8} more)" if len(left) > 8 else ""))

    # sizes not in the weights
    if n_head is None and cfg is not None:
        n_head = cfg_get(cfg, "policy.model.n_head", "policy.n_head")
    if n_head is None:
        raise ConvertError("--n-head is required (the model's n_head cannot be inferred from the weights)")
    n_head = int(n_head)
    if n_head < 1 or e % n_head:
        raise ConvertError(f"--n-head: expected a divisor of n_emb {e}, got {n_head}")
    if n_action_steps is None and cfg is not None:
        n_action_steps = cfg_get(cfg, "policy.n_action_steps", "n_action_steps")
    if n_action_steps is None:
        raise ConvertError("--n-action-steps is required (the policy's n_action_steps: actions returned per "
                           "inference)")
    n_action_steps = int(n_action_steps)
    if action_start is None:
        only = cfg_get(cfg, "policy.pred_action_steps_only") if cfg is not None else None
        action_start = 0 if only else n_obs - 1
    action_start = int(action_start)
    if n_action_steps < 1 or action_start < 0 or action_start + n_action_steps > horizon:
        raise ConvertError(f"action_start {action_start} + n_action_steps {n_action_steps} must fit in the horizon "
                           f"{horizon} ({sd.full('pos_emb')} {shape_str(pos.shape)})")

    # noise scheduler
    ns = cfg_get(cfg, "policy.noise_scheduler") if cfg is not None else None
    if ns is not None:
        target = str(cfg_get(ns, "_target_") or "")
        kind = "ddim" if "DDIM" in target else "ddpm" if "DDPM" in target else None
        if kind is None:
            raise ConvertError(f"{origin}: cfg policy.noise_scheduler._target_ {target!r}: expected DDPMScheduler or "
                               f"DDIMScheduler")
        checks = {"beta_schedule": "squaredcos_cap_v2", "prediction_type": "epsilon"}
        if kind == "ddpm":
            checks["variance_type"] = "fixed_small"
        else:
            checks.update({"set_alpha_to_one": True, "steps_offset": 0})
        for k, want in checks.items():
            got = cfg_get(ns, k)
            if got is not None and got != want:
                raise ConvertError(f"{origin}: cfg policy.noise_scheduler.{k} {got!r}: only {want!r} is supported")
        scheduler = scheduler or kind
        if num_train_timesteps is None:
            num_train_timesteps = cfg_get(ns, "num_train_timesteps")
        if clip_sample is None:
            clip_sample = cfg_get(ns, "clip_sample")
        if num_inference_steps is None:
            num_inference_steps = cfg_get(cfg, "policy.num_inference_steps")
    scheduler = scheduler or "ddpm"
    if scheduler not in ("ddpm", "ddim"):
        raise ConvertError(f"--scheduler: expected ddpm or ddim, got {scheduler!r}")
    train_steps = int(num_train_timesteps or 100)
    if num_inference_steps is None:
        num_inference_steps = train_steps if scheduler == "ddpm" else 10
    num_inference_steps = int(num_inference_steps)
    if not 1 <= num_inference_steps <= train_steps:
        raise ConvertError(f"--num-inference-steps: expected 1..{train_steps}, got {num_inference_steps}")
    clip_sample = True if clip_sample is None else bool(clip_sample)

    # normalization: flags, else the checkpoint's LinearNormalizer, else identity
    act_norm = _normalizer(tensors, origin, "action") if use_normalizer else None
    if action_scale is None and action_offset is None and act_norm is not None:
        action_scale, action_offset = act_norm[0].tolist(), act_norm[1].tolist()
        log(f"note: action normalizer taken from {origin} ({NORM}action.scale/offset)")
    action_scale = [1.0] * a if action_scale is None else [float(x) for x in action_scale]
    action_offset = [0.0] * a if action_offset is None else [float(x) for x in action_offset]
    for name, v in (("action scale", action_scale), ("action offset", action_offset)):
        if len(v) != a:
            raise ConvertError(f"{name}: expected {a} values (action_dim from {sd.full('input_emb.weight')}), "
                               f"got {len(v)}")
    if any(x == 0.0 or x != x for x in action_scale):
        raise ConvertError(f"action scale: expected non-zero values, got {action_scale}")
    obs_norm = _normalizer(tensors, origin, "obs") if use_normalizer else None
    if obs_scale is None and obs_offset is None and obs_norm is not None:
        obs_scale, obs_offset = obs_norm
        log(f"note: obs normalizer taken from {origin} ({NORM}obs.scale/offset), folded into the input layer")
    if obs_scale is not None or obs_offset is not None:
        sc = torch.ones(cond_dim) if obs_scale is None else torch.as_tensor(obs_scale, dtype=torch.float32).reshape(-1)
        of = torch.zeros(cond_dim) if obs_offset is None else torch.as_tensor(obs_offset, dtype=torch.float32).reshape(-1)
        if sc.numel() != cond_dim or of.numel() != cond_dim:
            raise ConvertError(f"obs scale/offset: expected {cond_dim} values each (cond_dim from "
                               f"{sd.full('cond_obs_emb.weight')}), got {sc.numel()} and {of.numel()}")
        # cond_obs_emb(x * s + o) = (W diag(s)) x + (W o + b), in float64 then rounded once
        w64 = w_obs.double()
        b_obs = (b_obs.double() + w64 @ of.double()).float()
        w_obs = (w64 * sc.double()[None, :]).float()
    other = sorted({k[len(NORM):].rsplit(".", 1)[0] for k in map(str, tensors.keys())
                    if k.startswith(NORM) and k.endswith(".scale")} - {"action", "obs"})
    if any(str(k).startswith("obs_encoder.") for k in tensors.keys()):
        log(f"note: {origin} has an obs_encoder (image policy): it is not converted; the features must be its "
            f"{cond_dim}-wide output per observation step")
    if other and use_normalizer:
        log(f"note: normalizer entries {other} are applied before an observation encoder and are not folded: the "
            f"features must be the {cond_dim}-wide conditioning vectors the model's cond_obs_emb consumes")
    st["trunk.input.weight"], st["trunk.input.bias"] = w_obs, b_obs
    st["trunk.pos_embed"] = cpos[0, 1:].clone()
    st["head.time_pos_emb"] = cpos[0, 0].clone()

    cfg_out = {
        **config_header(policy_id, encoder_id, encoder_fingerprint),
        "observation": {"frames": n_obs, "views": 1, "tokens": "cls", "token_dim": cond_dim, "goal": "none",
                        "goal_dim": 0, "proprio_dim": 0},
        "action": {"dim": a, "chunk": n_action_steps, "dt": float(dt), "space": action_space,
                   "scale": action_scale, "offset": action_offset},
        "trunk": {"d_model": e, "layers": 0, "heads": n_head, "mlp_hidden": 4 * e, "activation": "gelu",
                  "eps": 1e-5, "mask": "block_causal", "max_positions": n_obs, "final_norm": False,
                  "output_dim": 0},
        "head": {"type": "diffusion", "d_model": e, "layers": len(layers), "heads": n_head, "mlp_hidden": mlp_hidden,
                 "horizon": horizon, "action_start": action_start, "causal_attn": bool(causal_attn),
                 "cond_encoder": cond_encoder, "cond_obs_emb": False, "train_steps": train_steps,
                 "beta_schedule": "squaredcos_cap_v2", "prediction": "epsilon", "clip_sample": clip_sample,
                 "scheduler": scheduler, "inference_steps": num_inference_steps, "eps": 1e-5},
    }
    return cfg_out, st


def _bool(text):
    t = text.strip().lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--checkpoint", required=True,
                    help="TransformerForDiffusion state_dict (.pt) or a workspace checkpoint (.ckpt)")
    ap.add_argument("--out", required=True, help="output checkpoint folder")
    ap.add_argument("--use-ema", action="store_true", help="take ['state_dicts']['ema_model'] (workspace checkpoints)")
    ap.add_argument("--n-head", type=int, help="the model's n_head (required unless in the workspace cfg)")
    ap.add_argument("--n-action-steps", type=int, help="n_action_steps: actions returned per inference "
                                                       "(required unless in the workspace cfg)")
    ap.add_argument("--n-obs-steps", type=int, help="n_obs_steps, to check against cond_pos_emb (optional)")
    ap.add_argument("--action-start", type=int,
                    help="first returned step of the horizon (default n_obs_steps - 1; 0 for pred_action_steps_only)")
    ap.add_argument("--causal-attn", type=_bool, help="true|false (default: from the mask buffer)")
    ap.add_argument("--scheduler", choices=["ddpm", "ddim"], help="noise scheduler (default: cfg, else ddpm)")
    ap.add_argument("--num-train-timesteps", type=int, help="num_train_timesteps (default: cfg, else 100)")
    ap.add_argument("--num-inference-steps", type=int,
                    help="num_inference_steps (default: cfg, else num_train_timesteps for ddpm, 10 for ddim)")
    ap.add_argument("--clip-sample", type=_bool, help="true|false (default: cfg, else true)")
    ap.add_argument("--action-scale", help="LinearNormalizer 'action' scale, comma list (normalized = x*scale+offset)")
    ap.add_argument("--action-offset", help="LinearNormalizer 'action' offset, comma list")
    ap.add_argument("--obs-scale", help="LinearNormalizer 'obs' scale, comma list (folded into the input layer)")
    ap.add_argument("--obs-offset", help="LinearNormalizer 'obs' offset, comma list")
    ap.add_argument("--no-normalizer", action="store_true", help="ignore the checkpoint's normalizer")
    ap.add_argument("--dt", type=float, default=0.1, help="seconds per action step (default 0.1)")
    ap.add_argument("--action-space", default="ee_delta_pose",
                    choices=["ee_delta_pose", "ee_absolute_pose", "joint_position", "joint_velocity"])
    ap.add_argument("--policy-id", help="policy_id (default: the output folder's name)")
    ap.add_argument("--encoder-id", default="none", help="encoder.id: the feature source (default none)")
    ap.add_argument("--encoder-fingerprint", default="0", help="encoder.fingerprint (default 0: any)")
    args = ap.parse_args(argv)

    def go():
        def lists(scale, offset, what):
            def parse(text, flag):
                try:
                    return [float(x) for x in text.split(",")]
                except ValueError:
                    raise ConvertError(f"{flag}: expected comma-separated numbers, got {text!r}") from None
            s = parse(scale, f"--{what}-scale") if scale is not None else None
            o = parse(offset, f"--{what}-offset") if offset is not None else None
            if s is None and o is None:
                return None, None
            return (s if s is not None else [1.0] * len(o)), (o if o is not None else [0.0] * len(s))

        a_s, a_o = lists(args.action_scale, args.action_offset, "action")
        o_s, o_o = lists(args.obs_scale, args.obs_offset, "obs")
        cfg, state = convert(
            args.checkpoint, n_head=args.n_head, n_action_steps=args.n_action_steps, n_obs_steps=args.n_obs_steps,
            action_start=args.action_start, causal_attn=args.causal_attn, use_ema=args.use_ema,
            num_train_timesteps=args.num_train_timesteps, num_inference_steps=args.num_inference_steps,
            scheduler=args.scheduler, clip_sample=args.clip_sample, action_scale=a_s, action_offset=a_o,
            obs_scale=o_s, obs_offset=o_o, use_normalizer=not args.no_normalizer, dt=args.dt,
            action_space=args.action_space, policy_id=args.policy_id or policy_id_for(args.out, "diffusion-policy"),
            encoder_id=args.encoder_id, encoder_fingerprint=args.encoder_fingerprint,
            log=lambda msg: print(msg, file=sys.stderr))
        save_checkpoint(cfg, state, args.out)
        o, h, a = cfg["observation"], cfg["head"], cfg["action"]
        print(f"wrote {args.out}: diffusion, {o['frames']} obs steps x cond_dim {o['token_dim']}, decoder "
              f"{h['layers']} x {h['d_model']} ({h['heads']} heads, causal {h['causal_attn']}, cond encoder "
              f"{h['cond_encoder']}), horizon {h['horizon']}, actions [{h['action_start']}:"
              f"{h['action_start'] + a['chunk']}] x {a['dim']}, {h['scheduler']} {h['inference_steps']}/"
              f"{h['train_steps']} steps")
        return 0

    return run_main(go)


if __name__ == "__main__":
    sys.exit(main())
