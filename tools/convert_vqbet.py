#!/usr/bin/python3
"""Converts an official VQ-BeT checkpoint (jayLEE0301/vq_bet_official) into a
Patch Policy checkpoint folder (config.json + model.safetensors) with a
"vqbet" head, for one observation token per frame (P = 1: the state vector,
or any per-frame feature vector the GPT was trained on).

Inputs: cbet_model.pt (BehaviorTransformer.state_dict(): the GPT under
`_gpt_model.`, the code and offset heads `_map_to_cbet_preds_*`) and
trained_vqvae.pt (a dict with the action decoder under "decoder" and the
residual VQ under "vq_embedding"). Every size is read from the tensor shapes
except the number of attention heads (--n-head), the observation window
(--window-size) and the split of the decoder output into action window x
action dim (give --action-window-size or --action-dim). act_scale and
goal_dim are config values of the official run; pass them when they were set.

    tools/convert_vqbet.py --cbet-model RUN/cbet_model.pt --vqvae RUN/trained_vqvae.pt \\
        --window-size 10 --n-head 6 --action-window-size 1 --out ckpt/vqbet-kitchen

See docs/CONVERTERS.md."""
import argparse
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from convert_common import (ConvertError, StateDict, config_header, is_mapping, load_torch_file, policy_id_for,  # noqa: E402
                            put_mlp, run_main, save_checkpoint, take_mlp)

GPT = "_gpt_model."
VQ_IGNORED = ("initted", "cluster_size", "embed_avg")


def _load(src, origin):
    if isinstance(src, (str, os.PathLike)):
        return load_torch_file(os.fspath(src)), os.fspath(src)
    return src, origin


def _gpt(sd, n_head, gelu):
    """The minGPT/nanoGPT trunk under `_gpt_model.`: (trunk config part, tensors)."""
    wte = sd.get("transformer.wte.weight", [None, None], "GPT input embedding wte")
    e, in_dim = int(wte.shape[0]), int(wte.shape[1])
    out = {"trunk.input.weight": wte, "trunk.input.bias": sd.get("transformer.wte.bias", [e])}
    wpe = sd.get("transformer.wpe.weight", [None, e], "GPT position embedding wpe (block_size x n_embd)")
    out["trunk.pos_embed"] = wpe
    layers = sd.indices("transformer.h")
    if layers != list(range(len(layers))):
        raise ConvertError(f"{sd.origin}: GPT blocks '{sd.full('transformer.h')}.<i>' are not numbered 0..n-1: {layers}")
    hidden = None
    for i in layers:
        p, q = f"transformer.h.{i}.", f"trunk.blocks.{i}."
        if hidden is None:
            hidden = int(sd.get(p + "mlp.c_fc.weight", [None, e], "GPT MLP c_fc").shape[0])
        shapes = {"ln_1.weight": [e], "ln_1.bias": [e], "attn.c_attn.weight": [3 * e, e], "attn.c_attn.bias": [3 * e],
                  "attn.c_proj.weight": [e, e], "attn.c_proj.bias": [e], "ln_2.weight": [e], "ln_2.bias": [e],
                  "mlp.c_fc.weight": [hidden, e], "mlp.c_fc.bias": [hidden], "mlp.c_proj.weight": [e, hidden],
                  "mlp.c_proj.bias": [e]}
        for k, s in shapes.items():
            out[q + k] = sd.get(p + k, s, f"GPT block {i}")
        for buf in ("attn.bias", "attn.masked_bias"):  # the causal-mask buffer of minGPT/nanoGPT
            sd.ignore(p + buf)
    out["trunk.ln_f.weight"] = sd.get("transformer.ln_f.weight", [e], "GPT final LayerNorm")
    out["trunk.ln_f.bias"] = sd.get("transformer.ln_f.bias", [e], "GPT final LayerNorm")
    lm = sd.get("lm_head.weight", [None, e], "GPT lm_head (n_embd -> output_dim)")
    if sd.has("lm_head.bias"):
        raise ConvertError(f"{sd.origin}: key '{sd.full('lm_head.bias')}': an lm_head with a bias is not supported "
                           f"(the official GPT's lm_head has bias=False)")
    out["trunk.lm_head.weight"] = lm
    if n_head is None or n_head < 1 or e % n_head != 0:
        raise ConvertError(f"--n-head: expected a divisor of n_embd {e} (from {sd.full('transformer.wte.weight')}), "
                           f"got {n_head}")
    trunk = {"d_model": e, "layers": len(layers), "heads": n_head, "mlp_hidden": hidden or 4 * e,
             "activation": "gelu_tanh" if gelu == "tanh" else "gelu", "eps": 1e-5, "mask": "block_causal",
             "max_positions": int(wpe.shape[0]), "final_norm": True, "output_dim": int(lm.shape[0])}
    return trunk, out, in_dim


def _codebooks(vq, origin):
    sd = StateDict(vq, origin)
    proj = [k for k in sd.t if k.startswith("project_in") or k.startswith("project_out") or ".project_" in k]
    if proj:
        raise ConvertError(f"{origin}: key '{proj[0]}': a residual VQ with project_in/project_out (codebook_dim != "
                           f"dim) is unsupported")
    groups = sd.indices("layers")
    if not groups:
        raise ConvertError(f"{origin}: missing key 'layers.0._codebook.embed' (the residual VQ codebooks)")
    if groups != list(range(len(groups))):
        raise ConvertError(f"{origin}: residual VQ layers are not numbered 0..n-1: {groups}")
    books = []
    for g in groups:
        k = f"layers.{g}._codebook.embed"
        emb = sd.get(k, None, f"codebook of residual VQ layer {g}")
        while emb.dim() > 2 and emb.shape[0] == 1:
            emb = emb[0]
        if emb.dim() != 2:
            raise ConvertError(f"{origin}: key '{k}': expected shape [codes, latent] or [1, codes, latent], got "
                               f"{list(sd.t[k].shape)} (separate codebooks per head are unsupported)")
        if books and emb.shape != books[0].shape:
            raise ConvertError(f"{origin}: key '{k}': expected shape {list(books[0].shape)} (as layer 0), got "
                               f"{list(emb.shape)}")
        books.append(emb)
        for name in VQ_IGNORED:
            sd.ignore(f"layers.{g}._codebook.{name}")
    left = sd.unused()
    if left:
        raise ConvertError(f"{origin}: unsupported residual VQ key(s): {', '.join(left[:8])}")
    return torch.stack(books)


def _decoder(dec, origin, latent):
    sd = StateDict(dec, origin)
    layers, hidden, prev = take_mlp(sd, "encoder", latent, "EncoderMLP decoder")
    w = sd.get("fc.weight", [None, prev], "EncoderMLP decoder output layer fc")
    b = sd.get("fc.bias", [w.shape[0]], "EncoderMLP decoder output layer fc")
    left = sd.unused()
    if left:
        raise ConvertError(f"{origin}: unexpected decoder key(s): {', '.join(left[:8])}")
    return layers + [(w, b)], hidden + [prev], int(w.shape[0])


def convert(cbet, vqvae, *, window_size, n_head, action_window_size=None, action_dim=None, goal_dim=0,
            obs_dim=None, act_scale=1.0, sequentially_select=None, gelu="tanh", dt=0.1,
            action_space="ee_delta_pose", policy_id="vqbet", encoder_id="none", encoder_fingerprint="0",
            cbet_origin="cbet_model.pt", vqvae_origin="trained_vqvae.pt"):
    """Converts the official VQ-BeT state dicts.

    cbet, vqvae: paths of cbet_model.pt / trained_vqvae.pt, or the loaded
    objects (then cbet_origin / vqvae_origin name them in errors).
    window_size: the official obs_window_size (our observation.frames).
    n_head: the GPT's n_head. action_window_size / action_dim: the official
    act_window_size / act_dim (one is enough; the decoder's output width is
    their product). goal_dim: the official goal_dim (0: unconditional; a goal
    stacked on the feature axis maps to our vector goal; goal_dim == obs_dim,
    goal frames prepended in time, is unsupported). obs_dim: optional check.
    sequentially_select: None infers it from the keys, True/False asserts it.

    Returns (config dict, state dict of our tensor names -> float32 tensors).
    Raises ConvertError with the file, the key, expected and actual shape."""
    cbet, cbet_origin = _load(cbet, cbet_origin)
    vqvae, vqvae_origin = _load(vqvae, vqvae_origin)
    root = StateDict(cbet, cbet_origin)
    for p in ("_resnet_header.", "resnet."):
        if any(k.startswith(p) for k in root.t):
            raise ConvertError(f"{cbet_origin}: keys '{p}*': visual_input=True checkpoints (ResNet inside the policy) "
                               f"are unsupported")
    if not any(k.startswith(GPT) for k in root.t):
        raise ConvertError(f"{cbet_origin}: missing key '{GPT}transformer.wte.weight' (no '{GPT}*' keys: is this "
                           f"BehaviorTransformer.state_dict(), i.e. cbet_model.pt?)")
    gsd = StateDict(cbet, cbet_origin, GPT)
    trunk, state, in_dim = _gpt(gsd, n_head, gelu)
    r = trunk["output_dim"]

    # goal and observation widths
    goal_dim = int(goal_dim or 0)
    if goal_dim < 0:
        raise ConvertError(f"--goal-dim: expected >= 0, got {goal_dim}")
    if goal_dim > 0 and (in_dim == goal_dim or obs_dim == goal_dim):
        raise ConvertError(f"goal_dim {goal_dim} == obs_dim {obs_dim or in_dim}: the official VQ-BeT then prepends "
                           f"the goal frames to the observation frames in time (GOAL_SPEC.concat); this is "
                           f"unsupported by our format (only a goal vector stacked on the feature axis is)")
    od = in_dim - goal_dim
    if od <= 0:
        raise ConvertError(f"{cbet_origin}: key '{GPT}transformer.wte.weight': input width {in_dim} must exceed "
                           f"--goal-dim {goal_dim}")
    if obs_dim is not None and obs_dim != od:
        raise ConvertError(f"{cbet_origin}: key '{GPT}transformer.wte.weight': expected input width obs_dim + "
                           f"goal_dim = {obs_dim} + {goal_dim} = {obs_dim + goal_dim}, got {in_dim}")
    if goal_dim > 0 and od == goal_dim:
        raise ConvertError(f"{cbet_origin}: key '{GPT}transformer.wte.weight': input width {in_dim} = 2 x goal_dim "
                           f"{goal_dim}: with obs_dim == goal_dim the official model would not stack the goal on the "
                           f"feature axis; check --goal-dim")
    if window_size is None or window_size < 1:
        raise ConvertError(f"--window-size: expected a positive integer (obs_window_size), got {window_size}")
    if window_size > trunk["max_positions"]:
        raise ConvertError(f"--window-size {window_size} exceeds the GPT block_size {trunk['max_positions']} "
                           f"({GPT}transformer.wpe.weight rows)")

    # heads
    seq = root.has("_map_to_cbet_preds_bin1.0.weight") or bool(root.indices("_map_to_cbet_preds_bin1"))
    plain = bool(root.indices("_map_to_cbet_preds_bin"))
    if seq and plain:
        raise ConvertError(f"{cbet_origin}: both '_map_to_cbet_preds_bin.*' and '_map_to_cbet_preds_bin1.*' keys")
    if not seq and not plain:
        raise ConvertError(f"{cbet_origin}: missing key '_map_to_cbet_preds_bin.0.weight' (or, with "
                           f"sequentially_select, '_map_to_cbet_preds_bin1.0.weight')")
    if sequentially_select is not None and bool(sequentially_select) != seq:
        raise ConvertError(f"{cbet_origin}: --sequentially-select given but the checkpoint has "
                           f"{'_map_to_cbet_preds_bin1/2' if seq else '_map_to_cbet_preds_bin'} keys "
                           f"(sequentially_select={seq})")
    head = {"type": "vqbet"}
    if seq:
        b1, h1, codes = take_mlp(root, "_map_to_cbet_preds_bin1", r, "code head bin1")
        b2, h2, c2 = take_mlp(root, "_map_to_cbet_preds_bin2", r + codes, "code head bin2 (input: GPT output + "
                                                                          "one-hot of code 1)")
        if c2 != codes:
            raise ConvertError(f"{cbet_origin}: '_map_to_cbet_preds_bin2': expected {codes} outputs (as bin1), "
                               f"got {c2}")
        put_mlp(state, "head.bin1", b1)
        put_mlp(state, "head.bin2", b2)
        head_hidden = {"bin1_hidden": h1, "bin2_hidden": h2}
    else:
        b, hb, gc = take_mlp(root, "_map_to_cbet_preds_bin", r, "code head")
        put_mlp(state, "head.bin", b)
        head_hidden = {"bin_hidden": hb}
    off, ho, off_out = take_mlp(root, "_map_to_cbet_preds_offset", r, "offset head")
    put_mlp(state, "head.offset", off)
    left = sorted(set(root.unused()) - set(gsd.used))
    if left:
        raise ConvertError(f"{cbet_origin}: unexpected key(s): {', '.join(left[:8])}"
                           + (f" (+{len(left) - 8} more)" if len(left) > 8 else ""))

    # VQ-VAE: codebooks and decoder
    if not is_mapping(vqvae) or "vq_embedding" not in vqvae or "decoder" not in vqvae:
        have = list(vqvae.keys()) if is_mapping(vqvae) else type(vqvae).__name__
        raise ConvertError(f"{vqvae_origin}: expected a dict with 'decoder' and 'vq_embedding' (VqVae.state_dict()), "
                           f"got {have}")
    books = _codebooks(vqvae["vq_embedding"], f"{vqvae_origin}[vq_embedding]")
    groups, codes_vq, latent = (int(s) for s in books.shape)
    if seq:
        if groups != 2:
            raise ConvertError(f"{vqvae_origin}[vq_embedding]: sequentially_select needs 2 residual VQ layers, "
                               f"got {groups}")
        if codes != codes_vq:
            raise ConvertError(f"{cbet_origin}: '_map_to_cbet_preds_bin1': expected {codes_vq} outputs (vqvae_n_embed "
                               f"of {vqvae_origin}), got {codes}")
    elif gc != groups * codes_vq:
        raise ConvertError(f"{cbet_origin}: '_map_to_cbet_preds_bin': expected groups x codes = {groups} x {codes_vq} "
                           f"= {groups * codes_vq} outputs, got {gc}")
    dec, hd, wa = _decoder(vqvae["decoder"], f"{vqvae_origin}[decoder]", latent)
    if action_window_size is None and action_dim is None:
        raise ConvertError(f"{vqvae_origin}[decoder]: the decoder outputs action_window_size x action_dim = {wa}: "
                           f"give --action-window-size or --action-dim")
    if action_window_size is not None and action_dim is not None:
        if action_window_size * action_dim != wa:
            raise ConvertError(f"{vqvae_origin}[decoder]: key 'fc.weight': expected {action_window_size} x "
                               f"{action_dim} = {action_window_size * action_dim} outputs, got {wa}")
        w, a = action_window_size, action_dim
    elif action_window_size is not None:
        if action_window_size < 1 or wa % action_window_size:
            raise ConvertError(f"--action-window-size {action_window_size} does not divide the decoder output {wa}")
        w, a = action_window_size, wa // action_window_size
    else:
        if action_dim < 1 or wa % action_dim:
            raise ConvertError(f"--action-dim {action_dim} does not divide the decoder output {wa}")
        w, a = wa // action_dim, action_dim
    if off_out != groups * codes_vq * w * a:
        raise ConvertError(f"{cbet_origin}: '_map_to_cbet_preds_offset': expected groups x codes x window x "
                           f"action_dim = {groups} x {codes_vq} x {w} x {a} = {groups * codes_vq * w * a} outputs, "
                           f"got {off_out}")
    state["head.codebooks"] = books.contiguous()
    put_mlp(state, "head.decoder", dec)
    head.update({"groups": groups, "codes": codes_vq, "latent": latent, "act_scale": float(act_scale),
                 "sequential_select": seq})
    head.update(head_hidden)
    head.update({"offset_hidden": ho, "decoder_hidden": hd})

    cfg = {
        **config_header(policy_id, encoder_id, encoder_fingerprint),
        "observation": {"frames": int(window_size), "views": 1, "tokens": "cls", "token_dim": od,
                        "goal": "vector" if goal_dim > 0 else "none", "goal_dim": goal_dim, "proprio_dim": 0},
        "action": {"dim": a, "chunk": w, "dt": float(dt), "space": action_space, "scale": [1.0] * a,
                   "offset": [0.0] * a},
        "trunk": trunk,
        "head": head,
    }
    return cfg, state


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--cbet-model", required=True, help="cbet_model.pt (BehaviorTransformer.state_dict())")
    ap.add_argument("--vqvae", required=True, help="trained_vqvae.pt (VqVae.state_dict())")
    ap.add_argument("--out", required=True, help="output checkpoint folder")
    ap.add_argument("--window-size", "--obs-window-size", dest="window_size", type=int, required=True,
                    help="obs_window_size (official window_size): frames per inference")
    ap.add_argument("--n-head", type=int, required=True, help="GPT n_head (not inferable from the weights)")
    ap.add_argument("--action-window-size", "--act-window-size", dest="action_window_size", type=int,
                    help="act_window_size (action chunk length); this or --action-dim is required")
    ap.add_argument("--action-dim", "--act-dim", dest="action_dim", type=int, help="act_dim")
    ap.add_argument("--goal-dim", type=int, default=0, help="goal_dim (default 0: unconditional)")
    ap.add_argument("--obs-dim", type=int, help="obs_dim, to check against the weights (optional)")
    ap.add_argument("--act-scale", type=float, default=1.0, help="vqvae_model.act_scale (default 1.0)")
    ap.add_argument("--sequentially-select", action="store_true", default=None,
                    help="assert sequentially_select (it is inferred from the keys anyway)")
    ap.add_argument("--gelu", choices=["tanh", "exact"], default="tanh", help="GPT MLP GELU (default tanh)")
    ap.add_argument("--dt", type=float, default=0.1, help="seconds per action step (default 0.1)")
    ap.add_argument("--action-space", default="ee_delta_pose",
                    choices=["ee_delta_pose", "ee_absolute_pose", "joint_position", "joint_velocity"])
    ap.add_argument("--policy-id", help="policy_id (default: the output folder's name)")
    ap.add_argument("--encoder-id", default="none", help="encoder.id: the feature source (default none)")
    ap.add_argument("--encoder-fingerprint", default="0", help="encoder.fingerprint (default 0: any)")
    args = ap.parse_args(argv)

    def go():
        cfg, state = convert(args.cbet_model, args.vqvae, window_size=args.window_size, n_head=args.n_head,
                             action_window_size=args.action_window_size, action_dim=args.action_dim,
                             goal_dim=args.goal_dim, obs_dim=args.obs_dim, act_scale=args.act_scale,
                             sequentially_select=args.sequentially_select, gelu=args.gelu, dt=args.dt,
                             action_space=args.action_space,
                             policy_id=args.policy_id or policy_id_for(args.out, "vqbet"),
                             encoder_id=args.encoder_id, encoder_fingerprint=args.encoder_fingerprint)
        save_checkpoint(cfg, state, args.out)
        o, t, h, a = cfg["observation"], cfg["trunk"], cfg["head"], cfg["action"]
        print(f"wrote {args.out}: vqbet, window {o['frames']} x token_dim {o['token_dim']}"
              f"{' + goal ' + str(o['goal_dim']) if o['goal_dim'] else ''}, GPT {t['layers']} x {t['d_model']} "
              f"({t['heads']} heads, block {t['max_positions']}, out {t['output_dim']}), {h['groups']} x "
              f"{h['codes']} codes (latent {h['latent']}{', sequential' if h['sequential_select'] else ''}), "
              f"actions {a['chunk']} x {a['dim']}, act_scale {h['act_scale']}")
        return 0

    return run_main(go)


if __name__ == "__main__":
    sys.exit(main())
