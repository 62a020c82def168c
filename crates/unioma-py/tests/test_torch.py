"""unioma.torch: K_z as the trainer builds it, gradients against finite differences and
against POT's gromov_wasserstein2 gradient with the plan fixed."""

import pathlib
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
import ot  # noqa: E402

from unioma import gromov, kernels  # noqa: E402
from unioma.torch import (  # noqa: E402
    GWStructureLoss,
    consensus,
    embedding_kernel,
    fixed_coupling_gw,
    solve_coupling,
)
from conftest import Case  # noqa: E402

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def setup(n=16, d=5, seed=0, dtype=torch.float64, device="cpu"):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 4))
    cstar, _ = kernels.rbf(x)
    z = torch.tensor(x @ rng.normal(size=(4, d)) + 0.3 * rng.normal(size=(n, d)), dtype=dtype, device=device)
    return torch.tensor(cstar, dtype=dtype, device=device), z


def numpy_kernel(z, kernel, gamma_max):
    zn = z / np.linalg.norm(z, axis=1, keepdims=True)
    g = zn @ zn.T
    if kernel == "cosine":
        return (1 + g) / 2, None
    d2 = np.maximum(2 - 2 * g, 0)
    off = np.sort(d2[~np.eye(len(z), dtype=bool)])
    gamma = min(1 / off[len(off) // 2], gamma_max)
    return np.exp(-gamma * d2), gamma


@pytest.mark.parametrize("kernel,gamma_max", [("rbf", 16.0), ("rbf", 1e12), ("rbf", 0.5), ("cosine", 16.0)])
def test_embedding_kernel_is_the_trainers(kernel, gamma_max):
    _, z = setup()
    K = embedding_kernel(z, kernel, gamma_max)
    want, _ = numpy_kernel(z.numpy(), kernel, gamma_max)
    np.testing.assert_allclose(K.numpy(), want, rtol=0, atol=1e-12)


def test_value_is_the_solver_value():
    c, z = setup()
    loss = GWStructureLoss()
    d = loss(c, z)
    K = embedding_kernel(z).numpy()
    v = gromov.gromov_wasserstein2(c.numpy(), 0.5 * (K + K.T), symmetric=True)
    assert abs(float(d) - v) <= 1e-12
    T = loss.last_plan.numpy()
    np.testing.assert_allclose(T.sum(1), 1 / 16, atol=1e-12)
    np.testing.assert_allclose(T.sum(0), 1 / 16, atol=1e-12)


@pytest.mark.parametrize("kernel", ["rbf", "cosine"])
def test_gradient_matches_finite_differences_with_plan_fixed(kernel):
    # gamma_max = 0.5 is below the median heuristic's gamma here, so gamma is the constant cap
    # and the fixed-plan term is a smooth function of z.
    c, z = setup(seed=1)
    z.requires_grad_(True)
    loss = GWStructureLoss(kernel=kernel, gamma_max=0.5)
    loss(c, z).backward()
    T = loss.last_plan

    def f(zz):
        return float(fixed_coupling_gw(c, embedding_kernel(zz, kernel, 0.5), T))

    h = 1e-6
    g = z.grad.numpy()
    zd = z.detach()
    for i, j in [(0, 0), (3, 2), (7, 4), (15, 1)]:
        e = torch.zeros_like(zd)
        e[i, j] = h
        fd = (f(zd + e) - f(zd - e)) / (2 * h)
        assert abs(fd - g[i, j]) <= 1e-7 * max(1.0, abs(fd)), (i, j, fd, g[i, j])


def test_gradient_matches_pot_gromov_wasserstein2_with_plan_fixed():
    c, z = setup(seed=3)
    # unioma
    z1 = z.clone().requires_grad_(True)
    loss = GWStructureLoss(gamma_max=16.0)
    loss(c, z1).backward()
    T = loss.last_plan
    # POT with the torch backend from the same plan: G0 = T is a stationary point, POT keeps it
    # and sets the gradient of its value through K_z by the same envelope formula.
    z2 = z.clone().requires_grad_(True)
    K2 = embedding_kernel(z2, "rbf", 16.0)
    K2 = 0.5 * (K2 + K2.T)
    gw, log = ot.gromov.gromov_wasserstein2(c, K2, G0=T, symmetric=True, log=True)
    np.testing.assert_allclose(log["T"].detach().numpy(), T.numpy(), atol=1e-12)
    gw.backward()
    assert abs(gw.item() - loss(c, z).item()) <= 1e-12
    np.testing.assert_allclose(z1.grad.numpy(), z2.grad.numpy(), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", ["euclid_32", "unequal_30x45_nonuniform", "asymmetric_perm_20"])
def test_fixed_coupling_gradients_equal_pots_fixture(name):
    k = Case(name)
    C1 = torch.tensor(k["C1"], requires_grad=True)
    C2 = torch.tensor(k["C2"], requires_grad=True)
    fixed_coupling_gw(C1, C2, torch.tensor(k["plan_pot"])).backward()
    np.testing.assert_allclose(C1.grad.numpy(), k["grad_C1_at_pot_plan"], atol=1e-12)
    np.testing.assert_allclose(C2.grad.numpy(), k["grad_C2_at_pot_plan"], atol=1e-12)


@pytest.mark.parametrize("device", DEVICES)
def test_float32_any_device_and_cstar_gradient(device):
    c, z = setup(dtype=torch.float32, device=device, seed=4)
    z.requires_grad_(True)
    c.requires_grad_(True)
    d = GWStructureLoss()(c, z)
    assert d.dtype == torch.float32 and d.device.type == device and d.dim() == 0
    d.backward()
    assert torch.isfinite(z.grad).all() and torch.isfinite(c.grad).all()
    # Numpy C* is accepted too.
    d2 = GWStructureLoss()(c.detach().cpu().numpy(), z)
    assert abs(d2.item() - d.item()) < 1e-6


def test_consensus_matches_numpy_and_accepts_tensors():
    rng = np.random.default_rng(5)
    ks = [kernels.rbf(rng.normal(size=(14, 3)))[0] for _ in range(3)]
    w = torch.tensor([0.2, 0.3, 0.5])
    c = consensus([torch.from_numpy(k) for k in ks], w)
    assert isinstance(c, torch.Tensor) and c.dtype == torch.float64
    np.testing.assert_allclose(c.numpy(), kernels.consensus(ks, [0.2, 0.3, 0.5]), atol=1e-12)
    # C* is no worse a barycenter than the weighted mean of the inputs.
    obj = lambda C: sum(wi * gromov.gromov_wasserstein2(C, k) for wi, k in zip([0.2, 0.3, 0.5], ks))
    assert obj(c.numpy()) <= obj(sum(wi * k for wi, k in zip([0.2, 0.3, 0.5], ks))) + 1e-12


def test_errors():
    c, z = setup()
    with pytest.raises(ValueError, match="kernel"):
        GWStructureLoss(kernel="laplace")
    with pytest.raises(ValueError, match="square"):
        GWStructureLoss()(c[:, :5], z)
    with pytest.raises(ValueError, match=r"\(N, d\)"):
        GWStructureLoss()(c, z[0])
    with pytest.raises(ValueError, match="square"):
        solve_coupling(np.ones((3, 4)), np.eye(3))


def test_example_training_loop_runs_and_learns():
    example = pathlib.Path(__file__).resolve().parents[1] / "examples" / "train_clip_gw.py"
    sys.path.insert(0, str(example.parent))
    try:
        import train_clip_gw
    finally:
        sys.path.pop(0)
    hist = train_clip_gw.main(["--steps", "30", "--batch", "32", "--device", "cpu"])
    clip = [h[0] for h in hist]
    gw = [h[1] for h in hist]
    assert all(np.isfinite(gw)) and all(g >= -1e-12 for g in gw)
    assert np.mean(clip[-5:]) < np.mean(clip[:5])
