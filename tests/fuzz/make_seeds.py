#!/usr/bin/python3
"""Writes the seed corpora of the file-reading fuzz targets (tests/fuzz/README.md).

    tests/fuzz/make_seeds.py [--build build]

Seeds are valid inputs the project already has (deploy/*.pbtxt, the encoder
configs of tests/data, the golden model configs, a policy checkpoint's
config.json written by pp_make_demo_models) and regressions: inputs that
crashed a reader before issue 20 (named regress_*). The messages corpus is
written by build/fuzz/pp_fuzz_make_message_seeds. Existing files are
overwritten; files found by fuzzing and added by hand stay.
"""
import argparse
import json
import os
import struct
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CORPUS = os.path.join(ROOT, "tests", "fuzz", "corpus")


def put(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


def safetensors(header, data=b""):
    h = json.dumps(header).encode() if not isinstance(header, bytes) else header
    return struct.pack("<Q", len(h)) + h + data


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--build", default=os.path.join(ROOT, "build"))
    a = ap.parse_args()

    # safetensors: one tensor per dtype, metadata, an empty tensor; regressions
    put("safetensors", "f32_f16_bf16", safetensors(
        {"a": {"dtype": "F32", "shape": [2, 2], "data_offsets": [0, 16]},
         "b": {"dtype": "F16", "shape": [2], "data_offsets": [16, 20]},
         "c": {"dtype": "BF16", "shape": [2], "data_offsets": [20, 24]},
         "__metadata__": {"format": "pt"}},
        struct.pack("<4f", 1, 2, 3, 4) + struct.pack("<2H", 0x3C00, 0xC000) + struct.pack("<2H", 0x3F80, 0x4040)))
    put("safetensors", "empty_tensor", safetensors({"e": {"dtype": "F32", "shape": [0, 3], "data_offsets": [0, 0]}}))
    put("safetensors", "i64_u8", safetensors(
        {"i": {"dtype": "I64", "shape": [1], "data_offsets": [0, 8]}, "u": {"dtype": "U8", "shape": [2], "data_offsets": [8, 10]}},
        struct.pack("<q", -5) + b"\x01\x02"))
    put("safetensors", "regress_number_overflow",
        safetensors(b'{"w":{"dtype":"F32","shape":[1e999],"data_offsets":[0,4]}}', b"\0" * 4))
    put("safetensors", "regress_deep_nesting", safetensors(b'{"w":' + b"[" * 100000 + b"]" * 100000 + b"}"))

    # json_configs: byte 0 = config.json, 1 = preprocessor_config.json, 2 = policy config.json
    def read(p):
        with open(p, "rb") as f:
            return f.read()
    golden = os.path.join(ROOT, "..", "shared", "golden")
    for name in ("dinov2_tiny_sizeinterp", "dinov2_tiny_reg4", "dinov2_tiny_swiglu"):
        p = os.path.join(golden, name, "config.json")
        if os.path.exists(p):
            put("json_configs", "config_" + name, b"\0" + read(p))
    encs = os.path.join(ROOT, "tests", "data", "encoders")
    for name in sorted(os.listdir(encs)):
        for file, tag in (("config.json", b"\0"), ("preprocessor_config.json", b"\1")):
            p = os.path.join(encs, name, file)
            if os.path.exists(p):
                put("json_configs", f"{file.split('.')[0]}_{name}", tag + read(p))
    policy = os.path.join(a.build, "demo_models", "vqbet-demo", "config.json")
    if os.path.exists(policy):
        put("json_configs", "policy_vqbet_demo", b"\2" + read(policy))
    else:
        print(f"make_seeds: {policy} missing (build pp_make_demo_models); policy seed not written", file=sys.stderr)
    put("json_configs", "regress_number_overflow", b'\0{"model_type": "dinov2", "hidden_size": 1e999}')
    put("json_configs", "regress_deep_nesting", b'\0{"model_type": ' + b"[" * 100000 + b"]" * 100000 + b"}")
    put("json_configs", "regress_policy_number_overflow", b'\2{"format": "patch_policy", "format_version": 1e999}')

    # textproto: byte 0 camera-encoder, 1 policy-trunk, 2 franka-bridge; "#--set" lines are overrides
    deploy = os.path.join(ROOT, "deploy")
    for tag, files in ((b"\0", ["camera_encoder.pbtxt"]), (b"\1", ["policy_trunk.pbtxt"]),
                       (b"\2", ["franka_bridge.pbtxt", "franka_bridge_sim.pbtxt"])):
        for f in files:
            put("textproto", f.split(".")[0], tag + read(os.path.join(deploy, f)))
    put("textproto", "bridge_with_overrides",
        b"\2" + read(os.path.join(deploy, "franka_bridge_sim.pbtxt")) + b"\n#--set\nwatchdog_ms=50\nnot_a_field=1\n")
    base = b'identity { service_id: "enc" }\ncameras { id: "cam0" }\nencoder { model_dir: "." }\n'
    put("textproto", "regress_long_unknown_field", b"\0" + base + b"z" * 60000 + b": 1\n")
    put("textproto", "regress_long_enum_value", b"\0" + base + b"output_dtype: " + b"F" * 60000 + b"\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
