"""Patch Policy reference (PyTorch): the training-side definition of the
policy that the C++ engine serves. See docs/POLICY_CHECKPOINT.md.

    from patch_policy import load_policy, save_policy, Policy
"""
from .checkpoint import load_policy, save_policy, read_safetensors, write_safetensors  # noqa: F401
from .model import Policy, Trunk, VqBetHead, DiffusionHead  # noqa: F401
from .schedulers import NoiseScheduler  # noqa: F401
