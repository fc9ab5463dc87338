#!/usr/bin/python3
"""PyTorch eager baseline for pp_bench_encoder: a DINOv2-style ViT (pre-LN
blocks, LayerScale, fused-free q/k/v Linear layers, exact GELU MLP or SwiGLU)
with the same shapes, batch sizes and thread counts, float32 and bf16
autocast. Written from the public architecture (see shared MODELS.md); no
weights are downloaded. Prints the same columns as pp_bench_encoder."""
import argparse
import statistics
import time

import torch
from torch import nn


class Block(nn.Module):
    def __init__(self, d, heads, hidden, swiglu):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(d, eps=1e-6)
        self.q, self.k, self.v = nn.Linear(d, d), nn.Linear(d, d), nn.Linear(d, d)
        self.proj = nn.Linear(d, d)
        self.ls1 = nn.Parameter(torch.full((d,), 0.1))
        self.norm2 = nn.LayerNorm(d, eps=1e-6)
        self.swiglu = swiglu
        if swiglu:
            self.w_in = nn.Linear(d, 2 * hidden)
            self.w_out = nn.Linear(hidden, d)
        else:
            self.fc1 = nn.Linear(d, hidden)
            self.fc2 = nn.Linear(hidden, d)
        self.ls2 = nn.Parameter(torch.full((d,), 0.1))

    def forward(self, x):
        b, t, d = x.shape
        h = self.norm1(x)
        q, k, v = (m(h).view(b, t, self.heads, -1).transpose(1, 2) for m in (self.q, self.k, self.v))
        a = torch.softmax(q @ k.transpose(-1, -2) / (q.shape[-1] ** 0.5), dim=-1) @ v
        x = x + self.ls1 * self.proj(a.transpose(1, 2).reshape(b, t, d))
        h = self.norm2(x)
        if self.swiglu:
            x1, x2 = self.w_in(h).chunk(2, dim=-1)
            h = self.w_out(nn.functional.silu(x1) * x2)
        else:
            h = self.fc2(nn.functional.gelu(self.fc1(h)))
        return x + self.ls2 * h


class ViT(nn.Module):
    def __init__(self, d, layers, heads, hidden, swiglu, patch=14):
        super().__init__()
        self.patch = nn.Conv2d(3, d, patch, patch)
        self.cls = nn.Parameter(torch.zeros(1, 1, d))
        self.pos = nn.Parameter(torch.zeros(1, 1 + 256, d))
        self.blocks = nn.ModuleList([Block(d, heads, hidden, swiglu) for _ in range(layers)])
        self.norm = nn.LayerNorm(d, eps=1e-6)

    def forward(self, px):
        x = self.patch(px).flatten(2).transpose(1, 2)
        x = torch.cat([self.cls.expand(x.shape[0], -1, -1), x], dim=1) + self.pos
        for blk in self.blocks:
            x = blk(x)
        return self.norm(x)


def bench(model, batch, threads, iters, bf16):
    torch.set_num_threads(threads)
    px = torch.randn(batch, 3, 224, 224)
    times = []
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        for i in range(iters + 3):
            t0 = time.perf_counter()
            model(px)
            if i >= 3:
                times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    return statistics.median(times), times[min(len(times) - 1, len(times) * 9 // 10)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=20)
    args = ap.parse_args()
    cases = [("ViT-S/14 (dinov2-small)", ViT(384, 12, 6, 1536, False), b, t) for b in (1, 2) for t in (1, 2)]
    cases += [("ViT-L/14 (WebSSL, SwiGLU)", ViT(1024, 24, 16, 2736, True), 1, t) for t in (1, 2)]
    print(f"{'model @224':26s} {'batch':>5s} {'threads':>7s} {'fp32 med ms':>11s} {'fp32 p90':>9s} {'bf16 med ms':>11s}")
    for name, model, b, t in cases:
        model.eval()
        m32, p32 = bench(model, b, t, args.iters, False)
        m16, _ = bench(model, b, t, args.iters, True)
        print(f"{name:26s} {b:5d} {t:7d} {m32:11.1f} {p32:9.1f} {m16:11.1f}", flush=True)


if __name__ == "__main__":
    main()
