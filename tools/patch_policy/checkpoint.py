"""The checkpoint folder: config.json + model.safetensors (float32). A small
safetensors reader/writer (the format is a length-prefixed JSON header and
raw little-endian data), so only torch and the standard library are needed."""
import json
import os
import struct

import torch

from .model import Policy

_DT = {"F32": torch.float32, "F64": torch.float64, "I64": torch.int64, "I32": torch.int32, "F16": torch.float16}
_NAMES = {v: k for k, v in _DT.items()}


def write_safetensors(path, tensors, metadata=None):
    header, blobs, off = {}, [], 0
    for name in sorted(tensors):
        t = tensors[name].detach().contiguous().cpu()
        if t.dtype not in _NAMES:
            t = t.float()
        b = t.numpy().tobytes()
        header[name] = {"dtype": _NAMES[t.dtype], "shape": list(t.shape), "data_offsets": [off, off + len(b)]}
        blobs.append(b)
        off += len(b)
    if metadata:
        header["__metadata__"] = {k: str(v) for k, v in metadata.items()}
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)


def read_safetensors(path):
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        data = f.read()
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        a, b = info["data_offsets"]
        out[name] = torch.frombuffer(bytearray(data[a:b]), dtype=_DT[info["dtype"]]).reshape(info["shape"]).clone()
    return out


def save_policy(policy, folder):
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "config.json"), "w") as f:
        json.dump(policy.cfg, f, indent=2)
        f.write("\n")
    write_safetensors(os.path.join(folder, "model.safetensors"),
                      {k: v.float() for k, v in policy.state_dict().items()}, {"format": "pt"})


def load_policy(folder):
    with open(os.path.join(folder, "config.json")) as f:
        cfg = json.load(f)
    p = Policy(cfg)
    p.load_state_dict(read_safetensors(os.path.join(folder, "model.safetensors")), strict=True)
    return p.eval()
