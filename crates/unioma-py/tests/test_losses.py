"""unioma.torch.losses: the reference values of docs/objectives.md (the Rust objectives' tests
check the same table), gradients against finite differences, refusals."""

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from unioma.torch import losses  # noqa: E402

A = [[1, 0.2, -0.3], [0.1, 0.9, 0.4], [-0.5, 0.3, 0.8]]
B = [[0.9, 0.1, -0.2], [0.3, 1, 0.2], [-0.4, 0.1, 1]]
C = [[1.1, -0.1, 0], [0, 0.8, 0.5], [-0.3, 0.4, 0.9]]
S = 1 / 0.07


def abc():
    zs = [torch.tensor(x, dtype=torch.float64) for x in (A, B, C)]
    return [z / z.norm(dim=1, keepdim=True) for z in zs]


def close(got, want, rtol=1e-5):
    assert abs(float(got) - want) <= rtol * abs(want), (float(got), want)


def test_pairwise_reference_values():
    a, b, c = abc()
    close(losses.clip(a, b, S), 2.51151e-4)
    close(losses.clip(b, c, S), 2.60774e-3)
    close(losses.clip(a, c, S), 9.56142e-3)
    close(losses.pairwise([a, b, c], S), 0.0124203)
    close(losses.pairwise([a, b, c], S, reduction="mean"), 0.00414010)


def test_symile_reference_values():
    zs = abc()
    close(losses.mip(zs)[0], 0.907379)
    ident = [[list(range(3))] * 3] * 3
    close(losses.symile(zs, S, permutations=ident), 0.00881511)
    close(losses.symile(zs, S, negatives="n_squared"), 0.0338942)
    # Per anchor: all 9 tuples of the two others (the first slowest), the positive at i * 4.
    for a, want in enumerate([0.0333870, 0.0373166, 0.0309791]):
        b, c = [zs[i] for i in range(3) if i != a]
        combos = (b.reshape(3, 1, 3) * c.reshape(1, 3, 3)).reshape(9, 3)
        ce = torch.nn.functional.cross_entropy(S * zs[a] @ combos.T, torch.arange(3) * 4)
        close(ce, want)


def test_gram_triangle_and_comm_reference_values():
    zs = abc()
    close(losses.gram(zs, S, label_smoothing=0.1, eps=1e-12), 0.698956)
    close(losses.gram(zs, S, label_smoothing=0.0, eps=1e-12), 0.565930)
    close(losses.triangle(zs, S, label_smoothing=0.1), 0.674751)
    a, b, c = zs
    close(losses.nt_xent(a, b, 0.1), 0.00913845)
    cmc = (losses.nt_xent(a, b, 0.1) + losses.nt_xent(a, c, 0.1) + losses.nt_xent(b, c, 0.1)) / 3
    close(cmc, 0.0622474)
    close(losses.comm([a, b, c], [b, c, a], 0.1), 0.0726524)


def test_pairwise_ot_is_pairwise_plus_a_small_transport_term_for_aligned_pairs():
    zs = abc()
    base = float(losses.pairwise(zs, S))
    same = float(losses.pairwise_ot([zs[0], zs[0]], S)) - float(losses.pairwise([zs[0], zs[0]], S))
    total = float(losses.pairwise_ot(zs, S))
    # Near 0 for identical embeddings (the entropic plan is nearly the identity's), more for
    # three different ones.
    assert 0 <= same < 1e-4 < total - base < 0.5


@pytest.mark.parametrize(
    "fn",
    [
        lambda zs: losses.pairwise(zs, S / 10),
        lambda zs: losses.symile(zs, S / 10, permutations=[[[2, 0, 1, 3]] * 3] * 3),
        lambda zs: losses.symile(zs, S / 10, negatives="n_squared"),
        lambda zs: losses.gram(zs, S / 10),
        lambda zs: losses.triangle(zs, S / 10),
        lambda zs: losses.comm(zs, [zs[1], zs[2], zs[0]], 0.5),
    ],
    ids=["pairwise", "symile_n", "symile_n_squared", "gram", "triangle", "comm"],
)
def test_gradients_match_finite_differences(fn):
    g = torch.Generator().manual_seed(0)
    zs = [torch.randn(4, 3, generator=g, dtype=torch.float64, requires_grad=True) for _ in range(3)]
    fn(zs).backward()
    h = 1e-6
    for z in zs:
        for idx in [(0, 0), (2, 1), (3, 2)]:
            with torch.no_grad():
                z[idx] += h
                up = float(fn(zs))
                z[idx] -= 2 * h
                down = float(fn(zs))
                z[idx] += h
            fd = (up - down) / (2 * h)
            assert abs(float(z.grad[idx]) - fd) <= 1e-5 * max(1.0, abs(fd)), (float(z.grad[idx]), fd)


def test_the_entropic_plan_is_feasible_and_favours_matching_rows():
    from unioma import _unioma

    a, b, _ = abc()
    cost = (1 - a @ b.T).numpy()
    plan, iters, _ = _unioma.entropic_plan(cost, 0.05)
    np.testing.assert_allclose(plan.sum(1), 1 / 3, atol=1e-12)
    np.testing.assert_allclose(plan.sum(0), 1 / 3, atol=1e-5)
    assert (plan.argmax(1) == np.arange(3)).all() and iters > 0
    with pytest.raises(ValueError, match="finite"):
        _unioma.entropic_plan(np.full((2, 2), np.nan), 0.05)


def test_refusals():
    zs = abc()
    with pytest.raises(ValueError, match="exactly 3 modalities"):
        losses.triangle(zs[:2], S)
    with pytest.raises(ValueError, match="one shape"):
        losses.pairwise([zs[0], zs[1][:2]], S)
    with pytest.raises(ValueError, match="unknown negatives"):
        losses.symile(zs, S, negatives="all")
    with pytest.raises(ValueError, match="above 2\\^22"):
        losses.symile([torch.zeros(300, 2)] * 3, S, negatives="n_squared")
    with pytest.raises(ValueError, match="epsilon"):
        losses.pairwise_ot(zs, S, epsilon=0)
    with pytest.raises(ValueError, match="at least 2"):
        losses.pairwise(zs[:1], S)
    assert math.isclose(float(losses.logit_scale(torch.tensor(10.0, dtype=torch.float64))), 100.0)


def test_bad_values_are_refused_by_name():
    zs = abc()
    nan = [zs[0].clone(), zs[1], zs[2]]
    nan[0][1, 2] = float("nan")
    for call in (
        lambda z: losses.pairwise(z, S),
        lambda z: losses.symile(z, S),
        lambda z: losses.gram(z, S),
        lambda z: losses.triangle(z, S),
        lambda z: losses.clip(z[0], z[1], S),
        lambda z: losses.nt_xent(z[0], z[1], 0.1),
        lambda z: losses.comm(z[:2], z[1:], 0.1),
    ):
        with pytest.raises(ValueError, match=r"embeddings\[0\] holds NaN"):
            call(nan)
    with pytest.raises(ValueError, match="empty"):
        losses.pairwise([torch.zeros(0, 3)] * 2, S)
    for scale in (float("nan"), float("inf"), 0.0, -1.0, 1e300):
        with pytest.raises(ValueError, match="scale must be positive"):
            losses.pairwise([z.float() for z in zs], scale)
    with pytest.raises(ValueError, match="tau must be positive"):
        losses.nt_xent(zs[0], zs[1], 0.0)
    with pytest.raises(ValueError, match="one shape"):
        losses.nt_xent(zs[0], zs[1][:2], 0.1)
    # A negative anchor would name the anchor among the others too.
    for anchor in (-1, 3, 1.0):
        with pytest.raises(ValueError, match="anchor must be a modality index"):
            losses.gram(zs, S, anchor=anchor)
        with pytest.raises(ValueError, match="anchor must be a modality index"):
            losses.triangle(zs, S, anchor=anchor)
    # A numpy integer is an index like any other.
    close(losses.gram(zs, S, anchor=np.int64(1)), float(losses.gram(zs, S, anchor=1)))
    with pytest.raises(ValueError, match="eps must be finite"):
        losses.gram_volumes(zs[0], zs[1:], eps=-1.0)
    with pytest.raises(ValueError, match="permutations"):
        losses.symile(zs, S, permutations=[[[0, 1, 2]] * 3] * 2)
    with pytest.raises(ValueError, match="log_scale is NaN"):
        losses.logit_scale(torch.tensor(float("nan")))


@pytest.mark.parametrize("name", ["clip", "pairwise", "symile", "gram", "triangle", "nt_xent", "pairwise_ot"])
def test_a_zero_embedding_row_has_a_finite_gradient(name):
    # A dead ReLU output: the norm's gradient at a zero row is 0, not the NaN of sqrt(0)'s.
    g = torch.Generator().manual_seed(0)
    zs = [torch.randn(6, 4, generator=g, dtype=torch.float64) for _ in range(3)]
    zs[0][2] = 0.0
    zs = [z.requires_grad_(True) for z in zs]
    value = {
        "clip": lambda: losses.clip(zs[0], zs[1], S),
        "pairwise": lambda: losses.pairwise(zs, S),
        "symile": lambda: losses.symile(zs, S, generator=torch.Generator().manual_seed(1)),
        "gram": lambda: losses.gram(zs, S),
        "triangle": lambda: losses.triangle(zs, S),
        "nt_xent": lambda: losses.nt_xent(zs[0], zs[1], 0.1),
        "pairwise_ot": lambda: losses.pairwise_ot(zs, S),
    }[name]()
    value.backward()
    assert torch.isfinite(value)
    assert bool(torch.isfinite(zs[0].grad).all()), zs[0].grad
