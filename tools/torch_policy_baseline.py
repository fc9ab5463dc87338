#!/usr/bin/python3
"""PyTorch eager baseline for pp_bench_policy: the reference implementation
of the same network (tools/patch_policy, which the C++ engine matches to
1e-5) on the same checkpoints (written by `pp_bench_policy --keep DIR`),
same shapes and thread counts, float32 and bf16 autocast. The reference
computes densely (every attention score, every row of the last layer) and,
like ours, encodes the diffusion condition once per inference. Prints the
same columns as pp_bench_policy.

--device cuda runs the same on the GPU (policy and inputs moved there, each
run timed between torch.cuda.synchronize() calls, bf16 autocast for both
heads); --threads does not apply there (thr column "-").

    tools/torch_policy_baseline.py --dir DIR [--iters 5] [--threads 1,2] [--configs ...] [--device cpu|cuda]
"""
import argparse
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from patch_policy import load_policy  # noqa: E402

CASES = {
    "vqbet-real-robot": ("vqbet-real-robot", {}),
    "vqbet-pusht": ("vqbet-pusht", {}),
    "dp-pusht-ddim10": ("dp-pusht", {"steps": 10, "scheduler": "ddim"}),
    "dp-pusht-ddpm100": ("dp-pusht", {"steps": 100, "scheduler": "ddpm"}),
}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", required=True)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--configs", default=",".join(CASES))
    ap.add_argument("--no-bf16", action="store_true")
    ap.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    args = ap.parse_args()
    cuda = args.device == "cuda"
    if cuda and not torch.cuda.is_available():
        sys.exit("torch_policy_baseline.py: --device cuda: torch.cuda is not available")
    print(f"{'config':<18} {'tokens':>7} {'thr':>6} {'dtype':>6} {'median ms':>10} {'p90 ms':>10}")
    for name in args.configs.split(","):
        folder, kw = CASES[name]
        policy = load_policy(os.path.join(args.dir, folder)).to(args.device)
        cfg = policy.cfg
        obs = cfg["observation"]
        p = policy.trunk.per_frame
        g = torch.Generator().manual_seed(3)
        feats = torch.randn(1, obs["frames"], p, obs["token_dim"], generator=g)
        prop = torch.randn(1, obs["frames"], obs.get("proprio_dim", 0), generator=g) if obs.get("proprio_dim") else None
        if cuda:
            feats = feats.to(args.device)
            prop = prop.to(args.device) if prop is not None else None
        for threads in [None] if cuda else [int(t) for t in args.threads.split(",")]:
            if not cuda:
                torch.set_num_threads(threads)
            # torch 1.13 has no bf16 Mish on the CPU (the diffusion condition encoder); CUDA has
            bf16 = not args.no_bf16 and (cuda or cfg["head"]["type"] == "vqbet")
            for dtype in ["fp32"] + (["bf16"] if bf16 else []):
                def run():
                    with torch.autocast(args.device, dtype=torch.bfloat16, enabled=dtype == "bf16"):
                        policy.predict(feats, None, prop, argmax=True, **kw)
                for _ in range(args.warmup):
                    run()
                ms = []
                for _ in range(args.iters):
                    if cuda:
                        torch.cuda.synchronize()
                    t0 = time.perf_counter()
                    run()
                    if cuda:
                        torch.cuda.synchronize()
                    ms.append((time.perf_counter() - t0) * 1e3)
                ms.sort()
                p90 = ms[min(len(ms) - 1, len(ms) * 9 // 10)]
                # GPU latencies are a few ms: three decimals there, as pp_bench_policy prints
                thr, prec = ("-", 3) if cuda else (threads, 1)
                print(f"{name:<18} {obs['frames'] * p:>7} {thr:>6} {dtype:>6} {statistics.median(ms):>10.{prec}f} "
                      f"{p90:>10.{prec}f}", flush=True)


if __name__ == "__main__":
    main()
