"""Datasets in unioma's format (`docs/dataset.md`: `manifest.json` and one safetensors file per
split), for PyTorch training loops.

Opening a folder checks it as the Rust reader does (shapes, dtypes, the NaN policy, label
ranges, checksums, no group in two splits); a damaged or inconsistent folder raises
`ValueError` naming the file and what is wrong.

>>> ds = Dataset("data/gap")                      # made by `unioma data generate gap --out data/gap`
>>> feats = ds.input_features(seed=0)            # the trainer's input-kernel features, fitted on train
>>> train = ds.split("train", features=feats)    # a map-style dataset for torch's DataLoader
>>> loader = torch.utils.data.DataLoader(train, batch_size=128, shuffle=True, drop_last=True)
>>> for batch in loader:
...     xs = [batch["inputs"][m] for m in ds.modality_names]       # standardised encoder inputs
...     fs = [batch["features"][m] for m in ds.modality_names]     # what UniOMA's kernels take
>>> term = UniOMA(ds.modality_names, input_kernels=feats.kinds)
"""

from __future__ import annotations

import json
import os
from typing import Any, Dict, List, Optional

import numpy as np

from . import _unioma
from ._arrays import count
from .kernels import Tck

__all__ = ["Dataset", "InputFeatures", "Split"]


class InputFeatures:
    """Per-sample input-kernel features of every modality and split, with the maps fitted on
    the train split as the trainer fits them: RBF on standardised features (images average-
    pooled by `image_pool` first), series by TCK posterior features (`series_kernel="tck"`) or
    as standardised flattened series (`"rbf"`).

    `kinds` is the input kernel of each modality (`"rbf"` or `"tck"`), in the dataset's order:
    pass it to `UniOMA(..., input_kernels=kinds)`; `of(split)` the features by modality name.
    """

    def __init__(self, kinds: List[str], splits: Dict[str, Dict[str, np.ndarray]], tck: Dict[str, Tck]):
        self.kinds = kinds
        self._splits = splits
        #: The fitted TCK of each series modality (`to_json()` saves one).
        self.tck = tck

    def of(self, split: str) -> Dict[str, np.ndarray]:
        if split not in self._splits:
            raise ValueError(f"no split '{split}' (known: {', '.join(self._splits)})")
        return self._splits[split]


class Split:
    """One split as a map-style dataset: item `i` is a dict with `"inputs"` (each modality's
    standardised, flattened encoder input, float32), `"features"` (its input-kernel features,
    float64, when the split was made with `features`), `"targets"` and `"index"`. torch's
    `DataLoader` (and `DistributedSampler`) take it as it is."""

    def __init__(self, name: str, inputs: Dict[str, np.ndarray], targets: Dict[str, np.ndarray],
                 features: Optional[Dict[str, np.ndarray]]):
        self.name = name
        self.inputs = inputs
        self.targets = targets
        self.features = features
        self._n = len(next(iter(inputs.values())))

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i: int) -> Dict[str, Any]:
        if not -self._n <= i < self._n:
            raise IndexError(f"index {i} out of range for split '{self.name}' of {self._n} samples")
        item: Dict[str, Any] = {
            "inputs": {m: x[i] for m, x in self.inputs.items()},
            "targets": {t: y[i] for t, y in self.targets.items()},
            "index": int(i) % self._n,
        }
        if self.features is not None:
            item["features"] = {m: f[i] for m, f in self.features.items()}
        return item


class Dataset:
    """A dataset folder, opened and checked. `manifest` is the parsed `manifest.json`;
    `modality_names`, `splits` (name -> size) and `fingerprint` (the CRC-32 a run records)
    describe it; `arrays(split)` reads a split's raw tensors."""

    def __init__(self, path: Any):
        self.path = os.fspath(path)
        self._handle = _unioma.DatasetHandle.open(self.path)
        self.manifest: Dict[str, Any] = json.loads(self._handle.manifest_json())
        self.modalities: List[Dict[str, Any]] = self.manifest["modalities"]
        self.modality_names: List[str] = [m["name"] for m in self.modalities]
        self.splits: Dict[str, int] = dict(self.manifest["splits"])
        self.fingerprint: str = self._handle.fingerprint()
        self._cache: Dict[str, Any] = {}
        self._scalers: Optional[Dict[str, Any]] = None

    def __repr__(self) -> str:
        return f"Dataset({self.path!r}, modalities={self.modality_names}, splits={self.splits})"

    def arrays(self, split: str):
        """`(modalities, targets)` of `split`: dicts of the raw arrays by name (modalities
        float32 `(N, shape...)`, regression targets float32, labels int64)."""
        if split not in self._cache:
            self._cache[split] = self._handle.load(split)
        return self._cache[split]

    def _spec(self, name: str) -> Dict[str, Any]:
        for m in self.modalities:
            if m["name"] == name:
                return m
        raise ValueError(f"unknown modality '{name}' (known: {', '.join(self.modality_names)})")

    def _scaled(self, split: str) -> Dict[str, np.ndarray]:
        """Encoder inputs standardised with train statistics as the trainer's `InputScaler`:
        per channel for images, per variable for series, per feature for vectors."""
        if self._scalers is None:
            train, _ = self.arrays("train")
            self._scalers = {}
            for m in self.modalities:
                x = train[m["name"]].astype(np.float64)
                axes = _stat_axes(m, x.ndim)
                mean = x.mean(axis=axes, keepdims=True)
                var = np.maximum((x * x).mean(axis=axes, keepdims=True) - mean * mean, 0.0)
                inv = np.where(var > 1e-12, 1.0 / np.sqrt(np.where(var > 1e-12, var, 1.0)), 1.0)
                self._scalers[m["name"]] = (mean.astype(np.float32), inv.astype(np.float32))
        mods, _ = self.arrays(split)
        out = {}
        for name, x in mods.items():
            mean, inv = self._scalers[name]
            out[name] = ((x - mean) * inv).reshape(len(x), -1).astype(np.float32)
        return out

    def input_features(
        self,
        series_kernel: str = "tck",
        image_pool: int = 2,
        tck_randomisations: int = 10,
        tck_components: Optional[int] = None,
        seed: int = 0,
    ) -> InputFeatures:
        """The trainer's stage-1 features of every split (`structure.series_kernel`,
        `structure.image_pool`, `structure.tck_randomisations`, `structure.tck_components`
        and the run's `seed`; `tck_components=None` is the reference default)."""
        if series_kernel not in ("tck", "rbf"):
            raise ValueError(f"unknown series_kernel '{series_kernel}' (expected 'tck' or 'rbf')")
        image_pool = count(image_pool, "image_pool")
        names = list(self.splits)
        raw = {s: self.arrays(s)[0] for s in names}
        kinds, tcks = [], {}
        feats: Dict[str, Dict[str, np.ndarray]] = {s: {} for s in names}
        for m in self.modalities:
            name, kind = m["name"], m["kind"]
            if kind == "series" and series_kernel == "tck":
                tck = Tck(components=tck_components, randomisations=tck_randomisations, seed=seed)
                tck.fit(raw["train"][name].astype(np.float64))
                tcks[name] = tck
                for s in names:
                    feats[s][name] = tck.features(raw[s][name].astype(np.float64))
                kinds.append("tck")
                continue
            flat = {s: _raw_features(m, raw[s][name], image_pool) for s in names}
            order = [s for s in names if s != "train"]
            scaled = _unioma.standardize(flat["train"], [flat["train"]] + [flat[s] for s in order])
            feats["train"][name] = scaled[0]
            for s, f in zip(order, scaled[1:]):
                feats[s][name] = f
            kinds.append("rbf")
        return InputFeatures(kinds, feats, tcks)

    def split(self, name: str, features: Optional[InputFeatures] = None) -> Split:
        """Split `name` as a map-style dataset (`Split`), with `features`' rows when given."""
        if name not in self.splits:
            raise ValueError(f"no split '{name}' in {self.path} (known: {', '.join(self.splits)})")
        _, targets = self.arrays(name)
        return Split(name, self._scaled(name), targets, None if features is None else features.of(name))


def _stat_axes(spec: Dict[str, Any], ndim: int):
    if spec["kind"] == "image" and ndim == 4:
        return (0, 2, 3)
    if spec["kind"] == "series" and ndim == 3:
        return (0, 1)
    return (0,)


def _raw_features(spec: Dict[str, Any], x: np.ndarray, pool: int) -> np.ndarray:
    x = x.astype(np.float64)
    if spec["kind"] == "image":
        shape = spec["shape"]
        x4 = x.reshape(len(x), *(shape if len(shape) == 3 else [1] + list(shape)))
        return _unioma.pooled_pixels(np.ascontiguousarray(x4), int(pool))
    return x.reshape(len(x), -1)
