#!/usr/bin/python3
"""Tests of the encoder made here (issue 17): the Python DINOv2 against the
golden fixtures, pp_sim_frames' labelled frames, a short pretraining run
whose folder the C++ encoder (pp_encode) serves with the Python model's
numbers, the random-init encoder's init, the probes, and bad input.

Environment: PP_SIM_FRAMES, PP_ENCODE (binaries), PP_GOLDEN (default
../shared/golden next to the source tree). Exit 77 (skipped) without torch."""
import json
import os
import subprocess
import sys
import tempfile
import unittest

try:
    import h5py
    import numpy as np
    import torch
except ImportError as e:  # pragma: no cover
    print(f"skipped: {e}")
    sys.exit(77)

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from encoders_reference.common import load_strict  # noqa: E402
from encoders_reference.dinov2 import Dinov2, preprocess  # noqa: E402
from encoders_reference.safetensors_io import read_safetensors  # noqa: E402

GOLDEN = os.environ.get("PP_GOLDEN", os.path.join(HERE, "..", "..", "shared", "golden"))
SIM_FRAMES = os.environ.get("PP_SIM_FRAMES", "")
ENCODE = os.environ.get("PP_ENCODE", "")
PY = sys.executable


def run(args, ok=True):
    p = subprocess.run(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=240)
    if ok and p.returncode != 0:
        raise AssertionError(f"{' '.join(args)} exited {p.returncode}:\n{p.stdout}")
    return p


class Reference(unittest.TestCase):
    def test_matches_golden_fixtures(self):
        cases = [("dinov2_tiny_sizeinterp", "size"), ("dinov2_tiny_reg4", "size"), ("dinov2_tiny_hubinterp", "hub"),
                 ("dinov2_tiny_swiglu", "hub")]
        for name, interp in cases:
            folder = os.path.join(GOLDEN, name)
            if not os.path.isdir(folder):
                self.skipTest(f"{folder}: missing (set PP_GOLDEN)")
            m = Dinov2.from_folder(folder, interp)
            load_strict(m, folder)
            io = read_safetensors(os.path.join(folder, "io.safetensors"))
            with torch.no_grad():
                cls, patches = m.split(m(io["pixel_values"]))
            self.assertLess((cls - io["cls_token"]).abs().max().item(), 1e-4, name)
            self.assertLess((patches - io["patch_tokens"]).abs().max().item(), 1e-4, name)

    def test_bad_interpolation_is_refused(self):
        with self.assertRaisesRegex(ValueError, "interpolation"):
            Dinov2({"hidden_size": 8, "patch_size": 14, "image_size": 28, "num_hidden_layers": 1,
                    "num_attention_heads": 2}, "bilinear")


@unittest.skipUnless(SIM_FRAMES and ENCODE, "PP_SIM_FRAMES and PP_ENCODE not set")
class Pipeline(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory(prefix="pp-pretrain-")
        cls.dir = cls.tmp.name
        cls.frames = os.path.join(cls.dir, "frames.hdf5")
        run([SIM_FRAMES, "--out", cls.frames, "--frames", "40", "--first-seed", "7000", "--size", "28"])
        cls.enc = os.path.join(cls.dir, "enc-pretrained")
        cls.rand = os.path.join(cls.dir, "enc-random")
        cls.log = run([PY, os.path.join(HERE, "pretrain_encoder.py"), "--frames", cls.frames, "--out", cls.enc,
                       "--random-out", cls.rand, "--steps", "4", "--hidden", "24", "--layers", "1", "--heads", "2",
                       "--size", "28", "--batch", "8", "--threads", "1"]).stdout

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def test_frames_are_labelled_scenes(self):
        with h5py.File(self.frames, "r") as f:
            self.assertEqual(f["images_front"].shape, (40, 28, 28, 3))
            self.assertEqual(f["images_wrist"].shape, (40, 28, 28, 3))
            self.assertEqual(list(f["seed"][()]), list(range(7000, 7040)))
            tasks = f.attrs["tasks"]
            self.assertEqual(tasks.decode() if isinstance(tasks, bytes) else tasks, "push_cube,pick_place")
            self.assertEqual(list(f["task_index"][()][:4]), [0, 1, 0, 1])
            obj, tcp = f["objects"][()], f["tcp"][()]
            img = f["images_front"][()]
        self.assertTrue(np.isfinite(obj).all() and np.isfinite(tcp).all())
        # objects on the table in front of the robot, TCP above it
        self.assertTrue(((obj[:, 0, 0] > 0.2) & (obj[:, 0, 0] < 0.8)).all(), obj[:, 0])
        self.assertTrue((tcp[:, 2] > 0.02).all(), tcp)
        self.assertGreater(obj[:, 0, :2].std(0).min(), 0.01)  # placed from the seed, not fixed
        self.assertGreater(img.std(), 5)  # pictures, not blank

    def test_folders_are_labelled_and_random_init_is_the_documented_one(self):
        for folder, label in [(self.enc, "pretrained here"), (self.rand, "random-init")]:
            cfg = json.load(open(os.path.join(folder, "config.json")))
            self.assertIn(label, cfg["pp_label"])
            self.assertEqual(cfg["model_type"], "dinov2")
            self.assertTrue(os.path.exists(os.path.join(folder, "preprocessor_config.json")))
        r = read_safetensors(os.path.join(self.rand, "model.safetensors"))
        p = read_safetensors(os.path.join(self.enc, "model.safetensors"))
        w = r["encoder.layer.0.mlp.fc1.weight"]
        self.assertAlmostEqual(w.std().item(), 0.02, delta=0.003)
        self.assertTrue(torch.all(r["encoder.layer.0.layer_scale1.lambda1"] == 0.1))
        self.assertFalse(torch.equal(w, p["encoder.layer.0.mlp.fc1.weight"]))  # it trained
        meta = json.load(open(os.path.join(self.enc, "pretraining.json")))
        self.assertEqual(meta["steps"], 4)
        self.assertEqual(meta["frame_seeds"], [7000, 7039])

    def test_cpp_encoder_serves_the_python_numbers(self):
        with h5py.File(self.frames, "r") as f:
            img = f["images_front"][3]
        import matplotlib.pyplot as plt
        png = os.path.join(self.dir, "frame.png")
        plt.imsave(png, img)
        out = os.path.join(self.dir, "feat.safetensors")
        run([ENCODE, "--model", self.enc, "--images", png, "--out", out, "--threads", "1"])
        cpp = read_safetensors(out)
        m = Dinov2.from_folder(self.enc)
        load_strict(m, self.enc)
        with torch.no_grad():
            cls, patches = m.split(m(preprocess(img[None])))
        self.assertEqual(tuple(cpp["patch_tokens"].shape), (1, 4, 24))
        self.assertLess((cpp["patch_tokens"].float() - patches).abs().max().item(), 1e-3)
        self.assertLess((cpp["cls_token"].float() - cls).abs().max().item(), 1e-3)
        self.assertLess((cpp["pooled"].float() - patches.mean(1)).abs().max().item(), 1e-3)

    def test_probes_report_every_feature(self):
        js = os.path.join(self.dir, "probe.json")
        run([PY, os.path.join(HERE, "probe_encoder.py"), "--frames", self.frames, "--encoder", self.enc,
             "--encoder", self.rand, "--out", js])
        r = json.load(open(js))
        self.assertEqual(set(r["encoders"]), {"enc-pretrained", "enc-random"})
        for e in r["encoders"].values():
            self.assertEqual(set(e["probes"]), {"cls", "avg_pool", "patches"})
            for p in e["probes"].values():
                for t in ("object 1 xy", "object 2 xy", "tcp xyz", "object 1 - tcp xy"):
                    self.assertTrue(np.isfinite(p[t]["r2"]) and p[t]["rmse_mm"] > 0, p)

    def test_bad_frames_are_named(self):
        bad = os.path.join(self.dir, "bad.hdf5")
        with h5py.File(bad, "w") as f:
            f["images_front"] = np.zeros((4, 30, 30, 3), np.uint8)
            f["seed"] = np.arange(4)
        p = run([PY, os.path.join(HERE, "pretrain_encoder.py"), "--frames", bad, "--out", os.path.join(self.dir, "x"),
                 "--size", "28", "--steps", "1"], ok=False)
        self.assertNotEqual(p.returncode, 0)
        self.assertIn("images_front: expected [N, 28, 28, 3] uint8, got [4, 30, 30, 3]", p.stdout)
        p = run([SIM_FRAMES, "--out", os.path.join(self.dir, "y.hdf5"), "--frames", "0"], ok=False)
        self.assertEqual(p.returncode, 2)
        self.assertIn("--frames: expected >= 1, got 0", p.stdout)


if __name__ == "__main__":
    unittest.main(verbosity=2)
