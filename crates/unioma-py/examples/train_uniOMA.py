"""UniOMA end to end in PyTorch: a dataset in unioma's format, MLP encoders like the trainer's,
Pairwise (CMC) with or without the structural term (`unioma.torch.UniOMA`), and the trainer's
schedule (AdamW 1e-3, weight decay 1e-4, cosine, per-parameter gradient clip 1, batch 128,
5 epochs); then a logistic probe of the `cluster` target on the concatenated embeddings
(penalty chosen on val, test accuracy reported) and the learned lambda.

    unioma data generate gap --noise-modality --out data/gap
    python examples/train_uniOMA.py --data data/gap --method pairwise+gw --seeds 0-9
    python examples/train_uniOMA.py --data data/gap --ddp 2          # two gloo processes

With `--ddp N` the global batch is split over N CPU processes (gloo); every rank computes the
contrastive loss and the GW term over the global batch (`all_gather`), so each step optimises
the objective of one process with the same batch (the sampler orders batches differently).
Prints one JSON line per seed with `--json`.
"""

import argparse
import json
import math
import os
import sys
import tempfile

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
import torch.nn.functional as F

from unioma.data import Dataset
from unioma.torch import UniOMA, all_gather


class Encoder(torch.nn.Module):
    """The trainer's vector encoder: two layers of 2 * width, then the two-layer head."""

    def __init__(self, d_in, width=16, head_hidden=64, embed_dim=8):
        super().__init__()
        self.net = torch.nn.Sequential(
            torch.nn.Linear(d_in, 2 * width), torch.nn.ReLU(),
            torch.nn.Linear(2 * width, 2 * width), torch.nn.ReLU(),
            torch.nn.Linear(2 * width, head_hidden), torch.nn.ReLU(),
            torch.nn.Linear(head_hidden, embed_dim),
        )

    def forward(self, x):
        return self.net(x)


class Model(torch.nn.Module):
    def __init__(self, dims, embed_dim, temperature=0.07):
        super().__init__()
        self.encoders = torch.nn.ModuleList(Encoder(d, embed_dim=embed_dim) for d in dims)
        self.log_scale = torch.nn.Parameter(torch.tensor(math.log(1.0 / temperature)))

    def forward(self, xs):
        return [e(x) for e, x in zip(self.encoders, xs)]


def pairwise(zs, log_scale, max_scale=100.0):
    """Pairwise (CMC, full graph): the sum over pairs of the symmetric CLIP loss."""
    scale = log_scale.clamp(max=math.log(max_scale)).exp()
    zn = [F.normalize(z, dim=1) for z in zs]
    labels = torch.arange(zn[0].shape[0])
    loss = 0.0
    for a in range(len(zn)):
        for b in range(a + 1, len(zn)):
            logits = scale * zn[a] @ zn[b].T
            loss = loss + (F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels)) / 2
    return loss


def probe(train, val, test, y, penalties=(1e-4, 1e-3, 1e-2, 1e-1, 1.0), iters=300):
    """Multinomial logistic regression on standardised features, penalty chosen on val;
    returns the test top-1 accuracy (%)."""
    mean, std = train.mean(0), train.std(0).clamp_min(1e-12)
    xs = [(x - mean) / std for x in (train, val, test)]
    classes = int(max(int(t.max()) for t in y)) + 1
    best = (-1.0, 0.0)
    for a in penalties:
        w = torch.zeros(xs[0].shape[1], classes, dtype=torch.float64, requires_grad=True)
        b = torch.zeros(classes, dtype=torch.float64, requires_grad=True)
        opt = torch.optim.LBFGS([w, b], max_iter=iters, line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            loss = F.cross_entropy(xs[0] @ w + b, y[0]) + a * w.square().sum()
            loss.backward()
            return loss

        opt.step(closure)
        with torch.no_grad():
            acc = [100.0 * float(((x @ w + b).argmax(1) == t).double().mean()) for x, t in zip(xs[1:], y[1:])]
        if acc[0] > best[0]:
            best = (acc[0], acc[1])
    return best[1]


def run(rank, world, args, seed, rendezvous, out):
    torch.set_num_threads(1 if world > 1 else torch.get_num_threads())
    if world > 1:
        dist.init_process_group("gloo", init_method=f"file://{rendezvous}", rank=rank, world_size=world)
    ds = Dataset(args.data)
    names = ds.modality_names
    feats = ds.input_features(seed=seed)
    train = ds.split("train", features=feats)
    torch.manual_seed(seed)
    model = Model([train.inputs[m].shape[1] for m in names], args.embed_dim).double()
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    gw = args.method.endswith("+gw")
    term = UniOMA(names, input_kernels=feats.kinds, threads=args.threads) if gw else None
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-4)
    per_rank = args.batch // world
    sampler = torch.utils.data.DistributedSampler(
        train, num_replicas=world, rank=rank, shuffle=True, seed=seed, drop_last=True
    ) if world > 1 else None
    gen = torch.Generator().manual_seed(seed)
    loader = torch.utils.data.DataLoader(
        train, batch_size=per_rank, sampler=sampler, shuffle=sampler is None, generator=gen, drop_last=True
    )
    total = args.epochs * len(loader)
    step = 0
    for epoch in range(args.epochs):
        if sampler is not None:
            sampler.set_epoch(epoch)
        for batch in loader:
            lr = 1e-3 * 0.5 * (1 + math.cos(math.pi * step / total))
            for g in opt.param_groups:
                g["lr"] = lr
            xs = [batch["inputs"][m].double() for m in names]
            zs = net(xs)
            lc = pairwise([all_gather(z) for z in zs], model.log_scale)
            loss = term([batch["features"][m] for m in names], zs, lc).loss if gw else lc
            opt.zero_grad()
            loss.backward()
            for p in net.parameters():
                if p.grad is not None:
                    torch.nn.utils.clip_grad_norm_([p], 1.0)
            opt.step()
            step += 1
    result = {"seed": seed, "method": args.method, "world": world, "steps": step}
    if rank == 0:
        model.eval()
        with torch.no_grad():
            emb, ys = [], []
            for s in ("train", "val", "test"):
                sp = ds.split(s)
                zs = model([torch.as_tensor(sp.inputs[m]).double() for m in names])
                emb.append(torch.cat([F.normalize(z, dim=1) for z in zs], dim=1))
                ys.append(torch.as_tensor(sp.targets["cluster"]))
        result["cluster_probe"] = probe(*emb, ys)
        if term is not None:
            result["lambda"] = term.modality_weights()
        with open(out, "w") as f:
            json.dump(result, f)
    if world > 1:
        dist.destroy_process_group()


def seeds_of(text):
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="a dataset folder with a `cluster` target (unioma data generate gap)")
    ap.add_argument("--method", default="pairwise+gw", choices=["pairwise", "pairwise+gw"])
    ap.add_argument("--seeds", default="0", help="e.g. 0-9 or 0,3")
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--embed-dim", type=int, default=8)
    ap.add_argument("--threads", type=int, default=None, help="threads of the barycenter solves")
    ap.add_argument("--ddp", type=int, default=1, help="processes (gloo, CPU)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.batch % args.ddp:
        sys.exit(f"--batch {args.batch} is not a multiple of --ddp {args.ddp}")
    for seed in seeds_of(args.seeds):
        with tempfile.TemporaryDirectory() as tmp:
            out, rdv = os.path.join(tmp, "result.json"), os.path.join(tmp, "rendezvous")
            if args.ddp > 1:
                mp.spawn(run, args=(args.ddp, args, seed, rdv, out), nprocs=args.ddp, join=True)
            else:
                run(0, 1, args, seed, rdv, out)
            with open(out) as f:
                r = json.load(f)
        if args.json:
            print(json.dumps(r), flush=True)
        else:
            lam = " ".join(f"{k}={v:.3f}" for k, v in r.get("lambda", {}).items())
            print(f"seed {seed} {r['method']}: cluster probe {r['cluster_probe']:.1f} %  {lam}", flush=True)


if __name__ == "__main__":
    main()
