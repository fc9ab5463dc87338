#!/usr/bin/python3
"""Training throughput of the paper's configurations (tools/patch_policy/
train.py, the loop pp_train.py runs: batch assembly from the features file in
memory, forward, backward, optimizer step; Diffusion also the EMA update).

SYNTHETIC RANDOM FEATURES: a throughput benchmark only (the numbers say
nothing about what a policy learns). The dataset and features files are
written in the docs/DATASETS.md layout into a temporary folder first.

Configurations (../shared/reference/MODELS.md, the real-robot setting):
DINOv2 ViT-S/14 tokens (16 x 16 patches x 384) of 2 views, window T = 2,
proprio 8, trunk 8 layers / 8 heads / 384, VQ-BeT head (2 groups x 16 codes,
latent 512, chunk 10) and Diffusion head (8 layers / 4 heads / 256, horizon
16, 8 executed), each with all patch tokens (2 x 256 per frame), and the
global baselines (CLS, pooled: 1 token per view).

    /usr/bin/python3 tools/bench_training.py [--batch 8] [--steps 3] [--threads 1,2]
        [--configs vqbet-patches,dp-patches,vqbet-cls,vqbet-pooled,dp-cls,vqbet-avgpool4x4]
        [--device cpu|cuda]

Prints a markdown table. On this workplace's CPUs PyTorch runs fastest with
jemalloc retaining memory (as tools/bench-policy.sh does):
    LD_PRELOAD=/usr/lib/x86_64-linux-gnu/libjemalloc.so.2 \\
    MALLOC_CONF=retain:true,dirty_decay_ms:-1,muzzy_decay_ms:-1 /usr/bin/python3 tools/bench_training.py
"""
import argparse
import os
import platform
import shlex
import statistics
import sys
import tempfile
import time

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from patch_policy import train as TR  # noqa: E402

CONFIGS = {
    # name: (head, tokens, compress)
    "vqbet-patches": ("vqbet", "patches", "none"),
    "dp-patches": ("diffusion", "patches", "none"),
    "vqbet-cls": ("vqbet", "cls", "none"),
    "vqbet-pooled": ("vqbet", "pooled", "none"),
    "dp-cls": ("diffusion", "cls", "none"),
    "vqbet-avgpool4x4": ("vqbet", "patches", "avg_pool:4x4"),
}


def cpu_name():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def make_trainer(ds, ft, name, batch, device, tmp):
    head, tokens, compress = CONFIGS[name]
    given = {"head": head, "tokens": tokens, "compress": compress, "batch": batch, "device": device,
             "val_demos": 0, "dataset": ds, "features": ft}
    o = TR.resolve_options(given)
    data = TR.load_data(o, log=lambda m: None)
    meta = TR.data_meta(data)
    cfg = TR.build_config(o, meta)
    names = [d.name for d in data.demos]
    tr, va = TR.split_demos(names, 0, o["seed"])
    run = {"options": o, "config": cfg, "norm": TR.fit_norm(data, tr, o["proprio_dim"]), "seed": 0,
           "split": {"train": [names[k] for k in tr], "val": []}, "dataset_id": data.dataset_id,
           "encoder": {"id": data.encoder_id, "fingerprint": data.encoder_fingerprint}, "cameras": data.cameras,
           "command_lines": [], "_path": os.path.join(tmp, "run.json")}
    return TR.Trainer(o, tmp, data, run, log=lambda m: None), cfg


def to_stage2(t):
    """Straight to VQ-BeT's stage 2 (an untrained VQ-VAE costs the same)."""
    t.stage = "policy"
    t.code_tables = t._code_tables()
    t.freeze_vqvae(True)


def count(params):
    return sum(p.numel() for p in params)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=8, help="windows per step (pp_train.py's default is 64)")
    ap.add_argument("--steps", type=int, default=3, help="timed steps per configuration and thread count")
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", default=",".join(str(t) for t in sorted({1, min(2, os.cpu_count() or 1)})))
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    ap.add_argument("--demos", type=int, default=2)
    ap.add_argument("--samples", type=int, default=40, help="samples per synthetic demo")
    args = ap.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        sys.exit("bench_training.py: --device cuda: torch.cuda is not available")
    names = args.configs.split(",")
    for n in names:
        if n not in CONFIGS:
            sys.exit(f"bench_training.py: --configs: unknown {n!r} (known: {', '.join(CONFIGS)})")
    import test_training as TT
    cmd = " ".join(shlex.quote(a) for a in ["/usr/bin/python3", "tools/bench_training.py"] + sys.argv[1:])
    rows = []
    with tempfile.TemporaryDirectory(prefix="pp-bench-train-") as tmp:
        ds, ft = TT.write_dataset(os.path.join(tmp, "ds"), demos=args.demos, n=args.samples, gh=16, gw=16, td=384,
                                  encoder_id="dinov2-small-synthetic")
        threads = [None] if args.device == "cuda" else [int(x) for x in args.threads.split(",")]
        for name in names:
            run_dir = os.path.join(tmp, name)
            os.makedirs(run_dir)
            trainer, cfg = make_trainer(ds, ft, name, args.batch, args.device, run_dir)
            if CONFIGS[name][0] == "vqbet":
                if "vq_rate" not in locals():  # stage 1 of VQ-BeT (the VQ-VAE on action chunks), once
                    reps = -(-trainer.o["vqvae_batch"] // len(trainer.vq_chunks))  # a full batch of chunks
                    trainer.vq_chunks = trainer.vq_chunks.repeat(reps, 1)
                    trainer.vq_sampler = TR.EpochSampler(len(trainer.vq_chunks), trainer.g_data)
                    tv = []
                    for i in range(args.warmup + 10):
                        t0 = time.perf_counter()
                        trainer.train_step("vqvae", 10 ** 9)
                        if i >= args.warmup:
                            tv.append(time.perf_counter() - t0)
                    vq_rate = 1 / statistics.median(tv)
                    vq_batch = min(trainer.o["vqvae_batch"], len(trainer.vq_chunks))
                    vq_threads = torch.get_num_threads()
                to_stage2(trainer)
            P = TR.tokens_per_frame(cfg["observation"])
            T = cfg["observation"]["frames"]
            trainable = count(p for p in trainer.policy.parameters() if p.requires_grad)
            for th in threads:
                if th is not None:
                    torch.set_num_threads(th)
                times = []
                for i in range(args.warmup + args.steps):
                    if args.device == "cuda":
                        torch.cuda.synchronize()
                    t0 = time.perf_counter()
                    trainer.train_step("policy", 10 ** 9)
                    trainer.step += 1
                    if args.device == "cuda":
                        torch.cuda.synchronize()
                    if i >= args.warmup:
                        times.append(time.perf_counter() - t0)
                s = statistics.median(times)
                rows.append((name, f"{T} x {P}", f"{count(trainer.policy.parameters()) / 1e6:.2f}",
                             f"{trainable / 1e6:.2f}", args.batch, "-" if th is None else th, s, 1 / s, args.batch / s))
                print(f"  {name} threads {th}: {s:.3f} s/step", file=sys.stderr)
            trainer.data.close()
    print()
    print(f"Training throughput, PyTorch {torch.__version__} eager float32, {args.device}"
          + (f" ({cpu_name()}, {os.cpu_count()} cores)" if args.device == "cpu" else
             f" ({torch.cuda.get_device_name()})")
          + f", allocator: {'jemalloc (LD_PRELOAD)' if 'jemalloc' in os.environ.get('LD_PRELOAD', '') else 'default'}"
          + ". **Synthetic random features** (throughput only).")
    print()
    print(f"`{cmd}`")
    print()
    print("| config | T x tokens | params (M) | trainable (M) | batch | threads | s / step | steps / s | windows / s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]} | {r[5]} | {r[6]:.3g} | {r[7]:.3g} | {r[8]:.3g} |")
    if "vq_rate" in locals():
        print()
        print(f"VQ-BeT stage 1 (VQ-VAE, batch {vq_batch} action chunks, {vq_threads} thread(s)): {vq_rate:.0f} steps/s")
    print()
    print("Trunk 8 layers / 8 heads / 384 (MLP 1536), window T = 2, 2 views, proprio 8; VQ-BeT 2 x 16 codes, latent "
          "512, bin/offset MLPs 1024, chunk 10; Diffusion 8 layers / 4 heads / 256, horizon 16, chunk 8. Params "
          "exclude the frozen encoder (features are precomputed); VQ-BeT's trainable count in stage 2 excludes the "
          "frozen VQ-VAE decoder and codebooks.")


if __name__ == "__main__":
    main()
