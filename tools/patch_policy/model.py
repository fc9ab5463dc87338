"""The Patch Policy architecture (reference, PyTorch): a GPT trunk over all
patch tokens of a window of T frames with a block-causal mask, and a VQ-BeT
or a Diffusion Policy head. The C++ engine (common/models/policy*) computes
exactly this; tests/data/policy holds goldens written from it.

Shapes: features [B, T, P, D] (P = views x grid_h x grid_w patch tokens per
frame, or one token per view for the global baselines), image goal
[B, P, D], vector goal [B, goal_dim], proprio [B, T, proprio_dim].
State-dict keys equal the safetensors keys of the checkpoint format
(docs/POLICY_CHECKPOINT.md)."""
import math

import torch
from torch import nn
import torch.nn.functional as F


def _act(name):
    if name == "gelu_tanh":
        return lambda x: F.gelu(x, approximate="tanh")
    if name == "gelu":
        return F.gelu
    raise ValueError(f"trunk.activation: expected gelu or gelu_tanh, got {name!r}")


def compressed_grid(obs):
    """The patch grid the trunk sees after observation.compress."""
    c = obs.get("compress", {"type": "none"})
    kind = c.get("type", "none")
    if kind == "none":
        return obs["grid_h"], obs["grid_w"]
    if kind == "avg_pool":
        return c["grid_h"], c["grid_w"]
    if kind == "conv":
        k, s = c["kernel"], c.get("stride", c["kernel"])
        return (obs["grid_h"] - k) // s + 1, (obs["grid_w"] - k) // s + 1
    raise ValueError(f"observation.compress.type: expected none, avg_pool or conv, got {kind!r}")


def trunk_token_dim(obs):
    c = obs.get("compress", {"type": "none"})
    return c["channels"] if c.get("type", "none") == "conv" else obs["token_dim"]


def tokens_per_frame(obs):
    """Tokens per frame the trunk sees (after compression)."""
    views = obs.get("views", 1)
    if obs.get("tokens", "patches") == "patches":
        gh, gw = compressed_grid(obs)
        return views * gh * gw
    return views


def input_dim(obs):
    goal = obs.get("goal", "none")
    d = trunk_token_dim(obs)
    g = {"none": 0, "image": d, "vector": obs.get("goal_dim", 0)}[goal]
    return g + d + obs.get("proprio_dim", 0)


class Compressor(nn.Module):
    """observation.compress: each view's [grid_h, grid_w, D] patch grid
    average-pooled to [k_h, k_w] (adaptive_avg_pool2d bins) or through a
    learned Conv2d(D, channels, kernel, stride) (+ optional GELU), before the
    trunk. Applied to the observation features and to an image goal alike."""

    def __init__(self, obs):
        super().__init__()
        c = obs.get("compress", {"type": "none"})
        self.kind = c.get("type", "none")
        self.views, self.gh, self.gw, self.d = obs.get("views", 1), obs["grid_h"], obs["grid_w"], obs["token_dim"]
        self.out_grid = compressed_grid(obs)
        if self.kind == "conv":
            k, s = c["kernel"], c.get("stride", c["kernel"])
            self.conv = nn.Conv2d(self.d, c["channels"], k, s)
            act = c.get("activation", "none")
            if act not in ("none", "gelu"):
                raise ValueError(f"observation.compress.activation: expected none or gelu, got {act!r}")
            self.act = act

    def forward(self, x):
        """x [..., views * grid_h * grid_w, D] -> [..., views * out_h * out_w, D']."""
        if self.kind == "none":
            return x
        lead = x.shape[:-2]
        g = x.reshape(-1, self.gh, self.gw, self.d).permute(0, 3, 1, 2)
        if self.kind == "avg_pool":
            y = F.adaptive_avg_pool2d(g, self.out_grid)
        else:
            y = self.conv(g)
            if self.act == "gelu":
                y = F.gelu(y)
        y = y.permute(0, 2, 3, 1)
        return y.reshape(*lead, self.views * y.shape[1] * y.shape[2], y.shape[3])


def attention(q, k, v, heads, allowed=None):
    """q [B,Tq,E], k/v [B,Tk,E]; allowed [Tq,Tk] bool or None."""
    b, tq, e = q.shape
    tk = k.shape[1]
    hd = e // heads
    q = q.view(b, tq, heads, hd).transpose(1, 2)
    k = k.view(b, tk, heads, hd).transpose(1, 2)
    v = v.view(b, tk, heads, hd).transpose(1, 2)
    s = (q @ k.transpose(-1, -2)) * (1.0 / math.sqrt(hd))
    if allowed is not None:
        s = s.masked_fill(~allowed, float("-inf"))
    return (torch.softmax(s, dim=-1) @ v).transpose(1, 2).reshape(b, tq, e)


def trunk_mask(kind, frames, per_frame, device=None):
    n = frames * per_frame
    i = torch.arange(n, device=device)[:, None]
    j = torch.arange(n, device=device)[None, :]
    if kind == "block_causal":
        return (j // per_frame) <= (i // per_frame)
    if kind == "token_causal":
        return j <= i
    if kind == "full":
        return None
    raise ValueError(f"trunk.mask: expected block_causal, full or token_causal, got {kind!r}")


class Block(nn.Module):
    """Pre-LN GPT block (the VQ-BeT GPT's): x += c_proj(attn(ln_1 x)); x += mlp(ln_2 x)."""

    def __init__(self, e, heads, hidden, act, eps):
        super().__init__()
        self.heads = heads
        self.act = _act(act)
        self.ln_1 = nn.LayerNorm(e, eps=eps)
        self.attn = nn.Module()
        self.attn.c_attn = nn.Linear(e, 3 * e)
        self.attn.c_proj = nn.Linear(e, e)
        self.ln_2 = nn.LayerNorm(e, eps=eps)
        self.mlp = nn.Module()
        self.mlp.c_fc = nn.Linear(e, hidden)
        self.mlp.c_proj = nn.Linear(hidden, e)

    def forward(self, x, allowed):
        q, k, v = self.attn.c_attn(self.ln_1(x)).chunk(3, dim=-1)
        x = x + self.attn.c_proj(attention(q, k, v, self.heads, allowed))
        return x + self.mlp.c_proj(self.act(self.mlp.c_fc(self.ln_2(x))))


class Trunk(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        obs, t = cfg["observation"], cfg["trunk"]
        self.obs = obs
        self.per_frame = tokens_per_frame(obs)
        self.frames = obs["frames"]
        if obs.get("tokens", "patches") == "patches" and obs.get("compress", {}).get("type", "none") != "none":
            self.compress = Compressor(obs)
        else:
            self.compress = None
        self.mask_kind = t.get("mask", "block_causal")
        e = t["d_model"]
        self.input = nn.Linear(input_dim(obs), e)
        self.pos_embed = nn.Parameter(torch.zeros(t["max_positions"], e))
        hidden = t.get("mlp_hidden", 4 * e)
        self.blocks = nn.ModuleList(
            [Block(e, t["heads"], hidden, t.get("activation", "gelu_tanh"), t.get("eps", 1e-5))
             for _ in range(t["layers"])])
        self.ln_f = nn.LayerNorm(e, eps=t.get("eps", 1e-5)) if t.get("final_norm", True) else None
        out = t.get("output_dim", 0)
        self.lm_head = nn.Linear(e, out, bias=False) if out > 0 else None
        self.out_dim = out if out > 0 else e

    def tokens(self, features, goal=None, proprio=None):
        """Per-token input [B, T*P, in]: [goal part, features, proprio]."""
        b, t, p, _ = features.shape
        parts = []
        kind = self.obs.get("goal", "none")
        if kind == "image":
            parts.append(goal[:, None, :, :].expand(b, t, p, -1))
        elif kind == "vector":
            parts.append(goal[:, None, None, :].expand(b, t, p, -1))
        parts.append(features)
        if self.obs.get("proprio_dim", 0) > 0:
            parts.append(proprio[:, :, None, :].expand(b, t, p, -1))
        return torch.cat(parts, dim=-1).reshape(b, t * p, -1)

    def forward(self, features, goal=None, proprio=None):
        """All T*P outputs [B, T*P, out_dim]. features [B, T, P_in, D_in] as
        the encoder publishes them; compressed here when configured."""
        if self.compress is not None:
            features = self.compress(features)
            if goal is not None and self.obs.get("goal", "none") == "image":
                goal = self.compress(goal)
        b, t, p, _ = features.shape
        if p != self.per_frame:
            raise ValueError(f"features: expected {self.per_frame} tokens per frame, got {p}")
        x = self.input(self.tokens(features, goal, proprio)) + self.pos_embed[: t * p]
        allowed = trunk_mask(self.mask_kind, t, p, x.device)
        for blk in self.blocks:
            x = blk(x, allowed)
        if self.ln_f is not None:
            x = self.ln_f(x)
        if self.lm_head is not None:
            x = self.lm_head(x)
        return x

    def readout(self, out, frames):
        """The output at the last token of each frame: [B, T, out_dim]."""
        p = self.per_frame
        return out[:, p - 1:: p][:, :frames]


def mlp_forward(layers, x):
    for i, lin in enumerate(layers):
        x = lin(x)
        if i + 1 < len(layers):
            x = F.relu(x)
    return x


def make_mlp(dims):
    return nn.ModuleList([nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:])])


class VqBetHead(nn.Module):
    """VQ-BeT: code logits per residual-VQ group, offsets per (group, code),
    action = decoder(sum of chosen codes) * act_scale + sum of chosen offsets."""

    def __init__(self, cfg, in_dim):
        super().__init__()
        h, a = cfg["head"], cfg["action"]
        self.G, self.C, self.latent = h["groups"], h["codes"], h["latent"]
        self.W, self.A = a["chunk"], a["dim"]
        self.act_scale = h.get("act_scale", 1.0)
        self.sequential = h.get("sequential_select", False)
        if self.sequential:
            if self.G != 2:
                raise ValueError(f"head.groups: sequential_select needs 2 groups, got {self.G}")
            self.bin1 = make_mlp([in_dim] + h.get("bin1_hidden", [512, 512]) + [self.C])
            self.bin2 = make_mlp([in_dim + self.C] + h.get("bin2_hidden", [512]) + [self.C])
        else:
            self.bin = make_mlp([in_dim] + h.get("bin_hidden", [1024, 1024]) + [self.G * self.C])
        self.offset = make_mlp([in_dim] + h.get("offset_hidden", [1024, 1024]) + [self.G * self.C * self.W * self.A])
        self.codebooks = nn.Parameter(torch.zeros(self.G, self.C, self.latent))
        self.decoder = make_mlp([self.latent] + h.get("decoder_hidden", [128, 128]) + [self.W * self.A])

    @staticmethod
    def choose(logits, temperature, argmax, generator):
        if argmax:
            return logits.argmax(dim=-1)
        probs = torch.softmax(logits / temperature, dim=-1)
        if probs.device.type != "cpu" and (generator is None or generator.device.type == "cpu"):
            # Drawn on the CPU (the given CPU generator, else the global CPU
            # RNG), so the codes are the ones a CPU run draws.
            return torch.multinomial(probs.cpu(), 1, generator=generator)[:, 0].to(probs.device)
        return torch.multinomial(probs, 1, generator=generator)[:, 0]

    def forward(self, r, codes=None, argmax=False, temperature=1.0, generator=None):
        """r [N, in]; codes [N, G] to inject. Returns actions [N,W,A], logits [N,G,C], codes [N,G]."""
        n = r.shape[0]
        if codes is not None:
            codes = codes.to(r.device)
        if self.sequential:
            l1 = mlp_forward(self.bin1, r)
            c1 = codes[:, 0] if codes is not None else self.choose(l1, temperature, argmax, generator)
            l2 = mlp_forward(self.bin2, torch.cat([r, F.one_hot(c1, self.C).to(r.dtype)], dim=1))
            c2 = codes[:, 1] if codes is not None else self.choose(l2, temperature, argmax, generator)
            logits = torch.stack([l1, l2], dim=1)
            chosen = torch.stack([c1, c2], dim=1)
        else:
            logits = mlp_forward(self.bin, r).view(n, self.G, self.C)
            if codes is not None:
                chosen = codes
            else:
                chosen = self.choose(logits.reshape(n * self.G, self.C), temperature, argmax, generator).view(n, self.G)
        offsets = mlp_forward(self.offset, r).view(n, self.G, self.C, self.W * self.A)
        rows, groups = torch.arange(n, device=r.device)[:, None], torch.arange(self.G, device=r.device)[None, :]
        picked = offsets[rows, groups, chosen].sum(dim=1)
        latent = self.codebooks[groups, chosen].sum(dim=1)
        actions = mlp_forward(self.decoder, latent) * self.act_scale + picked
        return actions.view(n, self.W, self.A), logits, chosen


class DecoderLayer(nn.Module):
    """Pre-LN transformer decoder layer (torch.nn.TransformerDecoderLayer with
    norm_first=True, exact GELU), q/k/v weights stored as qkv / q + kv."""

    def __init__(self, e, heads, hidden, eps):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(e, eps=eps)
        self.self_attn = nn.Module()
        self.self_attn.qkv = nn.Linear(e, 3 * e)
        self.self_attn.out = nn.Linear(e, e)
        self.norm2 = nn.LayerNorm(e, eps=eps)
        self.cross_attn = nn.Module()
        self.cross_attn.q = nn.Linear(e, e)
        self.cross_attn.kv = nn.Linear(e, 2 * e)
        self.cross_attn.out = nn.Linear(e, e)
        self.norm3 = nn.LayerNorm(e, eps=eps)
        self.ff1 = nn.Linear(e, hidden)
        self.ff2 = nn.Linear(hidden, e)

    def forward(self, x, memory, self_mask, mem_mask):
        q, k, v = self.self_attn.qkv(self.norm1(x)).chunk(3, dim=-1)
        x = x + self.self_attn.out(attention(q, k, v, self.heads, self_mask))
        q = self.cross_attn.q(self.norm2(x))
        k, v = self.cross_attn.kv(memory).chunk(2, dim=-1)
        x = x + self.cross_attn.out(attention(q, k, v, self.heads, mem_mask))
        return x + self.ff2(F.gelu(self.ff1(self.norm3(x))))


def sinusoidal(t, dim, device=None):
    half = dim // 2
    f = torch.exp(torch.arange(half, dtype=torch.float32, device=device) * -(math.log(10000) / (half - 1)))
    a = torch.as_tensor(t, dtype=torch.float32, device=device).reshape(-1, 1) * f[None, :]
    return torch.cat([a.sin(), a.cos()], dim=-1)


class DiffusionHead(nn.Module):
    """Diffusion Policy's TransformerForDiffusion with the trunk as the
    condition: memory = [time token, trunk outputs]; the decoder position t
    sees the time token and whole frames up to frame t (causal_attn)."""

    def __init__(self, cfg, in_dim, frames, per_frame):
        super().__init__()
        h, a = cfg["head"], cfg["action"]
        e = h["d_model"]
        self.E, self.heads, self.A = e, h["heads"], a["dim"]
        self.horizon = h["horizon"]
        self.start = h.get("action_start", frames - 1)
        self.W = a["chunk"]
        if self.start + self.W > self.horizon:
            raise ValueError(f"head: action_start {self.start} + action.chunk {self.W} exceeds horizon {self.horizon}")
        eps = h.get("eps", 1e-5)
        self.input_emb = nn.Linear(self.A, e)
        self.pos_emb = nn.Parameter(torch.zeros(self.horizon, e))
        self.time_pos_emb = nn.Parameter(torch.zeros(e))
        self.cond_obs_emb = nn.Linear(in_dim, e) if h.get("cond_obs_emb", in_dim != e) else None
        enc = h.get("cond_encoder", "mlp")
        if enc == "mlp":
            self.cond_encoder = nn.ModuleList([nn.Linear(e, 4 * e), nn.Linear(4 * e, e)])
        elif enc == "none":
            self.cond_encoder = None
        else:
            raise ValueError(f"head.cond_encoder: expected mlp or none, got {enc!r}")
        hidden = h.get("mlp_hidden", 4 * e)
        self.layers = nn.ModuleList([DecoderLayer(e, self.heads, hidden, eps) for _ in range(h["layers"])])
        self.ln_f = nn.LayerNorm(e, eps=eps)
        self.head = nn.Linear(e, self.A)
        self.causal = h.get("causal_attn", True)
        self.frames, self.per_frame = frames, per_frame

    def encode_cond(self, x):
        if self.cond_encoder is None:
            return x
        return self.cond_encoder[1](F.mish(self.cond_encoder[0](x)))

    def memory(self, trunk_out):
        m = trunk_out if self.cond_obs_emb is None else self.cond_obs_emb(trunk_out)
        return self.encode_cond(m)

    def masks(self, mem_tokens, device=None):
        if not self.causal:
            return None, None
        t = torch.arange(self.horizon, device=device)[:, None]
        self_mask = torch.arange(self.horizon, device=device)[None, :] <= t
        j = torch.arange(mem_tokens - 1, device=device)[None, :]
        obs = (j // self.per_frame) <= t
        return self_mask, torch.cat([torch.ones(self.horizon, 1, dtype=torch.bool, device=device), obs], dim=1)

    def denoise(self, sample, t, obs_memory):
        """epsilon for sample [B,H,A] at timestep t."""
        b = sample.shape[0]
        tm = self.encode_cond(sinusoidal(t, self.E, sample.device) + self.time_pos_emb)
        memory = torch.cat([tm[:, None, :].expand(b, 1, self.E), obs_memory], dim=1)
        self_mask, mem_mask = self.masks(memory.shape[1], sample.device)
        x = self.input_emb(sample) + self.pos_emb[: sample.shape[1]]
        for layer in self.layers:
            x = layer(x, memory, self_mask, mem_mask)
        return self.head(self.ln_f(x))


class Policy(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        self.trunk = Trunk(cfg)
        kind = cfg["head"]["type"]
        if kind == "vqbet":
            self.head = VqBetHead(cfg, self.trunk.out_dim)
        elif kind == "diffusion":
            self.head = DiffusionHead(cfg, self.trunk.out_dim, cfg["observation"]["frames"], self.trunk.per_frame)
        else:
            raise ValueError(f"head.type: expected vqbet or diffusion, got {kind!r}")
        a = cfg["action"]
        self.register_buffer("act_scale_n", torch.tensor(a.get("scale", [1.0] * a["dim"]), dtype=torch.float32),
                             persistent=False)
        self.register_buffer("act_offset_n", torch.tensor(a.get("offset", [0.0] * a["dim"]), dtype=torch.float32),
                             persistent=False)

    def pad(self, features, proprio):
        """Repeats the first frame to fill a short window (episode start)."""
        t = self.cfg["observation"]["frames"]
        n = features.shape[1]
        if n > t:
            raise ValueError(f"features: expected at most {t} frames, got {n}")
        if n < t:
            features = torch.cat([features[:, :1].expand(-1, t - n, -1, -1), features], dim=1)
            if proprio is not None:
                proprio = torch.cat([proprio[:, :1].expand(-1, t - n, -1), proprio], dim=1)
        return features, proprio

    def unnormalize(self, nx):
        return (nx - self.act_offset_n) / self.act_scale_n

    @torch.no_grad()
    def predict(self, features, goal=None, proprio=None, codes=None, noise=None, argmax=False, temperature=1.0,
                generator=None, steps=None, scheduler=None):
        """The action chunk of the newest frame: actions [B, W, A] (and for
        VQ-BeT logits [B,G,C], codes [B,G]). noise: [B, 1 + steps, H, A]
        (initial sample, then one draw per step; DDIM uses only the first)."""
        features, proprio = self.pad(features, proprio)
        out = self.trunk(features, goal, proprio)
        if isinstance(self.head, VqBetHead):
            r = out[:, -1]
            actions, logits, chosen = self.head(r, codes, argmax, temperature, generator)
            return {"actions": self.unnormalize(actions), "code_logits": logits, "codes": chosen}
        from .schedulers import NoiseScheduler
        h = self.cfg["head"]
        sched = NoiseScheduler(scheduler or h.get("scheduler", "ddim"), h.get("train_steps", 100),
                               h.get("beta_schedule", "squaredcos_cap_v2"), h.get("clip_sample", True),
                               h.get("prediction", "epsilon"), device=features.device)
        ts = sched.set_timesteps(steps or h.get("inference_steps", 10))
        b = features.shape[0]
        shape = (b, self.head.horizon, self.head.A)
        if noise is None:
            # Drawn on the CPU unless the generator is another device's, then
            # moved: a GPU run gets the noise a CPU run draws.
            noise = torch.randn((b, 1 + len(ts)) + shape[1:], generator=generator,
                                device=generator.device if generator is not None else "cpu")
        noise = noise.to(features.device)
        memory = self.head.memory(out)
        x = noise[:, 0]
        for i, t in enumerate(ts):
            eps = self.head.denoise(x, t, memory)
            x = sched.step(eps, t, x, noise[:, 1 + i])
        chunk = x[:, self.head.start: self.head.start + self.head.W]
        return {"actions": self.unnormalize(chunk)}
