"""Training data: a recorded dataset (DIR/dataset.hdf5, docs/DATASETS.md) and
its precomputed features file (DIR/features_<ID>.hdf5) into training
windows, with strict validation.

A window at sample i of a demo holds frames i-T+1 .. i (indices below 0 are
frame 0 again, as Policy.pad pads a short window at serving). Per frame:
the views' tokens concatenated view-major in the features file's camera
order (`patches`: patch_tokens, `cls`: the CLS token of each view, `pooled`:
the pooled token of each view) and the proprioception [joint_pos (7),
gripper_width (1)] (the first proprio_dim of them). Action rows are taken
with the index clamped to the demo (a row before the start is row 0, past
the end the last row), as Diffusion Policy's sequence sampler pads.

Every problem is a DatasetError whose message names the file, the HDF5 path,
what was expected and what was found. Per-demo problems (truncated episode,
missing key, non-finite values, no features for the demo) can be turned into
warnings with skip_bad_demos=True: the demo is left out and the warning kept
in TrainingData.warnings.

Needs numpy and h5py (Debian python3-numpy, python3-h5py)."""
import json
import os
import re

import numpy as np

try:
    import h5py
except ImportError:  # pragma: no cover - reported when used
    h5py = None

FINGERPRINT_RE = re.compile(r"^0x[0-9a-fA-F]{16}$")
TOKENS = ("patches", "cls", "pooled")
PROPRIO_KEYS = (("obs/robot0_joint_pos", 7), ("obs/robot0_gripper_width", 1))


class DatasetError(Exception):
    """Bad training input; the message says which file, which HDF5 path,
    what was expected and what was found."""


class DemoError(DatasetError):
    """A problem confined to one demo (can be skipped with --skip-bad-demos)."""


def _need_h5py():
    if h5py is None:
        raise DatasetError("h5py is not installed (Debian: apt-get install python3-h5py)")


def _text(v):
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray) and v.shape == ():
        return _text(v[()])
    return v if isinstance(v, str) else str(v)


def _attr(obj, name, fname, kind="str", required=True, default=None):
    """An attribute of an HDF5 object, checked; errors name file and path."""
    where = f"{fname}: {obj.name} attribute '{name}'"
    if name not in obj.attrs:
        if required:
            raise DatasetError(f"{where}: missing (expected {kind})")
        return default
    v = obj.attrs[name]
    if kind == "str":
        return _text(v)
    if kind == "int":
        try:
            a = np.asarray(v)
            if a.size != 1 or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.bool_)):
                raise TypeError
            return int(a.reshape(()))
        except (TypeError, ValueError):
            raise DatasetError(f"{where}: expected an integer, got {v!r}") from None
    if kind == "float":
        try:
            a = np.asarray(v, dtype=np.float64)
            if a.size != 1:
                raise TypeError
            return float(a.reshape(()))
        except (TypeError, ValueError):
            raise DatasetError(f"{where}: expected a number, got {v!r}") from None
    if kind == "json_list":
        s = _text(v)
        try:
            x = json.loads(s)
        except ValueError as e:
            raise DatasetError(f"{where}: expected a JSON list of camera names, got {s!r} ({e})") from None
        if not isinstance(x, list) or not x or not all(isinstance(c, str) and c for c in x):
            raise DatasetError(f"{where}: expected a non-empty JSON list of camera names, got {s!r}")
        if len(set(x)) != len(x):
            raise DatasetError(f"{where}: camera names repeat: {s!r}")
        return x
    raise AssertionError(kind)


def _open(path, what):
    _need_h5py()
    if not os.path.isfile(path):
        raise DatasetError(f"{path}: no such file ({what})")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path}: cannot open as HDF5 ({what}): {e}") from None


def _dataset(group, key, fname, shape=None, what="", error=DatasetError):
    """group[key] as an h5py Dataset, with its shape checked; shape entries
    None match anything. fname: the file that holds group."""
    desc = f" ({what})" if what else ""
    exp = " [" + ", ".join("N" if s is None else str(s) for s in shape) + "]" if shape is not None else ""
    if key not in group:
        raise error(f"{fname}: {group.name.rstrip('/')}/{key}: missing{desc}; expected a dataset{exp}")
    d = group[key]
    path = d.name
    if not isinstance(d, h5py.Dataset):
        raise error(f"{fname}: {path}: expected a dataset{exp}{desc}, got a group")
    if shape is not None:
        ok = len(d.shape) == len(shape) and all(s is None or s == a for s, a in zip(shape, d.shape))
        if not ok:
            raise error(f"{fname}: {path}: expected shape{exp}{desc}, got {list(d.shape)}")
    return d


def first_non_finite(a):
    """(row, column, value) of the first non-finite element of a 2-D array, or None."""
    bad = ~np.isfinite(a)
    if not bad.any():
        return None
    flat = bad.reshape(bad.shape[0], -1)
    r = int(np.argmax(flat.any(axis=1)))
    c = int(np.argmax(flat[r]))
    return r, c, a.reshape(a.shape[0], -1)[r, c]


def _check_finite(a, fname, path, what, error=DemoError):
    bad = first_non_finite(a)
    if bad is not None:
        r, c, v = bad
        raise error(f"{fname}: {path}: row {r} (column {c}) is not finite ({v}); {what} must be finite")


def _demo_index(name):
    m = re.fullmatch(r"demo_(\d+)", name)
    return int(m.group(1)) if m else None


class Demo:
    """One episode: actions [N, A] float32, proprio [N, 8] float32 (the first
    proprio_dim columns meaningful), tokens per camera (in memory float16, or
    the h5py datasets when lazy)."""

    def __init__(self, name, n, actions, proprio, tokens, attrs):
        self.name = name
        self.n = n
        self.actions = actions
        self.proprio = proprio
        self.tokens = tokens  # list (camera order) of arrays [N, p, D] or h5py datasets
        self.attrs = attrs
        self._cat = None

    def frames(self, idx):
        """Tokens of the given frame indices (in range): float32 [len, P, D]."""
        idx = np.asarray(idx, dtype=np.int64)
        if isinstance(self.tokens, np.ndarray):
            return self.tokens[idx].astype(np.float32)
        uniq, inv = np.unique(idx, return_inverse=True)
        parts = []
        for d in self.tokens:
            x = d[uniq.tolist()]
            if x.ndim == 2:
                x = x[:, None, :]
            parts.append(np.asarray(x, dtype=np.float32))
        return np.concatenate(parts, axis=1)[inv]


class TrainingData:
    """dataset.hdf5 + features file, validated. Attributes: demos (list of
    Demo), cameras (features file order), encoder_id, encoder_fingerprint,
    dataset_id, grid_h, grid_w, token_dim, tokens, tokens_per_frame,
    action_dim, action_space, action_dt, proprio_dim, warnings."""

    def __init__(self, dataset_path, features_path, tokens="patches", proprio_dim=8, expected_fingerprint=None,
                 fingerprint_source="--encoder-fingerprint", skip_bad_demos=False, lazy=None, max_memory_gb=16.0,
                 demos=None, check_features_finite=True):
        if tokens not in TOKENS:
            raise DatasetError(f"--tokens: expected one of {', '.join(TOKENS)}, got {tokens!r}")
        if proprio_dim not in (0, 7, 8):
            raise DatasetError(f"proprio_dim: expected 0, 7 or 8, got {proprio_dim}")
        self.dataset_path = os.path.abspath(dataset_path)
        self.features_path = os.path.abspath(features_path)
        self.tokens = tokens
        self.proprio_dim = proprio_dim
        self.warnings = []
        self._files = []
        ds = _open(self.dataset_path, "the dataset index, DIR/dataset.hdf5")
        self._files.append(ds)
        self._read_dataset_attrs(ds)
        ft = _open(self.features_path, "a features file, DIR/features_<ID>.hdf5")
        self._files.append(ft)
        self._read_features_attrs(ft, expected_fingerprint, fingerprint_source)
        names = self._demo_names(ds)
        if demos is not None:
            missing = [d for d in demos if d not in names]
            if missing:
                raise DatasetError(f"{self.dataset_path}: /data: demo(s) {', '.join(missing)} of the run are not in "
                                   f"the dataset (it has {len(names)} demos)")
            names = list(demos)
        est = self._estimate_bytes(ft, names)
        self.lazy = (est > max_memory_gb * 2 ** 30) if lazy is None else lazy
        self.demos = []
        errors = []
        for name in names:
            try:
                self.demos.append(self._load_demo(ds, ft, name, check_features_finite))
            except DemoError as e:
                errors.append(str(e))
        if errors:
            if not skip_bad_demos:
                more = f"\n  ... and {len(errors) - 10} more" if len(errors) > 10 else ""
                raise DatasetError(f"{len(errors)} bad demo(s) (--skip-bad-demos leaves them out):\n  "
                                   + "\n  ".join(errors[:10]) + more)
            self.warnings.extend(f"skipped: {e}" for e in errors)
        if not self.demos:
            raise DatasetError(f"{self.dataset_path}: /data: no usable demos"
                               + (f" ({len(errors)} skipped as bad)" if errors else ""))
        if not self.lazy:
            self.close()

    # -- attributes ----------------------------------------------------------
    def _read_dataset_attrs(self, f):
        p = self.dataset_path
        if "data" not in f or not isinstance(f["data"], h5py.Group):
            raise DatasetError(f"{p}: /data: missing; not a pp_dataset index (docs/DATASETS.md)")
        g = f["data"]
        fmt = _attr(g, "pp_format", p, required=False)
        if fmt != "pp_dataset":
            raise DatasetError(f"{p}: /data attribute 'pp_format': expected 'pp_dataset', got "
                               f"{fmt!r}" + (" (a features file? pass it as --features)" if fmt == "pp_features" else ""))
        ver = _attr(g, "pp_format_version", p, "int")
        if ver != 1:
            raise DatasetError(f"{p}: /data attribute 'pp_format_version': expected 1, got {ver}")
        self.dataset_id = _attr(g, "pp_dataset_id", p)
        self.dataset_cameras = _attr(g, "cameras", p, "json_list")
        self.env_args = _attr(g, "env_args", p, required=False, default="")

    def _read_features_attrs(self, f, expected_fp, fp_source):
        p = self.features_path
        root = f["/"]
        fmt = _attr(root, "pp_format", p, required=False)
        if fmt != "pp_features":
            hint = " (the dataset index? pass it as --dataset)" if "data" in f and \
                _text(f["data"].attrs.get("pp_format", "")) == "pp_dataset" else ""
            raise DatasetError(f"{p}: / attribute 'pp_format': expected 'pp_features', got {fmt!r}{hint}")
        ver = _attr(root, "pp_format_version", p, "int")
        if ver != 1:
            raise DatasetError(f"{p}: / attribute 'pp_format_version': expected 1, got {ver}")
        self.encoder_id = _attr(root, "encoder_id", p)
        if not self.encoder_id:
            raise DatasetError(f"{p}: / attribute 'encoder_id': expected a non-empty string, got ''")
        fp = _attr(root, "encoder_fingerprint", p)
        if not FINGERPRINT_RE.match(fp):
            raise DatasetError(f"{p}: / attribute 'encoder_fingerprint': expected '0x' + 16 hex digits, got {fp!r}")
        self.encoder_fingerprint = "0x" + fp[2:].lower()
        if expected_fp is not None:
            exp = _norm_fingerprint(expected_fp, fp_source)
            if exp != self.encoder_fingerprint:
                raise DatasetError(f"{p}: / attribute 'encoder_fingerprint': expected {exp} ({fp_source}), got "
                                   f"{self.encoder_fingerprint} (features of another encoder or encoder version: "
                                   f"encoder_id {self.encoder_id!r})")
        did = _attr(root, "dataset_id", p)
        if did != self.dataset_id:
            raise DatasetError(f"{p}: / attribute 'dataset_id': expected {self.dataset_id!r} (pp_dataset_id of "
                               f"{self.dataset_path}), got {did!r}: the features were computed from another dataset")
        self.grid_h = _attr(root, "grid_h", p, "int")
        self.grid_w = _attr(root, "grid_w", p, "int")
        self.token_dim = _attr(root, "token_dim", p, "int")
        for k in ("grid_h", "grid_w", "token_dim"):
            if getattr(self, k) < 1:
                raise DatasetError(f"{p}: / attribute '{k}': expected a positive integer, got {getattr(self, k)}")
        self.has_cls = bool(_attr(root, "has_cls", p, "int"))
        self.cameras = _attr(root, "cameras", p, "json_list")
        unknown = [c for c in self.cameras if c not in self.dataset_cameras]
        if unknown:
            raise DatasetError(f"{p}: / attribute 'cameras': {unknown} not among the dataset's cameras "
                               f"{self.dataset_cameras} ({self.dataset_path} /data attribute 'cameras')")
        if self.tokens == "cls" and not self.has_cls:
            raise DatasetError(f"{p}: / attribute 'has_cls': expected 1 for --tokens cls, got 0 (this encoder has no "
                               f"CLS token; use --tokens pooled)")
        self.per_view = self.grid_h * self.grid_w if self.tokens == "patches" else 1
        self.tokens_per_frame = len(self.cameras) * self.per_view
        self.model_type = _attr(root, "model_type", p, required=False, default="")

    def _demo_names(self, f):
        g = f["data"]
        names = [k for k in g.keys() if _demo_index(k) is not None]
        if not names:
            raise DatasetError(f"{self.dataset_path}: /data: no demo_N entries (an empty dataset?)")
        return sorted(names, key=_demo_index)

    def _estimate_bytes(self, ft, names):
        if self.tokens != "patches":
            return 0
        total = 0
        for name in names:
            g = ft.get(f"data/{name}")
            if g is not None and "num_samples" in g.attrs:
                try:
                    total += int(np.asarray(g.attrs["num_samples"]).reshape(()))
                except (TypeError, ValueError):
                    pass
        return total * self.tokens_per_frame * self.token_dim * 2

    # -- demos ---------------------------------------------------------------
    def _resolve(self, f, name):
        g = f["data"]
        link = g.get(name, getlink=True)
        try:
            d = g[name]
        except KeyError as e:
            if isinstance(link, h5py.ExternalLink):
                raise DemoError(f"{self.dataset_path}: /data/{name}: external link to {link.filename}:{link.path} "
                                f"cannot be resolved (file missing or unreadable: {e})") from None
            raise DemoError(f"{self.dataset_path}: /data/{name}: cannot open: {e}") from None
        if not isinstance(d, h5py.Group):
            raise DemoError(f"{self.dataset_path}: /data/{name}: expected a group, got a dataset")
        return d, d.file.filename

    def _load_demo(self, ds, ft, name, check_finite):
        g, fname = self._resolve(ds, name)
        try:
            n = _attr(g, "num_samples", fname, "int")
        except DatasetError as e:
            raise DemoError(str(e)) from None
        if n < 1:
            raise DemoError(f"{fname}: {g.name} attribute 'num_samples': expected >= 1, got {n}")
        # every obs/* dataset and the actions must have num_samples rows
        if "obs" not in g or not isinstance(g["obs"], h5py.Group):
            raise DemoError(f"{fname}: {g.name}/obs: missing; expected the observation group")
        for k, v in g["obs"].items():
            if isinstance(v, h5py.Dataset) and v.shape[:1] != (n,):
                raise DemoError(f"{fname}: {v.name}: expected {n} rows (num_samples), got "
                                f"{v.shape[0] if v.shape else 'a scalar'} (a truncated episode?)")
        a = _dataset(g, "actions", fname, None, "the executed actions, float32 [N, A]", DemoError)
        if a.ndim != 2 or a.shape[0] != n:
            raise DemoError(f"{fname}: {a.name}: expected shape [{n} (num_samples), A], got {list(a.shape)}"
                            + (" (a truncated episode?)" if a.ndim == 2 else ""))
        actions = np.asarray(a[()], dtype=np.float64)
        _check_finite(actions, fname, a.name, "actions")
        actions = actions.astype(np.float32)
        proprio = np.zeros((n, 8), dtype=np.float32)
        col = 0
        for key, width in PROPRIO_KEYS:
            if col >= self.proprio_dim:
                break
            d = _dataset(g, key, fname, [n, width], "proprioception, float64", DemoError)
            x = np.asarray(d[()], dtype=np.float64)
            _check_finite(x, fname, d.name, "proprioception")
            proprio[:, col:col + width] = x
            col += width
        attrs = {}
        for k in ("action_space", "task", "success", "action_dt_s", "episode_id"):
            if k in g.attrs:
                v = g.attrs[k]
                attrs[k] = _text(v) if k in ("action_space", "task", "episode_id") else np.asarray(v).item()
        # features
        fp = self.features_path
        if f"data/{name}" not in ft:
            raise DemoError(f"{fp}: /data/{name}: missing: no features for {name} of {self.dataset_path} "
                            f"(recompute them with pp_encode --dataset)")
        fg = ft[f"data/{name}"]
        fn = _attr(fg, "num_samples", fp, "int", required=False, default=None)
        if fn is not None and fn != n:
            raise DemoError(f"{fp}: /data/{name} attribute 'num_samples': expected {n} (num_samples of {fname} "
                            f"{g.name}), got {fn}")
        key = {"patches": "patch_tokens", "cls": "cls", "pooled": "pooled"}[self.tokens]
        shape = [n, self.grid_h * self.grid_w, self.token_dim] if self.tokens == "patches" else [n, self.token_dim]
        tokens = []
        for cam in self.cameras:
            if cam not in fg or not isinstance(fg[cam], h5py.Group):
                raise DemoError(f"{fp}: /data/{name}/{cam}: missing; expected the features of camera {cam!r}")
            d = fg[cam].get(key)
            if d is None:
                raise DemoError(f"{fp}: /data/{name}/{cam}/{key}: missing; expected a float16 dataset "
                                f"[{', '.join(map(str, shape))}]")
            if len(d.shape) != len(shape) or tuple(d.shape) != tuple(shape):
                trunc = " (a truncated episode?)" if len(d.shape) == len(shape) and d.shape[0] != n \
                    and tuple(d.shape[1:]) == tuple(shape[1:]) else ""
                what = "num_samples, grid_h*grid_w, token_dim" if self.tokens == "patches" else "num_samples, token_dim"
                raise DemoError(f"{fp}: {d.name}: expected shape {shape} ({what}), got {list(d.shape)}{trunc}")
            if not np.issubdtype(d.dtype, np.floating):
                raise DemoError(f"{fp}: {d.name}: expected float16 values, got {d.dtype}")
            tokens.append(d)
        if not self.lazy:
            parts = []
            for d in tokens:
                x = np.asarray(d[()], dtype=np.float16)
                if x.ndim == 2:
                    x = x[:, None, :]
                if check_finite:
                    bad = first_non_finite(x)
                    if bad is not None:
                        r, c, v = bad
                        raise DemoError(f"{fp}: {d.name}: row {r} (element {c}) is not finite ({v}) in float16")
                parts.append(x)
            tokens = np.ascontiguousarray(np.concatenate(parts, axis=1))
        return Demo(name, n, actions, proprio, tokens, attrs)

    def close(self):
        for f in self._files:
            try:
                f.close()
            except Exception:  # noqa: BLE001
                pass
        self._files = []

    # -- summary -------------------------------------------------------------
    def finish_checks(self):
        """Checks across demos: one action width, one action space, one dt."""
        dims = {d.actions.shape[1] for d in self.demos}
        if len(dims) != 1:
            per = ", ".join(f"{d.name}: {d.actions.shape[1]}" for d in self.demos[:8])
            raise DatasetError(f"{self.dataset_path}: actions of different widths across demos ({per})")
        self.action_dim = dims.pop()
        spaces = {d.attrs.get("action_space", "") for d in self.demos}
        if len(spaces) != 1:
            raise DatasetError(f"{self.dataset_path}: demos disagree on attribute 'action_space': {sorted(spaces)}")
        self.action_space = spaces.pop() or "ee_delta_pose"
        dts = sorted({round(float(d.attrs["action_dt_s"]), 9) for d in self.demos if "action_dt_s" in d.attrs})
        if dts and (dts[-1] - dts[0]) > 1e-6 * max(1.0, dts[-1]):
            raise DatasetError(f"{self.dataset_path}: demos disagree on attribute 'action_dt_s': {dts[:6]}")
        self.action_dt = dts[0] if dts else 0.1
        return self

    def demo(self, name):
        for d in self.demos:
            if d.name == name:
                return d
        raise KeyError(name)


def _norm_fingerprint(v, source):
    s = str(v).strip()
    try:
        x = int(s, 0)
    except ValueError:
        raise DatasetError(f"{source}: expected a 0x-hex (or decimal) 64-bit fingerprint, got {s!r}") from None
    if not 0 <= x < 2 ** 64:
        raise DatasetError(f"{source}: expected a 64-bit fingerprint, got {s!r}")
    return f"0x{x:016x}"


def load(dataset_path, features_path, **kw):
    """TrainingData(...) with the cross-demo checks done."""
    return TrainingData(dataset_path, features_path, **kw).finish_checks()


# -- windows ------------------------------------------------------------------

def clamp_rows(i0, count, n):
    """Row indices i0 .. i0+count-1 clamped into [0, n-1]."""
    return np.clip(np.arange(i0, i0 + count), 0, n - 1)


class Windows:
    """All training windows (demo index, sample i) of some demos, and batch
    assembly. frames T; vq_chunk W (VQ-BeT targets for every frame of the
    window: action rows i-T+1 .. i+W-1); horizon H (Diffusion: rows i-T+1 ..
    i-T+H). goal: 'image' (the features of the demo's last frame) or None."""

    def __init__(self, data, demo_ids, frames, vq_chunk=0, horizon=0, goal="none"):
        self.data, self.T, self.W, self.H, self.goal = data, frames, vq_chunk, horizon, goal
        self.demo_ids = list(demo_ids)
        items = [(k, i) for k in self.demo_ids for i in range(data.demos[k].n)]
        self.items = np.asarray(items, dtype=np.int64).reshape(-1, 2)
        self._goal_cache = {}

    def __len__(self):
        return len(self.items)

    def goal_tokens(self, k):
        if k not in self._goal_cache:
            d = self.data.demos[k]
            self._goal_cache[k] = d.frames([d.n - 1])[0]
        return self._goal_cache[k]

    def batch(self, rows):
        """rows: indices into self.items. Returns numpy arrays:
        features [B,T,P,D] float32, proprio [B,T,8] (raw), valid [B,T] (frame
        index >= 0), vq_actions [B,T+W-1,A] (raw), dp_actions [B,H,A] (raw),
        goal [B,P,D] or None, and the (demo, i) items."""
        T = self.T
        feats, prop, valid, vq, dp, goal = [], [], [], [], [], []
        for r in np.asarray(rows, dtype=np.int64).reshape(-1):
            k, i = self.items[r]
            d = self.data.demos[k]
            fidx = np.arange(i - T + 1, i + 1)
            valid.append(fidx >= 0)
            fidx = np.clip(fidx, 0, d.n - 1)
            feats.append(d.frames(fidx))
            prop.append(d.proprio[fidx])
            if self.W:
                vq.append(d.actions[clamp_rows(i - T + 1, T + self.W - 1, d.n)])
            if self.H:
                dp.append(d.actions[clamp_rows(i - T + 1, self.H, d.n)])
            if self.goal == "image":
                goal.append(self.goal_tokens(k))
        out = {
            "features": np.stack(feats),
            "proprio": np.stack(prop),
            "valid": np.stack(valid),
            "items": self.items[np.asarray(rows, dtype=np.int64).reshape(-1)],
        }
        if self.W:
            out["vq_actions"] = np.stack(vq)
        if self.H:
            out["dp_actions"] = np.stack(dp)
        if self.goal == "image":
            out["goal"] = np.stack(goal)
        return out
