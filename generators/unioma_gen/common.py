"""Shared plumbing: seeded trajectory splits, the project's dataset format, progress."""
import json
import os
import tempfile

import numpy as np
from safetensors.numpy import save_file

FORMAT = "unioma-dataset/1"
VERSION = "1"


def split_trajectories(n_traj, seed, fractions=(0.7, 0.15)):
    """Trajectory ids of train / val / test, by a seeded shuffle (never by sample)."""
    order = np.random.default_rng(seed ^ 0x5B1).permutation(n_traj)
    n_train = max(1, int(round(fractions[0] * n_traj)))
    n_val = max(1, int(round(fractions[1] * n_traj))) if n_traj >= 3 else 0
    n_train = min(n_train, n_traj - n_val - 1) if n_traj >= 3 else n_train
    return {
        "train": set(order[:n_train].tolist()),
        "val": set(order[n_train:n_train + n_val].tolist()),
        "test": set(order[n_train + n_val:].tolist()),
    }


def _atomic_write(path, write):
    d = os.path.dirname(path) or "."
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_dataset(out, name, modalities, targets, samples, group, seed, parameters):
    """Writes `out/manifest.json` and one safetensors file per split.

    modalities: list of (name, kind, shape); targets: list of (name, kind, shape, classes);
    samples: dict name -> array with the sample axis first; group: the target whose ids split.
    """
    os.makedirs(out, exist_ok=True)
    ids = samples[group]
    splits = split_trajectories(int(ids.max()) + 1, seed)
    sizes = {}
    for split, members in splits.items():
        mask = np.isin(ids, sorted(members))
        tensors = {}
        for m, _, _ in modalities:
            tensors[m] = np.ascontiguousarray(samples[m][mask], dtype=np.float32)
        for t, kind, _, _ in targets:
            dtype = np.float32 if kind == "regression" else np.int64
            tensors[t] = np.ascontiguousarray(samples[t][mask], dtype=dtype)
        sizes[split] = int(mask.sum())
        _atomic_write(os.path.join(out, f"{split}.safetensors"), lambda p, t=tensors: save_file(t, p))
    manifest = {
        "format": FORMAT,
        "name": name,
        "modalities": [{"name": m, "kind": k, "shape": list(s), "missing": False} for m, k, s in modalities],
        "targets": [{"name": t, "kind": k, "shape": list(s), "classes": c} for t, k, s, c in targets],
        "splits": sizes,
        "provenance": {"generator": f"unioma-mujoco-{name}", "version": VERSION, "seed": seed,
                       "parameters": parameters},
    }
    _atomic_write(os.path.join(out, "manifest.json"),
                  lambda p: open(p, "w").write(json.dumps(manifest, indent=2)))
    return sizes


def window(history, length):
    """The last `length` rows of a list of equal-length arrays, front-padded with the first."""
    rows = history[-length:]
    if len(rows) < length:
        rows = [rows[0]] * (length - len(rows)) + rows
    return np.stack(rows)
