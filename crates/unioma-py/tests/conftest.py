"""Shared helpers of the unioma Python tests: the POT reference cases shipped with the repo
(crates/unioma-ot/tests/fixtures/pot, computed with POT 0.9.7.post1) and random structures."""

import json
import pathlib

import numpy as np
import pytest

FIXTURES = pathlib.Path(__file__).resolve().parents[2] / "unioma-ot" / "tests" / "fixtures" / "pot"

EXACT_CASES = [
    "euclid_16",
    "euclid_32",
    "euclid_64",
    "euclid_128",
    "asymmetric_perm_20",
    "kl_loss_24",
    "reversed_gauss_20",
    "unequal_30x45_nonuniform",
]
ENTROPIC_CASES = ["entropic_20_eps0.1", "entropic_20_eps0.01"]


class Case:
    def __init__(self, name):
        self.name = name
        self.dir = FIXTURES / name
        self.expected = json.loads((self.dir / "expected.json").read_text())

    def __getitem__(self, stem):
        return np.load(self.dir / f"{stem}.npy")

    def has(self, stem):
        return (self.dir / f"{stem}.npy").exists()


@pytest.fixture
def case():
    return Case


def distances(rng, n, d=2):
    x = rng.normal(size=(n, d))
    c = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    return c / c.max()


def marginal(rng, n):
    p = rng.random(n) + 0.1
    return p / p.sum()


def gw_objective(C1, C2, T, loss="square_loss"):
    """POT's own evaluation of GW(T) (init_matrix + gwloss)."""
    import ot

    p, q = T.sum(1), T.sum(0)
    constC, hC1, hC2 = ot.gromov.init_matrix(C1, C2, p, q, loss)
    return float(ot.gromov.gwloss(constC, hC1, hC2, T))
