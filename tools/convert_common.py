"""Shared helpers of the official-checkpoint converters (tools/convert_vqbet.py,
tools/convert_diffusion_policy.py): loading torch.save files, checked access
to state-dict tensors with errors that name the file, the key, the expected
and the actual shape, MLP extraction by sorted layer index, and writing the
converted checkpoint folder through tools/patch_policy (which validates the
config and the tensor set against the reference model first)."""
import collections.abc
import importlib.abc
import importlib.util
import inspect
import os
import re
import sys
import types

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from patch_policy import Policy, save_policy  # noqa: E402


class ConvertError(Exception):
    """A checkpoint that cannot be converted; the message says why."""


def shape_str(shape):
    return "[" + ", ".join(str(int(s)) for s in shape) + "]"


class _Stub:
    """Stands in for a pickled class whose module is not installed (e.g.
    omegaconf for a diffusion_policy workspace `cfg`); keeps its state."""

    def __init__(self, *args, **kwargs):
        self._stub_args = args

    def __setstate__(self, state):
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            self.__dict__["_stub_state"] = state


class _StubModule(types.ModuleType):
    def __getattr__(self, attr):
        if attr.startswith("__"):
            raise AttributeError(attr)
        cls = type(attr, (_Stub,), {"__module__": self.__name__})
        setattr(self, attr, cls)
        return cls


class _StubFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Last on sys.meta_path while a file loads: a module that cannot be
    imported becomes a stub module whose attributes are _Stub classes."""

    def __init__(self):
        self.made = []

    def find_spec(self, name, path, target=None):
        return importlib.util.spec_from_loader(name, self, is_package=True)

    def create_module(self, spec):
        m = _StubModule(spec.name)
        m.__path__ = []
        self.made.append(spec.name)
        return m

    def exec_module(self, module):
        pass


def load_torch_file(path):
    """torch.load on CPU. Objects of classes whose modules are not installed
    here (omegaconf, hydra... of a workspace `cfg`) load as stubs, so the
    tensors are still reachable. torch.load runs pickle: convert only files
    you trust."""
    if not os.path.isfile(path):
        raise ConvertError(f"{path}: no such file")
    kwargs = {}
    if "weights_only" in inspect.signature(torch.load).parameters:
        kwargs["weights_only"] = False
    try:
        return torch.load(path, map_location="cpu", **kwargs)
    except ImportError:
        pass
    except Exception as e:
        raise ConvertError(f"{path}: cannot read as a torch.save file: {type(e).__name__}: {e}") from None
    finder = _StubFinder()
    sys.meta_path.append(finder)
    try:
        return torch.load(path, map_location="cpu", **kwargs)
    except Exception as e:
        raise ConvertError(f"{path}: cannot read as a torch.save file: {type(e).__name__}: {e}") from None
    finally:
        sys.meta_path.remove(finder)
        for name in finder.made:
            sys.modules.pop(name, None)


def is_mapping(x):
    return isinstance(x, collections.abc.Mapping)


class StateDict:
    """A state dict (name -> tensor) that reports errors against its file."""

    def __init__(self, tensors, origin, prefix=""):
        if not is_mapping(tensors):
            raise ConvertError(f"{origin}: expected a state dict (a mapping of names to tensors), "
                               f"got {type(tensors).__name__}")
        self.origin = origin
        self.t = {}
        for k, v in tensors.items():
            if isinstance(v, torch.Tensor):
                self.t[str(k)] = v
        self.used = set()
        self.prefix = prefix

    def full(self, key):
        return self.prefix + key

    def has(self, key):
        return self.full(key) in self.t

    def get(self, key, shape=None, what=""):
        """The float32 tensor `key`; `shape` entries of None match anything."""
        k = self.full(key)
        desc = f" ({what})" if what else ""
        if k not in self.t:
            exp = f", expected shape {shape_str_any(shape)}" if shape is not None else ""
            raise ConvertError(f"{self.origin}: missing key '{k}'{desc}{exp}")
        v = self.t[k]
        if shape is not None:
            ok = v.dim() == len(shape) and all(s is None or int(s) == a for s, a in zip(shape, v.shape))
            if not ok:
                raise ConvertError(f"{self.origin}: key '{k}'{desc}: expected shape {shape_str_any(shape)}, "
                                   f"got {shape_str(v.shape)}")
        self.used.add(k)
        return v.detach().to(torch.float32).clone()

    def ignore(self, key):
        self.used.add(self.full(key))

    def keys_under(self, sub):
        p = self.full(sub)
        return sorted(k[len(self.prefix):] for k in self.t if k.startswith(p))

    def indices(self, sub):
        """Sorted distinct integers i of keys `sub.i.*`."""
        p = re.escape(self.full(sub)) + r"\.(\d+)\."
        return sorted({int(m.group(1)) for k in self.t for m in [re.match(p, k)] if m})

    def unused(self, under=""):
        p = self.full(under)
        return sorted(k for k in self.t if k.startswith(p) and k not in self.used)


def shape_str_any(shape):
    return "[" + ", ".join("*" if s is None else str(int(s)) for s in shape) + "]"


def take_mlp(sd, sub, in_dim, what):
    """A chain of Linear layers stored as `sub.{i}.weight/bias` with ReLU (and
    parameter-free Dropout) between them, e.g. a torchvision-style MLP
    Sequential (Linear indices 0, 3, 6). Layer order = sorted indices of the
    2-D `.weight` keys. Returns ([(weight, bias)], hidden widths, out width)."""
    idx = sd.indices(sub)
    lin = []
    for i in idx:
        k = f"{sub}.{i}.weight"
        if not sd.has(k):
            continue
        w = sd.t[sd.full(k)]
        if w.dim() != 2:
            raise ConvertError(f"{sd.origin}: key '{sd.full(k)}' ({what}): a {w.dim()}-D weight between the Linear "
                               f"layers (a normalization layer?) is not supported; expected only Linear, ReLU and "
                               f"Dropout")
        lin.append(i)
    if not lin:
        raise ConvertError(f"{sd.origin}: missing key '{sd.full(sub)}.0.weight' ({what}: expected the Linear layers "
                           f"'{sd.full(sub)}.<i>.weight' and '.bias')")
    layers, prev = [], in_dim
    for i in lin:
        w = sd.get(f"{sub}.{i}.weight", [None, prev], what)
        b = sd.get(f"{sub}.{i}.bias", [w.shape[0]], what)
        layers.append((w, b))
        prev = w.shape[0]
    extra = [k for k in sd.keys_under(sub + ".") if sd.full(k) not in sd.used]
    if extra:
        raise ConvertError(f"{sd.origin}: unexpected key(s) in {what} '{sd.full(sub)}': "
                           + ", ".join(sd.full(k) for k in extra))
    hidden = [int(w.shape[0]) for w, _ in layers[:-1]]
    return layers, hidden, int(layers[-1][0].shape[0])


def put_mlp(out, name, layers):
    for j, (w, b) in enumerate(layers):
        out[f"{name}.{j}.weight"] = w
        out[f"{name}.{j}.bias"] = b


def policy_id_for(out_dir, kind):
    base = os.path.basename(os.path.normpath(out_dir)) or kind
    pid = re.sub(r"[^A-Za-z0-9_.-]", "-", base)
    return (pid or kind)[:63]


def config_header(policy_id, encoder_id, encoder_fingerprint):
    """The identity part of our config.json; checks the fingerprint's syntax."""
    try:
        int(str(encoder_fingerprint), 0)
    except ValueError:
        raise ConvertError(f"--encoder-fingerprint: expected a decimal or 0x-hex number, got {encoder_fingerprint!r}") \
            from None
    return {
        "format": "patch_policy",
        "format_version": 1,
        "policy_id": policy_id,
        "encoder": {"id": encoder_id, "fingerprint": str(encoder_fingerprint)},
    }


def save_checkpoint(cfg, state, out_dir):
    """Builds the reference Policy from cfg, loads the converted tensors
    strictly (names and shapes), and writes config.json + model.safetensors."""
    try:
        policy = Policy(cfg)
    except (ValueError, KeyError) as e:
        raise ConvertError(f"converted config is invalid: {e}") from None
    expected = policy.state_dict()
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        raise ConvertError(f"internal: converted tensors do not match the config: missing {missing}, extra {extra}")
    for k, v in expected.items():
        if tuple(v.shape) != tuple(state[k].shape):
            raise ConvertError(f"internal: converted tensor {k}: expected shape {shape_str(v.shape)}, "
                               f"got {shape_str(state[k].shape)}")
    for k, v in state.items():
        if not torch.isfinite(v).all():
            raise ConvertError(f"tensor {k} has non-finite values (NaN/Inf) in the source checkpoint")
    policy.load_state_dict({k: v.contiguous() for k, v in state.items()}, strict=True)
    save_policy(policy, out_dir)
    return policy


def run_main(fn):
    """Runs a converter's CLI main; ConvertError -> message on stderr, exit 2."""
    prog = os.path.basename(sys.argv[0])
    try:
        return fn()
    except ConvertError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
