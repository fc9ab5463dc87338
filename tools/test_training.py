#!/usr/bin/python3
"""Tests of the training side (tools/patch_policy/data.py, train.py,
tools/pp_train.py) on small synthetic datasets written in the layout of
docs/DATASETS.md (index with external links, episode files, features file).

    /usr/bin/python3 tools/test_training.py [-v]

Runs on one thread in well under two minutes. When build/tools/pp_policy_run
exists, the exported checkpoints also go through the C++ engine (`parity`);
otherwise that part is skipped with a notice."""
import contextlib
import io
import json
import os
import shutil
import sys
import tempfile
import time
import unittest

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
torch.set_num_threads(1)

import h5py  # noqa: E402

from patch_policy import data as D  # noqa: E402
from patch_policy import train as TR  # noqa: E402
from patch_policy.checkpoint import load_policy  # noqa: E402

PP_POLICY_RUN = os.environ.get("PP_POLICY_RUN", os.path.join(os.path.dirname(HERE), "build", "tools",
                                                             "pp_policy_run"))
CAMERAS = ["front", "wrist"]
GH, GW, TD = 2, 2, 8
FP = "0x00c0ffee12345678"
DATASET_ID = "0x1f2e3d4c5b6a7988"


def write_dataset(root, demos=4, n=24, seed=0, cameras=CAMERAS, dataset_id=DATASET_ID, encoder_id="tiny-vit",
                  fingerprint=FP, features_name=None, actions_dim=7, gh=None, gw=None, td=None):
    """A pp_dataset folder (index + episodes/demo_N.hdf5) and its features
    file. The actions are a smooth function of a latent state that the patch
    tokens (at a state-dependent patch) and the proprioception show."""
    GH, GW, TD = gh or globals()["GH"], gw or globals()["GW"], td or globals()["TD"]
    rng = np.random.default_rng(seed)
    os.makedirs(os.path.join(root, "episodes"), exist_ok=True)
    proj = rng.standard_normal((2, TD)).astype(np.float32)
    act_map = rng.standard_normal((4, actions_dim)).astype(np.float32) * 0.5
    episodes = []
    for k in range(demos):
        t = np.arange(n) / n
        phase = rng.uniform(0, 2 * np.pi)
        s = np.stack([np.sin(2 * np.pi * t + phase), np.cos(2 * np.pi * t + phase)], 1).astype(np.float32)
        nxt = np.roll(s, -1, axis=0)
        nxt[-1] = s[-1]
        actions = (np.concatenate([s, nxt - s], 1) @ act_map).astype(np.float32)
        q = np.concatenate([s, s * 0.5, s[:, :1] * 0.1, s[:, 1:] * 0.2, s[:, :1] ** 2], 1).astype(np.float64)
        grip = (0.04 + 0.01 * s[:, :1]).astype(np.float64)
        path = os.path.join(root, "episodes", f"demo_{k}.hdf5")
        with h5py.File(path, "w") as f:
            g = f.create_group(f"data/demo_{k}")
            g.attrs.update({"num_samples": np.int64(n), "task": "synthetic", "seed": np.int64(k),
                            "episode_id": f"ep{k}", "success": np.int64(1), "reason": "success",
                            "start_ns": np.int64(0), "end_ns": np.int64(n * 10 ** 8), "producer": "sim_expert",
                            "policy_id": "", "action_space": "joint_position", "action_dt_s": 0.1,
                            "alignment": "first camera is the sample clock"})
            for cam in cameras:
                g.create_dataset(f"obs/{cam}_image", data=rng.integers(0, 255, (n, 8, 8, 3), dtype=np.uint8),
                                 chunks=(1, 8, 8, 3))
            g.create_dataset("obs/robot0_joint_pos", data=q)
            g.create_dataset("obs/robot0_joint_vel", data=np.zeros((n, 7)))
            g.create_dataset("obs/robot0_gripper_width", data=grip)
            g.create_dataset("obs/robot0_eef_pos", data=np.zeros((n, 3)))
            g.create_dataset("obs/robot0_eef_quat", data=np.tile([0, 0, 0, 1.0], (n, 1)))
            g.create_dataset("actions", data=actions)
            g.create_dataset("rewards", data=np.eye(1, n, n - 1, dtype=np.float32)[0])
            g.create_dataset("dones", data=np.eye(1, n, n - 1, dtype=np.uint8)[0])
            g.create_dataset("stamps/capture_ns", data=np.arange(n, dtype=np.int64) * 10 ** 8)
            g.create_dataset("stamps/state_ns", data=np.arange(n, dtype=np.int64) * 10 ** 8)
            for cam in cameras:
                g.create_dataset(f"stamps/{cam}_capture_ns", data=np.arange(n, dtype=np.int64) * 10 ** 8)
            g.create_dataset("chunks/seq", data=np.arange(1, dtype=np.uint64))
            g.create_dataset("chunks/t0_ns", data=np.zeros(1, dtype=np.int64))
            g.create_dataset("chunks/dt_ns", data=np.full(1, 10 ** 8, dtype=np.int64))
            g.create_dataset("chunks/actions", data=np.zeros((1, 4, actions_dim), dtype=np.float32))
        episodes.append((k, s))
    index = os.path.join(root, "dataset.hdf5")
    with h5py.File(index, "w") as f:
        g = f.create_group("data")
        for k, _ in episodes:
            g[f"demo_{k}"] = h5py.ExternalLink(f"episodes/demo_{k}.hdf5", f"/data/demo_{k}")
        env = {"env_name": "synthetic", "type": "pp_sim_world",
               "env_kwargs": {"cell_id": "cell0", "cameras": {c: {"width": 8, "height": 8, "fx": 8, "fy": 8,
                                                                  "cx": 4, "cy": 4, "T_base_camera": [0] * 16,
                                                                  "on_hand": c == "wrist"} for c in cameras},
                              "sample_rate_hz": 10}}
        g.attrs.update({"total": np.int64(demos * n), "env_args": json.dumps(env), "pp_format": "pp_dataset",
                        "pp_format_version": np.int64(1), "pp_dataset_id": dataset_id,
                        "cameras": json.dumps(cameras)})
    feats = os.path.join(root, features_name or f"features_{encoder_id}.hdf5")
    with h5py.File(feats, "w") as f:
        f.attrs.update({"pp_format": "pp_features", "pp_format_version": np.int64(1), "encoder_id": encoder_id,
                        "encoder_fingerprint": fingerprint, "encoder_model_dir": "/models/tiny",
                        "model_type": "dinov2", "grid_h": np.int64(GH), "grid_w": np.int64(GW),
                        "token_dim": np.int64(TD), "image_h": np.int64(28), "image_w": np.int64(28),
                        "has_cls": np.int64(1), "cameras": json.dumps(cameras), "dataset_id": dataset_id})
        for k, s in episodes:
            g = f.create_group(f"data/demo_{k}")
            g.attrs["num_samples"] = np.int64(n)
            for v, cam in enumerate(cameras):
                tok = rng.standard_normal((n, GH * GW, TD)).astype(np.float32) * 0.3
                where = ((s[:, 0] > 0).astype(int) * 2 + (s[:, 1] > 0).astype(int) + v) % (GH * GW)
                tok[np.arange(n), where] += s @ proj + 1.0
                g.create_dataset(f"{cam}/patch_tokens", data=tok.astype(np.float16))
                g.create_dataset(f"{cam}/cls", data=tok.mean(1).astype(np.float16))
                g.create_dataset(f"{cam}/pooled", data=tok.mean(1).astype(np.float16))
    return index, feats


TINY = ["--d-model", "32", "--layers", "2", "--heads", "4", "--batch", "8", "--val-every", "10", "--quiet",
        "--threads", "1"]
TINY_VQ = TINY + ["--head", "vqbet", "--vq-latent", "16", "--vq-codes", "8", "--vq-hidden", "32",
                  "--vq-decoder-hidden", "32", "--vqvae-batch", "64", "--lr", "1e-3", "--chunk", "3"]
TINY_DP = TINY + ["--head", "diffusion", "--dp-d-model", "32", "--dp-layers", "2", "--dp-heads", "4",
                  "--lr", "1e-3", "--chunk", "3", "--warmup", "2", "--inference-steps", "5",
                  "--train-timesteps", "20"]


def run_cli(args):
    """TR.main(args) with stderr captured: (exit code, stderr text)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = TR.main(args)
    return rc, err.getvalue()


def read_json(path):
    with open(path) as f:
        return json.load(f)


def read_text(path):
    with open(path) as f:
        return f.read()


def losses(run_dir):
    import csv
    with open(os.path.join(run_dir, "losses.csv")) as f:
        return [(r["stage"], int(r["step"]), float(r["loss"])) for r in csv.DictReader(f)]


class Base(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.mkdtemp(prefix="pp-train-test-")
        cls.ds, cls.ft = write_dataset(os.path.join(cls.tmp, "ds"))

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def path(self, *p):
        return os.path.join(self.tmp, *p)

    def train(self, out, extra, expect=0):
        rc, err = run_cli(["--dataset", self.ds, "--features", self.ft, "--out", self.path(out)] + extra)
        self.assertEqual(rc, expect, err)
        return err


class TestTraining(Base):
    def test_vqbet_trains_deterministic_and_resumes(self):
        args = TINY_VQ + ["--steps", "30", "--vqvae-steps", "80", "--seed", "3"]
        self.train("vq_a", args)
        la = losses(self.path("vq_a"))
        self.assertEqual(len(la), 110)
        self.assertTrue(all(np.isfinite(x[2]) for x in la))
        pol = [x[2] for x in la if x[0] == "policy"]
        vq = [x[2] for x in la if x[0] == "vqvae"]
        self.assertLess(np.mean(pol[-5:]), np.mean(pol[:5]), "VQ-BeT policy loss did not decrease")
        self.assertLess(np.mean(vq[-5:]), np.mean(vq[:5]), "VQ-VAE loss did not decrease")
        for f in ("losses.png", "losses.csv", "training.json", "run.json", "state.pt"):
            self.assertTrue(os.path.isfile(self.path("vq_a", f)), f)
        # same seed, same data: same losses
        self.train("vq_b", args)
        self.assertEqual(la, losses(self.path("vq_b")))
        # interrupted inside stage 2 then resumed: identical
        self.train("vq_c", args + ["--stop-at", "93"])
        self.assertEqual(len(losses(self.path("vq_c"))), 93)
        rc, err = run_cli(["--out", self.path("vq_c"), "--resume", "--quiet"])
        self.assertEqual(rc, 0, err)
        self.assertEqual(la, losses(self.path("vq_c")))
        # interrupted inside stage 1
        self.train("vq_d", args + ["--stop-at", "37"])
        rc, err = run_cli(["--out", self.path("vq_d"), "--resume", "--quiet"])
        self.assertEqual(rc, 0, err)
        self.assertEqual(la, losses(self.path("vq_d")))
        sa = torch.load(self.path("vq_a", "state.pt"))["policy"]
        sd = torch.load(self.path("vq_d", "state.pt"))["policy"]
        for k in sa:
            self.assertTrue(torch.equal(sa[k], sd[k]), k)
        # a changed hyperparameter on --resume is refused
        rc, err = run_cli(["--out", self.path("vq_d"), "--resume", "--lr", "0.5"])
        self.assertEqual(rc, 2)
        self.assertIn("--lr", err)
        t = read_json(self.path("vq_a", "training.json"))
        self.assertEqual(t["cameras"], CAMERAS)
        self.assertEqual(t["encoder"], {"id": "tiny-vit", "fingerprint": FP})
        self.assertEqual(len(t["split"]["val"]), 1)
        self.assertIn("policy", t["final_losses"])
        self.assertTrue(t["finished"])
        # export + load_policy == trained model; extra files; registration
        self.export_and_check("vq_a", "ckpt_vq")

    def test_diffusion_trains_deterministic_and_resumes(self):
        args = TINY_DP + ["--steps", "40", "--seed", "5"]
        self.train("dp_a", args)
        la = losses(self.path("dp_a"))
        self.assertEqual(len(la), 40)
        y = [x[2] for x in la]
        self.assertTrue(all(np.isfinite(y)))
        self.assertLess(np.mean(y[-8:]), np.mean(y[:8]), "Diffusion loss did not decrease")
        self.train("dp_c", args + ["--stop-at", "17"])
        rc, err = run_cli(["--out", self.path("dp_c"), "--resume", "--quiet"])
        self.assertEqual(rc, 0, err)
        self.assertEqual(la, losses(self.path("dp_c")))
        sa = torch.load(self.path("dp_a", "state.pt"))
        sc = torch.load(self.path("dp_c", "state.pt"))
        for k in sa["ema"]:
            self.assertTrue(torch.equal(sa["ema"][k], sc["ema"][k]), k)
        self.assertEqual(sa["ema_step"], 40)
        self.export_and_check("dp_a", "ckpt_dp")

    def test_variants(self):
        """cls tokens without proprio, compression, masks, image goal: a few steps each, exported."""
        for name, extra in [("cls", ["--tokens", "cls", "--no-proprio"]),
                            ("pool", ["--tokens", "pooled", "--proprio-dim", "7", "--mask", "full"]),
                            ("avg", ["--compress", "avg_pool:1x1", "--mask", "token_causal"]),
                            ("conv", ["--compress", "conv:2:1:8", "--goal", "image", "--sequential-select"])]:
            with self.subTest(name=name):
                self.train("var_" + name, TINY_VQ + ["--steps", "4", "--vqvae-steps", "60"] + extra)
                self.export_and_check("var_" + name, "ckpt_" + name, parity_windows=2)
        self.train("var_dpgoal", TINY_DP + ["--steps", "3", "--goal", "image", "--tokens", "pooled", "--lazy", "yes"])
        self.export_and_check("var_dpgoal", "ckpt_dpgoal", parity_windows=2)

    def export_and_check(self, run, ckpt, parity_windows=8):
        out = self.path(ckpt)
        rc, err = run_cli(["export", self.path(run), "--out", out, "--policy-id", "test-" + ckpt])
        self.assertEqual(rc, 0, err)
        for f in ("config.json", "model.safetensors", "training.json", "registration.pbtxt"):
            self.assertTrue(os.path.isfile(os.path.join(out, f)), f)
        cfg = read_json(os.path.join(out, "config.json"))
        self.assertEqual(cfg["encoder"], {"id": "tiny-vit", "fingerprint": FP})
        self.assertFalse(cfg["pp_random_weights"])
        self.assertEqual(cfg["policy_id"], "test-" + ckpt)
        reg = read_text(os.path.join(out, "registration.pbtxt"))
        self.assertIn(f'policies {{ encoder_id: "tiny-vit" encoder_fingerprint: {FP} checkpoint_dir: "{out}" }}',
                      reg)
        # never overwritten without --force
        rc, err = run_cli(["export", self.path(run), "--out", out])
        self.assertEqual(rc, 2)
        self.assertIn("--force", err)
        rc, err = run_cli(["export", self.path(run), "--out", out, "--force", "--policy-id", "test-" + ckpt])
        self.assertEqual(rc, 0, err)
        # the export (folded proprio normalisation, action scale/offset) equals the trained model on held-out data
        r, state = TR.open_run(self.path(run))
        tm = TR.trained_model(r, state)
        exported = load_policy(out)
        data = D.load(self.ds, self.ft, tokens=r["config"]["observation"]["tokens"],
                      proprio_dim=r["config"]["observation"]["proprio_dim"])
        names = [d.name for d in data.demos]
        w = D.Windows(data, [names.index(n) for n in r["split"]["val"]], r["config"]["observation"]["frames"],
                      goal=r["config"]["observation"]["goal"])
        b = w.batch(list(range(0, len(w), 3)))
        pd = r["config"]["observation"]["proprio_dim"]
        feats = torch.from_numpy(b["features"])
        prop = torch.from_numpy(b["proprio"][..., :pd]) if pd else None
        goal = torch.from_numpy(b["goal"]) if "goal" in b else None
        inj = TR._random_injection(r["config"], torch.Generator().manual_seed(0), batch=feats.shape[0])
        a = tm.predict(feats, prop, goal, **inj)["actions"]
        e = exported.predict(feats, goal, prop, **inj)["actions"]
        self.assertLess((a - e).abs().max().item(), 1e-4)
        self.assertGreater(a.abs().max().item(), 0.0)
        if pd:  # proprio normalisation is folded: raw proprio in, un-normalised actions out
            self.assertFalse(torch.allclose(state["policy"]["trunk.input.weight"],
                                            exported.state_dict()["trunk.input.weight"]))
        if os.access(PP_POLICY_RUN, os.X_OK):
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
                rc = TR.main(["parity", self.path(run), "--checkpoint", out, "--pp-policy-run", PP_POLICY_RUN,
                              "--windows", str(parity_windows)])
            self.assertEqual(rc, 0, buf.getvalue())
            print(f"\n[{ckpt}] " + buf.getvalue().strip().splitlines()[-1], file=sys.stderr)
        else:
            NOTICES.add(f"parity with the C++ engine skipped: {PP_POLICY_RUN} does not exist (build it)")


NOTICES = set()


class TestPosEmbed(unittest.TestCase):
    def test_sincos_not_zero_and_distinct(self):
        for tokens, compress in (("patches", "none"), ("cls", "none"), ("patches", "avg_pool:2x2")):
            meta = {"action_dim": 7, "cameras": CAMERAS, "grid_h": 4, "grid_w": 4, "token_dim": 8,
                    "encoder_id": "x", "encoder_fingerprint": FP, "action_space": "joint_position",
                    "action_dt": 0.1, "dataset_path": "d", "features_path": "f"}
            o = TR.resolve_options({"head": "vqbet", "d_model": 32, "layers": 1, "heads": 4, "tokens": tokens,
                                    "compress": compress, "frames": 3})
            cfg = TR.build_config(o, meta)
            torch.manual_seed(0)
            pol = TR.Policy(cfg)
            TR.init_policy(pol, cfg)
            pe = pol.trunk.pos_embed.detach()
            n = cfg["trunk"]["max_positions"]
            self.assertGreater(pe.abs().sum().item(), 0.0)
            # every token position has its own code (location is recoverable)
            d = torch.cdist(pe[:n], pe[:n]) + torch.eye(n) * 1e3
            self.assertGreater(d.min().item(), 1e-3, f"{tokens} {compress}: two positions share a code")
            self.assertTrue(torch.equal(pe, TR.sincos_pos_embed(cfg)))


class TestBadInputs(Base):
    def expect_error(self, ds, ft, *needles, extra=()):
        rc, err = run_cli(["--dataset", ds, "--features", ft, "--out", self.path("bad_run_" + str(time.time_ns()))]
                          + TINY_VQ + ["--steps", "1", "--vqvae-steps", "1"] + list(extra))
        self.assertEqual(rc, 2, err)
        self.assertNotIn("Traceback", err)
        for n in needles:
            self.assertIn(n, err)
        return err

    def copy(self, name):
        dst = self.path(name)
        shutil.copytree(self.path("ds"), dst)
        return os.path.join(dst, "dataset.hdf5"), os.path.join(dst, "features_tiny-vit.hdf5")

    def test_truncated_episode(self):
        ds, ft = self.copy("trunc")
        ep = os.path.join(os.path.dirname(ds), "episodes", "demo_2.hdf5")
        with h5py.File(ep, "a") as f:
            a = f["data/demo_2/actions"][()]
            del f["data/demo_2/actions"]
            f["data/demo_2/actions"] = a[:-5]
        err = self.expect_error(ds, ft, ep, "/data/demo_2/actions", "expected shape [24 (num_samples), A]",
                                "got [19, 7]", "truncated")
        # --skip-bad-demos leaves it out with a warning
        rc, err = run_cli(["--dataset", ds, "--features", ft, "--out", self.path("trunc_skip"), "--skip-bad-demos"]
                          + TINY_VQ + ["--steps", "1", "--vqvae-steps", "1"])
        self.assertEqual(rc, 0, err)
        self.assertIn("warning: skipped", err)
        t = read_json(self.path("trunc_skip", "training.json"))
        self.assertNotIn("demo_2", t["split"]["train"] + t["split"]["val"])
        self.assertEqual(len(t["skipped_demos"]), 1)

    def test_truncated_obs_and_features(self):
        ds, ft = self.copy("trunc2")
        ep = os.path.join(os.path.dirname(ds), "episodes", "demo_1.hdf5")
        with h5py.File(ep, "a") as f:
            q = f["data/demo_1/obs/robot0_joint_pos"][()]
            del f["data/demo_1/obs/robot0_joint_pos"]
            f["data/demo_1/obs/robot0_joint_pos"] = q[:20]
        self.expect_error(ds, ft, ep, "/data/demo_1/obs/robot0_joint_pos", "expected 24 rows", "got 20")
        ds, ft = self.copy("trunc3")
        with h5py.File(ft, "a") as f:
            t = f["data/demo_3/wrist/patch_tokens"][()]
            del f["data/demo_3/wrist/patch_tokens"]
            f["data/demo_3/wrist/patch_tokens"] = t[:10]
        self.expect_error(ds, ft, ft, "/data/demo_3/wrist/patch_tokens", "expected shape [24, 4, 8]", "got [10, 4, 8]")

    def test_fingerprint_mismatch(self):
        self.expect_error(self.ds, self.ft, self.ft, "encoder_fingerprint", "expected 0x1111111111111111",
                          f"got {FP}", extra=["--encoder-fingerprint", "0x1111111111111111"])
        # a run resumed with the features of another encoder
        root = self.path("other_enc")
        ds2, ft2 = write_dataset(root, fingerprint="0x2222222222222222", encoder_id="other")
        shutil.copy(ft2, os.path.join(os.path.dirname(self.ds), "features_other.hdf5"))
        ft_other = os.path.join(os.path.dirname(self.ds), "features_other.hdf5")
        self.train("fp_run", TINY_VQ + ["--steps", "2", "--vqvae-steps", "2", "--stop-at", "1"])
        rc, err = run_cli(["--out", self.path("fp_run"), "--resume", "--features", ft_other])
        self.assertEqual(rc, 2, err)
        self.assertIn(ft_other, err)
        self.assertIn(f"expected {FP} (the run being resumed", err)
        self.assertIn("got 0x2222222222222222", err)

    def test_nan_actions_and_proprio(self):
        ds, ft = self.copy("nan")
        ep = os.path.join(os.path.dirname(ds), "episodes", "demo_0.hdf5")
        with h5py.File(ep, "a") as f:
            f["data/demo_0/actions"][13, 4] = np.nan
        self.expect_error(ds, ft, ep, "/data/demo_0/actions", "row 13 (column 4)", "nan")
        ds, ft = self.copy("inf")
        ep = os.path.join(os.path.dirname(ds), "episodes", "demo_3.hdf5")
        with h5py.File(ep, "a") as f:
            f["data/demo_3/obs/robot0_gripper_width"][7, 0] = np.inf
        self.expect_error(ds, ft, ep, "/data/demo_3/obs/robot0_gripper_width", "row 7 (column 0)", "inf")

    def test_dataset_id_mismatch(self):
        root = self.path("other_ds")
        _, ft2 = write_dataset(root, dataset_id="0x9999999999999999")
        self.expect_error(self.ds, ft2, ft2, "dataset_id", f"expected '{DATASET_ID}'", "got '0x9999999999999999'")

    def test_missing_key_and_formats(self):
        ds, ft = self.copy("missing")
        ep = os.path.join(os.path.dirname(ds), "episodes", "demo_1.hdf5")
        with h5py.File(ep, "a") as f:
            del f["data/demo_1/obs/robot0_gripper_width"]
        self.expect_error(ds, ft, ep, "/data/demo_1/obs/robot0_gripper_width: missing")
        ds, ft = self.copy("missing_feat")
        with h5py.File(ft, "a") as f:
            del f["data/demo_2/front/patch_tokens"]
        self.expect_error(ds, ft, ft, "/data/demo_2/front/patch_tokens: missing")
        ds, ft = self.copy("dangling")
        os.remove(os.path.join(os.path.dirname(ds), "episodes", "demo_3.hdf5"))
        self.expect_error(ds, ft, ds, "/data/demo_3", "external link to episodes/demo_3.hdf5")
        # swapped arguments: not a pp_dataset / not a pp_features file
        self.expect_error(self.ft, self.ds, self.ft, "'pp_format': expected 'pp_dataset'")
        self.expect_error(self.ds, self.ds, self.ds, "'pp_format': expected 'pp_features'", "--dataset")
        junk = self.path("junk.hdf5")
        with open(junk, "w") as f:
            f.write("not hdf5")
        self.expect_error(junk, self.ft, junk, "cannot open as HDF5")


if __name__ == "__main__":
    t0 = time.time()
    prog = unittest.main(exit=False, verbosity=2 if "-v" in sys.argv else 1)
    for n in sorted(NOTICES):
        print(f"NOTICE: {n}", file=sys.stderr)
    print(f"test_training.py: {time.time() - t0:.1f} s", file=sys.stderr)
    sys.exit(0 if prog.result.wasSuccessful() else 1)
