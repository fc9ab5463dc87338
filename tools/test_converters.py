#!/usr/bin/python3
"""Tests of tools/convert_vqbet.py and tools/convert_diffusion_policy.py.

Builds small random-weight checkpoints in the official formats, written here
from torch.nn modules with the official module names (so the state-dict keys
and shapes are the official ones): VQ-BeT's BehaviorTransformer (minGPT GPT,
torchvision-style MLP heads) and VqVae (EncoderMLP decoder, residual-VQ
codebooks), and diffusion_policy's TransformerForDiffusion (nn.Transformer-
Decoder, MLP condition encoder, causal masks), plus a workspace checkpoint.
Converts them, computes the official inference with the independent
implementation below (argmax codes; DDIM / DDPM with diffusers semantics and
injected noise) and compares it with pp_policy_run on the converted
checkpoint (1e-4). Also checks that bad inputs fail with clear errors.

    /usr/bin/python3 tools/test_converters.py     (exit 0: pass, 1: fail, 77: skipped)

PP_POLICY_RUN names the pp_policy_run binary (default build/tools/pp_policy_run
of this repository)."""
import contextlib
import io
import math
import os
import re
import subprocess
import sys
import tempfile

try:
    import torch
    from torch import nn
    import torch.nn.functional as F
except Exception as e:  # noqa: BLE001
    print(f"SKIP: torch is not importable ({type(e).__name__}: {e})")
    sys.exit(77)

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import convert_diffusion_policy  # noqa: E402
import convert_vqbet  # noqa: E402
from convert_common import ConvertError  # noqa: E402
from patch_policy.checkpoint import load_policy, read_safetensors, write_safetensors  # noqa: E402

RUN = os.environ.get("PP_POLICY_RUN", os.path.join(os.path.dirname(HERE), "build", "tools", "pp_policy_run"))
TOL = 1e-4
FAILURES = []


def check(name, ok, detail=""):
    print(f"  {'ok  ' if ok else 'FAIL'} {name}{(': ' + detail) if detail else ''}")
    if not ok:
        FAILURES.append(name)


def close(name, got, want):
    got, want = got.double(), want.double()
    if got.shape != want.shape:
        check(name, False, f"shape {list(got.shape)} vs {list(want.shape)}")
        return
    err = (got - want).abs().max().item() if got.numel() else 0.0
    scale = max(1.0, want.abs().max().item())
    check(name, err <= TOL * scale, f"max |diff| {err:.2e} (|ref| max {want.abs().max().item():.2f})")


def randomize(module, seed, pos_scale=0.5):
    """Weights of moderate size, so every part of the computation matters."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in module.named_parameters():
            if p.numel() == 0:
                continue
            if name.endswith("pos_emb") or name.endswith("wpe.weight"):
                p.copy_(pos_scale * torch.randn(p.shape, generator=g))
            elif p.dim() >= 2:
                p.copy_(torch.randn(p.shape, generator=g) / p.shape[-1] ** 0.5)
            elif "ln" in (name.split(".")[-2] if "." in name else "") or "norm" in name:
                p.copy_((1.0 if name.endswith("weight") else 0.0) + 0.1 * torch.randn(p.shape, generator=g))
            else:
                p.copy_(0.1 * torch.randn(p.shape, generator=g))


def pp_run(ckpt, inputs, tmp, extra=()):
    inp, out = os.path.join(tmp, "in.safetensors"), os.path.join(tmp, "out.safetensors")
    write_safetensors(inp, inputs)
    r = subprocess.run([RUN, "--checkpoint", ckpt, "--in", inp, "--out", out, *extra], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"pp_policy_run failed ({r.returncode}): {r.stderr.strip()}")
    return read_safetensors(out)


def run_main(mod, argv):
    """A converter's main() in-process: (exit code, stdout + stderr)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        try:
            rc = mod.main(argv)
        except SystemExit as e:  # argparse errors
            rc = e.code
    return rc, buf.getvalue()


# ----------------------------------------------------------------------------
# VQ-BeT, official structure (vq_bet_official: minGPT GPT, MLP heads, VqVae)

class CausalSelfAttention(nn.Module):
    def __init__(self, e, heads, block):
        super().__init__()
        self.c_attn = nn.Linear(e, 3 * e)
        self.c_proj = nn.Linear(e, e)
        self.register_buffer("bias", torch.tril(torch.ones(block, block)).view(1, 1, block, block))
        self.heads = heads

    def forward(self, x):
        b, t, c = x.shape
        q, k, v = self.c_attn(x).split(c, dim=2)
        q, k, v = (z.view(b, t, self.heads, c // self.heads).transpose(1, 2) for z in (q, k, v))
        att = (q @ k.transpose(-2, -1)) / math.sqrt(k.shape[-1])
        att = att.masked_fill(self.bias[:, :, :t, :t] == 0, float("-inf")).softmax(dim=-1)
        return self.c_proj((att @ v).transpose(1, 2).reshape(b, t, c))


class GptMlp(nn.Module):
    def __init__(self, e, gelu):
        super().__init__()
        self.c_fc = nn.Linear(e, 4 * e)
        self.c_proj = nn.Linear(4 * e, e)
        self.gelu = gelu

    def forward(self, x):
        h = self.c_fc(x)
        if self.gelu == "tanh":  # the GPT's new_gelu
            h = 0.5 * h * (1.0 + torch.tanh(math.sqrt(2.0 / math.pi) * (h + 0.044715 * h ** 3)))
        else:
            h = F.gelu(h)
        return self.c_proj(h)


class GptBlock(nn.Module):
    def __init__(self, e, heads, block, gelu):
        super().__init__()
        self.ln_1 = nn.LayerNorm(e)
        self.attn = CausalSelfAttention(e, heads, block)
        self.ln_2 = nn.LayerNorm(e)
        self.mlp = GptMlp(e, gelu)

    def forward(self, x):
        x = x + self.attn(self.ln_1(x))
        return x + self.mlp(self.ln_2(x))


class Gpt(nn.Module):
    def __init__(self, input_dim, output_dim, e, layers, heads, block, gelu="tanh"):
        super().__init__()
        self.transformer = nn.ModuleDict(dict(
            wte=nn.Linear(input_dim, e), wpe=nn.Embedding(block, e), drop=nn.Dropout(0.1),
            h=nn.ModuleList([GptBlock(e, heads, block, gelu) for _ in range(layers)]), ln_f=nn.LayerNorm(e)))
        self.lm_head = nn.Linear(e, output_dim, bias=False)

    def forward(self, x):
        t = x.shape[1]
        h = self.transformer.drop(self.transformer.wte(x) + self.transformer.wpe(torch.arange(t))[None])
        for blk in self.transformer.h:
            h = blk(h)
        return self.lm_head(self.transformer.ln_f(h))


def tv_mlp(in_channels, hidden_channels):
    """torchvision.ops.MLP layout: (Linear, ReLU, Dropout) per hidden layer, then Linear, Dropout."""
    layers, prev = [], in_channels
    for h in hidden_channels[:-1]:
        layers += [nn.Linear(prev, h), nn.ReLU(), nn.Dropout(0.1)]
        prev = h
    layers += [nn.Linear(prev, hidden_channels[-1]), nn.Dropout(0.1)]
    return nn.Sequential(*layers)


class EncoderMLP(nn.Module):
    def __init__(self, input_dim, output_dim, hidden_dim=128, layer_num=1):
        super().__init__()
        layers = [nn.Linear(input_dim, hidden_dim), nn.ReLU()]
        for _ in range(layer_num):
            layers += [nn.Linear(hidden_dim, hidden_dim), nn.ReLU()]
        self.encoder = nn.Sequential(*layers)
        self.fc = nn.Linear(hidden_dim, output_dim)

    def forward(self, x):
        return self.fc(self.encoder(x))


class Codebook(nn.Module):
    def __init__(self, codes, dim, leading_one, seed):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        shape = (1, codes, dim) if leading_one else (codes, dim)
        self.register_buffer("initted", torch.tensor([True]))
        self.register_buffer("cluster_size", torch.rand(shape[:-1], generator=g))
        self.register_buffer("embed_avg", torch.randn(shape, generator=g))
        self.register_buffer("embed", torch.randn(shape, generator=g))

    def table(self):
        return self.embed.reshape(self.embed.shape[-2], self.embed.shape[-1])


class VqLayer(nn.Module):
    def __init__(self, codes, dim, leading_one, seed):
        super().__init__()
        self._codebook = Codebook(codes, dim, leading_one, seed)


class ResidualVq(nn.Module):
    def __init__(self, groups, codes, dim, leading_one, seed):
        super().__init__()
        self.layers = nn.ModuleList([VqLayer(codes, dim, leading_one, seed + g) for g in range(groups)])


class BehaviorTransformer(nn.Module):
    def __init__(self, gpt, output_dim, groups, codes, w, a, seq, hidden=(1024, 1024), seq_hidden=(512, 512)):
        super().__init__()
        self._gpt_model = gpt
        if seq:
            self._map_to_cbet_preds_bin1 = tv_mlp(output_dim, [*seq_hidden, codes])
            self._map_to_cbet_preds_bin2 = tv_mlp(output_dim + codes, [seq_hidden[0], codes])
        else:
            self._map_to_cbet_preds_bin = tv_mlp(output_dim, [*hidden, groups * codes])
        self._map_to_cbet_preds_offset = tv_mlp(output_dim, [*hidden, groups * codes * w * a])
        self.seq, self.G, self.C, self.W = seq, groups, codes, w


@torch.no_grad()
def official_vqbet(bet, decoder, rvq, act_scale, obs, goal, window):
    """BehaviorTransformer._predict at inference, argmax instead of sampling:
    the action window, code logits and codes of the newest step."""
    obs_seq = obs[None]
    if obs_seq.shape[1] < window:
        obs_seq = torch.cat([torch.tile(obs_seq[:, 0, :], (1, window - obs_seq.shape[1], 1)), obs_seq], dim=-2)
    if goal is None:
        gpt_input = obs_seq
    else:  # goal stacked on the feature axis (goal_dim != obs_dim), one goal for the window
        gpt_input = torch.cat([goal[None, None, :].expand(1, obs_seq.shape[1], -1), obs_seq], dim=-1)
    out = bet._gpt_model(gpt_input)
    r = out.reshape(-1, out.shape[-1])
    nt, g, c = r.shape[0], bet.G, bet.C
    if bet.seq:
        l1 = bet._map_to_cbet_preds_bin1(r)
        c1 = l1.argmax(dim=-1)
        l2 = bet._map_to_cbet_preds_bin2(torch.cat([r, F.one_hot(c1, c).float()], dim=1))
        c2 = l2.argmax(dim=-1)
        logits, codes = torch.stack([l1, l2], dim=1), torch.stack([c1, c2], dim=1)
    else:
        logits = bet._map_to_cbet_preds_bin(r).view(nt, g, c)
        codes = logits.argmax(dim=-1)
    offsets = bet._map_to_cbet_preds_offset(r).view(nt, g, c, -1)
    picked = offsets[torch.arange(nt)[:, None], torch.arange(g)[None, :], codes].sum(dim=1)
    latent = sum(rvq.layers[i]._codebook.table()[codes[:, i]] for i in range(g))
    decoded = (decoder(latent) * act_scale).view(nt, bet.W, -1)
    action = decoded + picked.view(nt, bet.W, -1)
    return action[-1], logits[-1], codes[-1]


def make_vqbet(tmp, name, *, obs_dim=12, goal_dim=0, e=32, layers=2, heads=4, block=10, groups=2, codes=8,
               latent=16, w=3, a=5, seq=False, gelu="tanh", leading_one=True, seed=0, wte_in=None):
    gpt = Gpt(wte_in or (obs_dim + goal_dim), 24, e, layers, heads, block, gelu)
    bet = BehaviorTransformer(gpt, 24, groups, codes, w, a, seq)
    randomize(bet, seed)
    dec = EncoderMLP(latent, w * a)
    enc = EncoderMLP(w * a, latent)
    randomize(dec, seed + 1)
    rvq = ResidualVq(groups, codes, latent, leading_one, seed + 2)
    opt = torch.optim.Adam(list(enc.parameters()) + list(dec.parameters()), lr=1e-3)
    d = os.path.join(tmp, name)
    os.makedirs(d, exist_ok=True)
    torch.save(bet.state_dict(), os.path.join(d, "cbet_model.pt"))
    torch.save({"encoder": enc.state_dict(), "decoder": dec.state_dict(), "optimizer": opt.state_dict(),
                "vq_embedding": rvq.state_dict()}, os.path.join(d, "trained_vqvae.pt"))
    for m in (bet, dec, rvq):
        m.eval()
    return d, bet, dec, rvq


def test_vqbet(tmp):
    print("VQ-BeT (vq_bet_official) -> vqbet head")
    window, act_scale = 4, 2.5
    cases = [
        # name, make kwargs, converter flags, frames given, goal
        ("plain", dict(seed=1), ["--action-window-size", "3"], [4, 2], False),
        ("sequential_goal_exact_gelu", dict(seed=5, seq=True, goal_dim=3, gelu="exact", leading_one=False),
         ["--action-dim", "5", "--goal-dim", "3", "--obs-dim", "12", "--sequentially-select", "--gelu", "exact"],
         [4, 1], True),
    ]
    g = torch.Generator().manual_seed(42)
    for name, kw, flags, frame_counts, with_goal in cases:
        d, bet, dec, rvq = make_vqbet(tmp, "vqbet_" + name, **kw)
        out = os.path.join(tmp, "ckpt_vqbet_" + name)
        rc, log = run_main(convert_vqbet, ["--cbet-model", os.path.join(d, "cbet_model.pt"),
                                           "--vqvae", os.path.join(d, "trained_vqvae.pt"), "--out", out,
                                           "--window-size", str(window), "--n-head", "4",
                                           "--act-scale", str(act_scale), *flags])
        check(f"{name}: convert exits 0", rc == 0, log.strip().splitlines()[-1] if log.strip() else "")
        if rc != 0:
            continue
        goal = torch.randn(3, generator=g) if with_goal else None
        for t in frame_counts:
            obs = torch.randn(t, 12, generator=g)
            want_a, want_l, want_c = official_vqbet(bet, dec, rvq, act_scale, obs, goal, window)
            inputs = {"features": obs[:, None, :]}
            if goal is not None:
                inputs["goal"] = goal
            got = pp_run(out, inputs, tmp, ["--argmax"])
            tag = f"{name}, {t} of {window} frames"
            ref = load_policy(out).predict(obs[None, :, None, :], goal=None if goal is None else goal[None],
                                           argmax=True)
            close(f"{tag}: actions, tools/patch_policy reference", ref["actions"][0], want_a)
            close(f"{tag}: code_logits", got["code_logits"], want_l)
            check(f"{tag}: codes", torch.equal(got["codes"], want_c), f"{got['codes'].tolist()} vs {want_c.tolist()}")
            close(f"{tag}: actions [W, A]", got["actions"], want_a)


# ----------------------------------------------------------------------------
# diffusion_policy, official structure (TransformerForDiffusion)

class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, x):
        half = self.dim // 2
        f = torch.exp(torch.arange(half) * -(math.log(10000) / (half - 1)))
        a = x[:, None] * f[None, :]
        return torch.cat((a.sin(), a.cos()), dim=-1)


class TransformerForDiffusion(nn.Module):
    """obs_as_cond=True, time_as_cond=True; n_cond_layers 0 (MLP) or > 0."""

    def __init__(self, input_dim, output_dim, horizon, n_obs_steps, cond_dim, n_layer, n_head, n_emb,
                 causal_attn, n_cond_layers=0):
        super().__init__()
        self._dummy_variable = nn.Parameter()  # diffusion_policy's ModuleAttrMixin
        t, t_cond = horizon, 1 + n_obs_steps
        self.input_emb = nn.Linear(input_dim, n_emb)
        self.pos_emb = nn.Parameter(torch.zeros(1, t, n_emb))
        self.drop = nn.Dropout(0.1)
        self.time_emb = SinusoidalPosEmb(n_emb)
        self.cond_obs_emb = nn.Linear(cond_dim, n_emb)
        self.cond_pos_emb = nn.Parameter(torch.zeros(1, t_cond, n_emb))
        if n_cond_layers > 0:
            layer = nn.TransformerEncoderLayer(n_emb, n_head, 4 * n_emb, 0.1, activation="gelu", batch_first=True,
                                               norm_first=True)
            self.encoder = nn.TransformerEncoder(layer, n_cond_layers)
        else:
            self.encoder = nn.Sequential(nn.Linear(n_emb, 4 * n_emb), nn.Mish(), nn.Linear(4 * n_emb, n_emb))
        layer = nn.TransformerDecoderLayer(n_emb, n_head, 4 * n_emb, 0.1, activation="gelu", batch_first=True,
                                           norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, n_layer)
        if causal_attn:
            m = (torch.triu(torch.ones(t, t)) == 1).transpose(0, 1)
            self.register_buffer("mask", m.float().masked_fill(~m, float("-inf")).masked_fill(m, 0.0))
            tt, ss = torch.meshgrid(torch.arange(t), torch.arange(t_cond), indexing="ij")
            m = tt >= (ss - 1)
            self.register_buffer("memory_mask", m.float().masked_fill(~m, float("-inf")).masked_fill(m, 0.0))
        else:
            self.mask = None
            self.memory_mask = None
        self.ln_f = nn.LayerNorm(n_emb)
        self.head = nn.Linear(n_emb, output_dim)

    def forward(self, sample, timestep, cond):
        ts = torch.tensor([timestep]).expand(sample.shape[0])
        time_emb = self.time_emb(ts).unsqueeze(1)
        cond_emb = torch.cat([time_emb, self.cond_obs_emb(cond)], dim=1)
        memory = self.encoder(self.drop(cond_emb + self.cond_pos_emb[:, :cond_emb.shape[1]]))
        x = self.drop(self.input_emb(sample) + self.pos_emb[:, :sample.shape[1]])
        x = self.decoder(tgt=x, memory=memory, tgt_mask=self.mask, memory_mask=self.memory_mask)
        return self.head(self.ln_f(x))


def alphas_cumprod(n):
    def abar(t):
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = torch.tensor([min(1 - abar((i + 1) / n) / abar(i / n), 0.999) for i in range(n)], dtype=torch.float32)
    return torch.cumprod(1.0 - betas, dim=0)


@torch.no_grad()
def official_sample(model, cond, noise, kind, train_steps, steps):
    """diffusers DDIM (eta 0, set_alpha_to_one) / DDPM (fixed_small) with
    "leading" timesteps, epsilon prediction, clip_sample; noise [1+steps,H,A]."""
    ac = alphas_cumprod(train_steps)
    ratio = train_steps // steps
    x = noise[0][None].clone()
    for i, t in enumerate(range((steps - 1) * ratio, -1, -ratio)):
        eps = model(x, t, cond)
        prev = t - ratio
        a_t = ac[t]
        a_prev = ac[prev] if prev >= 0 else torch.tensor(1.0)
        x0 = ((x - (1 - a_t) ** 0.5 * eps) / a_t ** 0.5).clamp(-1, 1)
        if kind == "ddim":
            x = a_prev ** 0.5 * x0 + (1 - a_prev) ** 0.5 * eps
        else:
            cur_alpha = a_t / a_prev
            cur_beta = 1 - cur_alpha
            x = (a_prev ** 0.5 * cur_beta / (1 - a_t)) * x0 + (cur_alpha ** 0.5 * (1 - a_prev) / (1 - a_t)) * x
            if t > 0:
                var = torch.clamp((1 - a_prev) / (1 - a_t) * cur_beta, min=1e-20)
                x = x + var ** 0.5 * noise[1 + i][None]
    return x[0]


def make_tfd(seed, causal, n_cond_layers=0, a=5, cond_dim=12, horizon=8, n_obs=3, e=32, layers=2, heads=4):
    m = TransformerForDiffusion(a, a, horizon, n_obs, cond_dim, layers, heads, e, causal, n_cond_layers)
    randomize(m, seed)
    with torch.no_grad():
        m.head.weight.mul_(0.3)  # moderate epsilon: few x0 at the clip
    return m.eval()


def diffusion_state_dict_case(tmp, g, name, horizon, kinds):
    """A plain TransformerForDiffusion state dict (causal, MLP condition
    encoder) -> convert -> pp_policy_run vs the official sampler, per
    (scheduler, steps, pp_policy_run flags) of `kinds`."""
    a, cond_dim, n_obs = 5, 12, 3
    n_act, start = min(3, horizon - n_obs + 1), n_obs - 1
    model = make_tfd(11, causal=True, horizon=horizon)
    slug = re.sub(r"\W+", "_", name)
    src = os.path.join(tmp, f"tfd_{slug}.pt")
    torch.save(model.state_dict(), src)
    out = os.path.join(tmp, f"ckpt_dp_{slug}")
    rc, log = run_main(convert_diffusion_policy, ["--checkpoint", src, "--out", out, "--n-head", "4",
                                                  "--n-action-steps", str(n_act), "--n-obs-steps", str(n_obs),
                                                  "--scheduler", "ddim", "--num-inference-steps", "10"])
    check(f"{name}: convert exits 0", rc == 0, log.strip().splitlines()[-1] if log.strip() else "")
    if rc != 0:
        return
    obs = torch.randn(n_obs, cond_dim, generator=g)
    for kind, steps, extra in kinds:
        noise = torch.randn(1 + steps, horizon, a, generator=g)
        want = official_sample(model, obs[None], noise, kind, 100, steps)[start:start + n_act]
        tag = f"{name}, {kind} {steps} steps: actions [{start}:{start + n_act}]"
        ref = load_policy(out).predict(obs[None, :, None, :], noise=noise[None], steps=steps, scheduler=kind)
        close(f"{tag}, tools/patch_policy reference", ref["actions"][0], want)
        got = pp_run(out, {"features": obs[:, None, :], "noise": noise}, tmp, extra)
        close(tag, got["actions"], want)


def test_diffusion(tmp):
    print("diffusion_policy TransformerForDiffusion -> diffusion head")
    g = torch.Generator().manual_seed(7)
    # 1. plain state dict, causal, DDIM 10 steps, and DDPM 20 steps through pp_policy_run's overrides. The
    # horizon (4) is at most 1 + n_obs_steps.
    diffusion_state_dict_case(tmp, g, "state dict, causal", 4,
                              [("ddim", 10, []), ("ddpm", 20, ["--scheduler", "ddpm", "--steps", "20"])])
    # the usual diffusion_policy shape: a horizon longer than 1 + n_obs_steps
    diffusion_state_dict_case(tmp, g, "state dict, causal, horizon 16", 16, [("ddim", 10, [])])

    a, cond_dim, horizon, n_obs, n_act = 5, 12, 4, 3, 2
    start = n_obs - 1

    # 2. workspace checkpoint: EMA weights, non-causal, cfg (n_head, n_action_steps, DDPM 100 steps), normalizer
    ema, plain = make_tfd(21, causal=False, horizon=horizon), make_tfd(22, causal=False, horizon=horizon)
    a_scale, a_off = torch.rand(a, generator=g) + 0.5, 0.3 * torch.randn(a, generator=g)
    o_scale, o_off = torch.rand(cond_dim, generator=g) + 0.5, 0.3 * torch.randn(cond_dim, generator=g)

    def policy_sd(m):
        sd = {"_dummy_variable": torch.empty(0), "mask_generator._dummy_variable": torch.empty(0)}
        sd.update({"model." + k: v for k, v in m.state_dict().items()})
        for key, s, o in (("action", a_scale, a_off), ("obs", o_scale, o_off)):
            p = f"normalizer.params_dict.{key}."
            sd.update({p + "scale": s, p + "offset": o, p + "input_stats.min": -torch.ones_like(s),
                       p + "input_stats.max": torch.ones_like(s), p + "input_stats.mean": torch.zeros_like(s),
                       p + "input_stats.std": torch.ones_like(s)})
        return sd

    cfg = {"n_obs_steps": n_obs, "n_action_steps": n_act,
           "policy": {"_target_": "diffusion_policy.policy.diffusion_transformer_lowdim_policy."
                                  "DiffusionTransformerLowdimPolicy",
                      "model": {"_target_": "TransformerForDiffusion", "n_head": 4, "causal_attn": False,
                                "time_as_cond": True, "n_cond_layers": 0},
                      "noise_scheduler": {"_target_": "diffusers.schedulers.scheduling_ddpm.DDPMScheduler",
                                          "num_train_timesteps": 100, "beta_schedule": "squaredcos_cap_v2",
                                          "variance_type": "fixed_small", "clip_sample": True,
                                          "prediction_type": "epsilon"},
                      "obs_as_cond": True, "pred_action_steps_only": False, "n_action_steps": n_act,
                      "n_obs_steps": n_obs, "num_inference_steps": 100}}
    ws = os.path.join(tmp, "latest.ckpt")
    torch.save({"cfg": cfg, "state_dicts": {"model": policy_sd(plain), "ema_model": policy_sd(ema),
                                            "optimizer": {"state": {}, "param_groups": []}},
                "pickles": {"_output_dir": "/nowhere"}}, ws)
    out = os.path.join(tmp, "ckpt_dp_workspace")
    rc, log = run_main(convert_diffusion_policy, ["--checkpoint", ws, "--out", out, "--use-ema"])
    check("workspace, EMA: convert exits 0 (sizes from cfg)", rc == 0,
          log.strip().splitlines()[-1] if log.strip() else "")
    if rc == 0:
        import json
        with open(os.path.join(out, "config.json")) as f:
            c = json.load(f)
        h = c["head"]
        check("workspace: config from cfg and weights",
              (h["scheduler"], h["inference_steps"], h["causal_attn"], h["heads"], c["action"]["chunk"]) ==
              ("ddpm", 100, False, 4, n_act), f"{h['scheduler']} {h['inference_steps']} causal {h['causal_attn']}")
        obs = torch.randn(n_obs, cond_dim, generator=g)
        noise = torch.randn(101, horizon, a, generator=g)
        nobs = obs * o_scale + o_off
        want = (official_sample(ema, nobs[None], noise, "ddpm", 100, 100)[start:start + n_act] - a_off) / a_scale
        got = pp_run(out, {"features": obs[:, None, :], "noise": noise}, tmp)
        close("workspace, EMA, non-causal, normalizers, ddpm 100 steps: actions", got["actions"], want)
        other = (official_sample(plain, nobs[None], noise, "ddpm", 100, 100)[start:start + n_act] - a_off) / a_scale
        check("workspace: the EMA weights were taken", (got["actions"] - other).abs().max().item() > 1e-3)

    # 3. a workspace whose cfg is of a class not installed here (as an OmegaConf cfg without omegaconf)
    fake = type(sys)("pp_test_missing_cfg_module")
    fake.Cfg = type("Cfg", (), {"__module__": "pp_test_missing_cfg_module"})
    sys.modules[fake.__name__] = fake
    try:
        ws2 = os.path.join(tmp, "stub_cfg.ckpt")
        torch.save({"cfg": fake.Cfg(), "state_dicts": {"model": policy_sd(plain)}}, ws2)
    finally:
        del sys.modules[fake.__name__]
    rc, log = run_main(convert_diffusion_policy, ["--checkpoint", ws2, "--out", os.path.join(tmp, "ckpt_dp_stub"),
                                                  "--n-head", "4", "--n-action-steps", str(n_act)])
    check("workspace with an unreadable cfg class: converts with flags, says so",
          rc == 0 and "could not be read" in log, log.strip().splitlines()[0] if log.strip() else "")


# ----------------------------------------------------------------------------
# errors

def test_errors(tmp):
    print("errors")
    d, bet, _, _ = make_vqbet(tmp, "vqbet_err", seed=3)
    sd = torch.load(os.path.join(d, "cbet_model.pt"))
    key = "_gpt_model.transformer.h.1.ln_2.weight"
    del sd[key]
    bad = os.path.join(tmp, "cbet_missing.pt")
    torch.save(sd, bad)
    base = ["--vqvae", os.path.join(d, "trained_vqvae.pt"), "--out", os.path.join(tmp, "ckpt_err"),
            "--window-size", "4", "--n-head", "4", "--action-window-size", "3"]
    r = subprocess.run([sys.executable, os.path.join(HERE, "convert_vqbet.py"), "--cbet-model", bad, *base],
                       capture_output=True, text=True)
    check("missing key in cbet_model.pt: non-zero exit naming file and key",
          r.returncode != 0 and key in r.stderr and bad in r.stderr, r.stderr.strip())

    rc, log = run_main(convert_vqbet, ["--cbet-model", os.path.join(d, "cbet_model.pt"), *base, "--goal-dim", "12"])
    check("goal_dim == obs_dim: unsupported", rc != 0 and "unsupported" in log and "goal_dim 12 == obs_dim" in log,
          log.strip())

    vq = torch.load(os.path.join(d, "trained_vqvae.pt"))
    vq["vq_embedding"]["project_in.weight"] = torch.zeros(16, 8)
    badvq = os.path.join(tmp, "vqvae_project_in.pt")
    torch.save(vq, badvq)
    try:
        convert_vqbet.convert(os.path.join(d, "cbet_model.pt"), badvq, window_size=4, n_head=4,
                              action_window_size=3)
        check("project_in in vq_embedding: unsupported", False, "no error")
    except ConvertError as e:
        check("project_in in vq_embedding: unsupported (convert() raises ConvertError)",
              "project_in" in str(e) and "unsupported" in str(e), str(e))

    try:
        convert_vqbet.convert(os.path.join(d, "cbet_model.pt"), os.path.join(d, "trained_vqvae.pt"), window_size=4,
                              n_head=4, action_window_size=4)
        check("action window not dividing the decoder output", False, "no error")
    except ConvertError as e:
        check("action window not dividing the decoder output", "does not divide" in str(e), str(e))

    enc = make_tfd(31, causal=True, n_cond_layers=1, horizon=4)
    src = os.path.join(tmp, "tfd_enc.pt")
    torch.save(enc.state_dict(), src)
    rc, log = run_main(convert_diffusion_policy, ["--checkpoint", src, "--out", os.path.join(tmp, "ckpt_err2"),
                                                  "--n-head", "4", "--n-action-steps", "3"])
    check("TransformerEncoder condition encoder: unsupported, names n_cond_layers",
          rc != 0 and "n_cond_layers" in log and "encoder.layers.0" in log, log.strip())

    src = os.path.join(tmp, "tfd_state_dict_causal.pt")
    rc, log = run_main(convert_diffusion_policy, ["--checkpoint", src, "--out", os.path.join(tmp, "ckpt_err3"),
                                                  "--n-action-steps", "3"])
    check("diffusion without --n-head: required", rc != 0 and "--n-head is required" in log, log.strip())
    rc, log = run_main(convert_diffusion_policy, ["--checkpoint", src, "--out", os.path.join(tmp, "ckpt_err4"),
                                                  "--n-head", "4", "--n-action-steps", "7"])
    check("n_action_steps beyond the horizon", rc != 0 and "horizon 4" in log, log.strip())


def main():
    if not os.access(RUN, os.X_OK):
        print(f"FAIL: pp_policy_run not found at {RUN} (build it, or set PP_POLICY_RUN)")
        return 1
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory(prefix="pp_convert_") as tmp:
        for t in (test_vqbet, test_diffusion, test_errors):
            try:
                t(tmp)
            except Exception as e:  # noqa: BLE001
                import traceback
                traceback.print_exc()
                check(f"{t.__name__} raised {type(e).__name__}", False, str(e))
    if FAILURES:
        print(f"FAILED: {len(FAILURES)} check(s): {', '.join(FAILURES)}")
        return 1
    print("PASSED")
    return 0


if __name__ == "__main__":
    sys.exit(main())
