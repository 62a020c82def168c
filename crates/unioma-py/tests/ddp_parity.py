"""Two steps of linear encoders with UniOMA on a global batch of 128, in one process and in two
gloo processes (DDP, 64 rows each), saving what test_uniOMA compares: the losses, the encoders'
gradients and weights, lambda's logits and alpha.

    python ddp_parity.py OUT_DIR {pairing|solved}
    python ddp_parity.py OUT_DIR mismatch       # rank 1 holds one row fewer: both ranks refuse
"""

import os
import sys

import torch
import torch.distributed as dist
import torch.multiprocessing as mp
import torch.nn.functional as F

from unioma.torch import UniOMA, all_gather

GLOBAL = 128
DIMS = (5, 3, 6)


class Encoders(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.m = torch.nn.ModuleList(torch.nn.Linear(d, 4, dtype=torch.float64) for d in DIMS)

    def forward(self, xs):
        return [enc(x) for enc, x in zip(self.m, xs)]


def batch(step):
    g = torch.Generator().manual_seed(100 + step)
    base = torch.randn(GLOBAL, 2, generator=g, dtype=torch.float64)
    xs = []
    for d in DIMS:
        mix = torch.randn(2, d, generator=g, dtype=torch.float64)
        xs.append(base @ mix + 0.3 * torch.randn(GLOBAL, d, generator=g, dtype=torch.float64))
    xs[2] = xs[2].abs()  # TCK-like posterior features are non-negative
    return xs


def contrastive(zs):
    zn = [F.normalize(z, dim=1) for z in zs]
    labels = torch.arange(zn[0].shape[0])
    return sum(F.cross_entropy(zn[0] @ zn[m].T / 0.1, labels) for m in (1, 2)) / 2


def mismatch(rank, world, out):
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{out}/rendezvous", rank=rank, world_size=world)
    rows = 64 - rank
    xs = [x[:rows] for x in batch(0)]
    zs = [torch.randn(rows, 4, dtype=torch.float64, requires_grad=True) for _ in xs]
    term = UniOMA(["a", "b", "c"], input_kernels=["rbf", "rbf", "tck"], threads=1)
    try:
        term(xs, zs, 1.0)
        message = ""
    except ValueError as e:
        message = str(e)
    with open(os.path.join(out, f"mismatch_rank{rank}.txt"), "w") as f:
        f.write(message)
    dist.destroy_process_group()


def run(rank, world, out, couplings):
    torch.set_num_threads(1)
    if world > 1:
        dist.init_process_group(
            "gloo", init_method=f"file://{out}/rendezvous", rank=rank, world_size=world
        )
    torch.manual_seed(0)
    enc = Encoders()
    model = torch.nn.parallel.DistributedDataParallel(enc) if world > 1 else enc
    term = UniOMA(["a", "b", "c"], input_kernels=["rbf", "rbf", "tck"], couplings=couplings, threads=1)
    opt = torch.optim.SGD(model.parameters(), lr=0.5)
    rows = slice(rank * GLOBAL // world, (rank + 1) * GLOBAL // world)
    saved = {}
    for step in range(2):
        xs = [x[rows] for x in batch(step)]
        zs = model(xs)
        lc = contrastive([all_gather(z) for z in zs])
        o = term(xs, zs, lc)
        opt.zero_grad()
        o.loss.backward()
        saved[f"loss{step}"] = o.loss.detach().reshape(1)
        saved[f"gw{step}"] = o.gw
        for i, p in enumerate(enc.parameters()):
            saved[f"grad{step}_{i}"] = p.grad.detach().clone()
        opt.step()
    for i, p in enumerate(enc.parameters()):
        saved[f"weight_{i}"] = p.detach().clone()
    saved["w"] = term.w.clone()
    saved["alpha_eff"] = term.alpha_eff.reshape(1).clone()
    torch.save(saved, os.path.join(out, f"world{world}_rank{rank}.pt"))
    if world > 1:
        dist.destroy_process_group()


if __name__ == "__main__":
    out, couplings = sys.argv[1], sys.argv[2]
    if couplings == "mismatch":
        mp.spawn(mismatch, args=(2, out), nprocs=2, join=True)
        sys.exit(0)
    run(0, 1, out, couplings)
    mp.spawn(run, args=(2, out, couplings), nprocs=2, join=True)
