"""DDPM and DDIM noise schedulers with the semantics of Hugging Face
diffusers (DDPMScheduler / DDIMScheduler, timestep_spacing "leading",
squaredcos_cap_v2 betas, epsilon prediction, clip_sample, DDIM eta = 0 and
set_alpha_to_one), as diffusion_policy uses them. Written from the public
definitions; torch only."""
import math

import torch


def squaredcos_cap_v2(n, max_beta=0.999):
    def abar(t):
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    return torch.tensor([min(1 - abar((i + 1) / n) / abar(i / n), max_beta) for i in range(n)],
                        dtype=torch.float32)


class NoiseScheduler:
    """kind: "ddpm" or "ddim". Noise for DDPM steps comes from `noise_fn(shape)`.
    device: where the schedule's tensors live (that of the samples; the
    schedule is computed on the CPU and moved, so its values do not depend
    on it)."""

    def __init__(self, kind, train_steps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                 prediction="epsilon", device=None):
        if kind not in ("ddpm", "ddim"):
            raise ValueError(f"scheduler: expected ddpm or ddim, got {kind!r}")
        if beta_schedule != "squaredcos_cap_v2":
            raise ValueError(f"beta_schedule: expected squaredcos_cap_v2, got {beta_schedule!r}")
        if prediction != "epsilon":
            raise ValueError(f"prediction: expected epsilon, got {prediction!r}")
        self.kind = kind
        self.train_steps = train_steps
        self.clip_sample = clip_sample
        betas = squaredcos_cap_v2(train_steps)
        alphas_cumprod = torch.cumprod(1.0 - betas, dim=0)
        self.betas = betas.to(device) if device is not None else betas
        self.alphas_cumprod = alphas_cumprod.to(device) if device is not None else alphas_cumprod
        self.timesteps = []

    def set_timesteps(self, steps):
        if not 1 <= steps <= self.train_steps:
            raise ValueError(f"inference steps: expected 1..{self.train_steps}, got {steps}")
        ratio = self.train_steps // steps
        self.step_ratio = ratio
        self.timesteps = [i * ratio for i in range(steps)][::-1]
        return self.timesteps

    def _prev(self, t):
        if self.kind == "ddim":
            return t - self.step_ratio
        i = self.timesteps.index(t)
        return self.timesteps[i + 1] if i + 1 < len(self.timesteps) else -1

    def step(self, eps, t, sample, noise=None):
        one = torch.tensor(1.0, device=self.alphas_cumprod.device)
        prev = self._prev(t)
        a_t = self.alphas_cumprod[t]
        a_prev = self.alphas_cumprod[prev] if prev >= 0 else one
        b_t = 1 - a_t
        x0 = (sample - b_t ** 0.5 * eps) / a_t ** 0.5
        if self.clip_sample:
            x0 = x0.clamp(-1, 1)
        if self.kind == "ddim":
            return a_prev ** 0.5 * x0 + (1 - a_prev) ** 0.5 * eps
        b_prev = 1 - a_prev
        cur_alpha = a_t / a_prev
        cur_beta = 1 - cur_alpha
        out = (a_prev ** 0.5 * cur_beta / b_t) * x0 + (cur_alpha ** 0.5 * b_prev / b_t) * sample
        if t > 0:
            var = torch.clamp((1 - a_prev) / (1 - a_t) * cur_beta, min=1e-20)
            out = out + var ** 0.5 * noise
        return out
