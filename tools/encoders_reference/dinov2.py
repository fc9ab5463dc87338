"""DINOv2 (HF Dinov2Model / Dinov2WithRegistersModel, MLP or SwiGLU) in plain
torch with the HF key names, for training an encoder here (tools/pretrain_encoder.py)
and reading its features in Python (tools/probe_encoder.py). Checked against
../shared/golden/dinov2_tiny_* by tools/test_pretraining.py, so a folder
written from this module is what the C++ camera-encoder serves.

Position embeddings: at the trained grid they are used as stored; otherwise
interpolated bicubically to size=(H/14, W/14) (current HF; antialias for the
register models), as common/models does by default, or with the torch-hub
code's offset scale_factor (interpolation="hub")."""
import torch
import torch.nn as nn
import torch.nn.functional as F

from .common import activation, attend, read_config, split_heads


class _Attention(nn.Module):
    def __init__(self, d, heads, bias):
        super().__init__()
        self.attention = nn.Module()
        self.attention.query = nn.Linear(d, d, bias=bias)
        self.attention.key = nn.Linear(d, d, bias=bias)
        self.attention.value = nn.Linear(d, d, bias=bias)
        self.output = nn.Module()
        self.output.dense = nn.Linear(d, d)
        self.heads = heads

    def forward(self, x):
        a = self.attention
        return self.output.dense(attend(split_heads(a.query(x), self.heads), split_heads(a.key(x), self.heads),
                                        split_heads(a.value(x), self.heads)))


class _LayerScale(nn.Module):
    def __init__(self, d, value):
        super().__init__()
        self.lambda1 = nn.Parameter(torch.full((d,), float(value)))

    def forward(self, x):
        return x * self.lambda1


class _Mlp(nn.Module):
    def __init__(self, d, hidden, act):
        super().__init__()
        self.fc1 = nn.Linear(d, hidden)
        self.fc2 = nn.Linear(hidden, d)
        self.act = act

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


class _SwiGlu(nn.Module):
    def __init__(self, d, hidden):
        super().__init__()
        hidden = (int(hidden * 2 / 3) + 7) // 8 * 8
        self.weights_in = nn.Linear(d, 2 * hidden)
        self.weights_out = nn.Linear(hidden, d)

    def forward(self, x):
        a, b = self.weights_in(x).chunk(2, dim=-1)
        return self.weights_out(F.silu(a) * b)


class _Layer(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        d = cfg["hidden_size"]
        eps = cfg.get("layer_norm_eps", 1e-6)
        self.norm1 = nn.LayerNorm(d, eps=eps)
        self.attention = _Attention(d, cfg["num_attention_heads"], cfg.get("qkv_bias", True))
        self.layer_scale1 = _LayerScale(d, cfg.get("layerscale_value", 1.0))
        self.norm2 = nn.LayerNorm(d, eps=eps)
        hidden = int(d * cfg.get("mlp_ratio", 4))
        self.mlp = _SwiGlu(d, hidden) if cfg.get("use_swiglu_ffn", False) else _Mlp(d, hidden, activation(cfg.get("hidden_act", "gelu")))
        self.layer_scale2 = _LayerScale(d, cfg.get("layerscale_value", 1.0))

    def forward(self, x):
        x = x + self.layer_scale1(self.attention(self.norm1(x)))
        return x + self.layer_scale2(self.mlp(self.norm2(x)))


class Dinov2(nn.Module):
    """forward(pixel_values [B,3,H,W], mask [B, gh*gw] bool or None) ->
    final-norm tokens [B, 1 + R + gh*gw, D] (CLS, registers, patches row-major).
    Masked patches are replaced by embeddings.mask_token before the position
    embedding is added, as HF does with bool_masked_pos."""

    def __init__(self, cfg, interpolation="size"):
        super().__init__()
        if interpolation not in ("size", "hub"):
            raise ValueError(f"interpolation: expected 'size' or 'hub', got {interpolation!r}")
        self.interpolation = interpolation
        self.cfg = cfg
        d, p = cfg["hidden_size"], cfg["patch_size"]
        self.patch = p
        self.grid = cfg["image_size"] // p
        self.registers = int(cfg.get("num_register_tokens", 0)) if cfg.get("model_type") == "dinov2_with_registers" else 0
        self.embeddings = nn.Module()
        self.embeddings.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        self.embeddings.mask_token = nn.Parameter(torch.zeros(1, d))
        self.embeddings.position_embeddings = nn.Parameter(torch.zeros(1, 1 + self.grid * self.grid, d))
        if self.registers:
            self.embeddings.register_tokens = nn.Parameter(torch.zeros(1, self.registers, d))
        self.embeddings.patch_embeddings = nn.Module()
        self.embeddings.patch_embeddings.projection = nn.Conv2d(cfg.get("num_channels", 3), d, p, p)
        self.encoder = nn.Module()
        self.encoder.layer = nn.ModuleList(_Layer(cfg) for _ in range(cfg["num_hidden_layers"]))
        self.layernorm = nn.LayerNorm(d, eps=cfg.get("layer_norm_eps", 1e-6))

    @classmethod
    def from_folder(cls, folder, interpolation="size"):
        return cls(read_config(folder), interpolation)

    def _pos(self, gh, gw):
        pe = self.embeddings.position_embeddings
        if gh == self.grid and gw == self.grid:
            return pe
        d = pe.shape[-1]
        grid = pe[:, 1:].reshape(1, self.grid, self.grid, d).permute(0, 3, 1, 2)
        if self.interpolation == "size":
            grid = F.interpolate(grid.float(), size=(gh, gw), mode="bicubic", align_corners=False,
                                 antialias=self.registers > 0)
        else:  # the original torch-hub code: scale_factor with the 0.1 offset
            grid = F.interpolate(grid.float(), scale_factor=((gh + 0.1) / self.grid, (gw + 0.1) / self.grid),
                                 mode="bicubic", align_corners=False, antialias=self.registers > 0)
        return torch.cat([pe[:, :1], grid.permute(0, 2, 3, 1).reshape(1, gh * gw, d)], dim=1)

    def forward(self, pixel_values, mask=None):
        b, _, h, w = pixel_values.shape
        gh, gw = h // self.patch, w // self.patch
        x = self.embeddings.patch_embeddings.projection(pixel_values).flatten(2).transpose(1, 2)
        if mask is not None:
            x = torch.where(mask.unsqueeze(-1), self.embeddings.mask_token.to(x.dtype).unsqueeze(0), x)
        x = torch.cat([self.embeddings.cls_token.expand(b, -1, -1), x], dim=1) + self._pos(gh, gw)
        if self.registers:
            x = torch.cat([x[:, :1], self.embeddings.register_tokens.expand(b, -1, -1), x[:, 1:]], dim=1)
        for layer in self.encoder.layer:
            x = layer(x)
        return self.layernorm(x)

    def split(self, tokens):
        """final-norm tokens -> (cls [B,D], patches [B,N,D])."""
        return tokens[:, 0], tokens[:, 1 + self.registers:]


def init_random(model, seed, std=0.02, layerscale=0.1):
    """The random init of common/models' write_random_encoder: every weight
    N(0, std), norms weight 1 bias 0, layer scale `layerscale`."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in model.named_parameters():
            if name.endswith("lambda1"):
                t.fill_(layerscale)
            elif ".norm" in name or name.startswith("layernorm"):
                t.fill_(1.0 if name.endswith("weight") else 0.0)
            else:
                t.copy_(torch.randn(t.shape, generator=g) * std)
    return model


def preprocess(images_u8, mean=(0.485, 0.456, 0.406), std=(0.229, 0.224, 0.225)):
    """uint8 [B,H,W,3] at the model's input size -> normalized float [B,3,H,W]
    (x/255, ImageNet mean/std: BitImageProcessor without its resize)."""
    x = torch.as_tensor(images_u8).permute(0, 3, 1, 2).float() / 255.0
    m = torch.tensor(mean).view(1, 3, 1, 1)
    s = torch.tensor(std).view(1, 3, 1, 1)
    return (x - m) / s
