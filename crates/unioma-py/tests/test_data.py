"""unioma.data: a dataset folder written by `unioma data generate gap` (a small one is kept in
tests/fixtures/gap-small), checked on open as the Rust reader does, its input-kernel features and
standardised inputs, and the refusals of damaged folders."""

import json
import pathlib
import shutil

import numpy as np
import pytest

from unioma import kernels
from unioma.data import Dataset

GAP = pathlib.Path(__file__).resolve().parent / "fixtures" / "gap-small"


def test_a_generated_set_opens_with_its_manifest():
    ds = Dataset(GAP)
    assert ds.modality_names == [m["name"] for m in json.loads((GAP / "manifest.json").read_text())["modalities"]]
    assert "noise" in ds.modality_names
    assert set(ds.splits) >= {"train", "val", "test"}
    assert len(ds.fingerprint) == 8
    mods, targets = ds.arrays("train")
    n = ds.splits["train"]
    for m in ds.modalities:
        assert mods[m["name"]].shape == (n, *m["shape"])
        assert mods[m["name"]].dtype == np.float32
    assert targets["cluster"].dtype == np.int64 and targets["cluster"].shape == (n,)


def test_inputs_are_standardised_with_train_statistics():
    ds = Dataset(GAP)
    train, val = ds.split("train"), ds.split("val")
    x = train.inputs["clustered"].astype(np.float64)
    np.testing.assert_allclose(x.mean(0), 0, atol=1e-5)
    np.testing.assert_allclose(x.std(0), 1, atol=1e-4)
    raw_train = ds.arrays("train")[0]["clustered"].astype(np.float64)
    raw_val = ds.arrays("val")[0]["clustered"].astype(np.float64)
    want = (raw_val - raw_train.mean(0)) / raw_train.std(0)
    np.testing.assert_allclose(val.inputs["clustered"], want, rtol=1e-4, atol=1e-4)


def test_input_features_are_the_standardised_features_and_their_kernel_the_rbf():
    ds = Dataset(GAP)
    feats = ds.input_features(seed=0)
    assert feats.kinds == ["rbf"] * len(ds.modality_names)  # the gap set has vector modalities only
    f = feats.of("train")["clustered"]
    raw = ds.arrays("train")[0]["clustered"].astype(np.float64)
    # unioma_kernels::Standardizer: the sample deviation (N - 1); the encoders' inputs use N.
    want = (raw - raw.mean(0)) / raw.std(0, ddof=1)
    np.testing.assert_allclose(f, want, rtol=1e-10, atol=1e-10)
    # The trainer's input kernel of a batch: the RBF of these rows (median heuristic).
    k, gamma = kernels.rbf(f[:16])
    d2 = ((f[:16, None] - f[None, :16]) ** 2).sum(-1)
    np.testing.assert_allclose(k, np.exp(-gamma * d2), rtol=1e-12)


def test_items_and_batches_carry_inputs_features_targets():
    torch = pytest.importorskip("torch")
    ds = Dataset(GAP)
    feats = ds.input_features()
    split = ds.split("train", features=feats)
    item = split[3]
    assert item["index"] == 3
    assert set(item["inputs"]) == set(ds.modality_names) == set(item["features"])
    loader = torch.utils.data.DataLoader(split, batch_size=8, shuffle=False, drop_last=True)
    batch = next(iter(loader))
    assert batch["inputs"]["noise"].shape == (8, split.inputs["noise"].shape[1])
    assert batch["features"]["noise"].dtype == torch.float64
    assert batch["targets"]["cluster"].shape == (8,)
    with pytest.raises(IndexError):
        split[len(split)]


def copy(tmp_path):
    d = tmp_path / "gap"
    shutil.copytree(GAP, d)
    return d


def test_a_truncated_split_file_is_refused_by_name(tmp_path):
    d = copy(tmp_path)
    p = d / "val.safetensors"
    p.write_bytes(p.read_bytes()[:200])
    with pytest.raises(ValueError, match="val.safetensors"):
        Dataset(d)


def test_an_edited_manifest_is_refused(tmp_path):
    d = copy(tmp_path)
    m = json.loads((d / "manifest.json").read_text())
    m["name"] = "edited"
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ValueError, match="manifest"):
        Dataset(d)


def test_a_missing_folder_and_unknown_names_are_refused(tmp_path):
    with pytest.raises(ValueError, match="manifest.json"):
        Dataset(tmp_path / "nothing")
    ds = Dataset(GAP)
    with pytest.raises(ValueError, match="no split 'dev'"):
        ds.split("dev")
    with pytest.raises(ValueError, match="unknown series_kernel"):
        ds.input_features(series_kernel="dtw")
