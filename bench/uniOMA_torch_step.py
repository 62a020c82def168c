"""The cost of `unioma.torch.UniOMA` in a PyTorch step: B = 128, M = 3 vector modalities, MLP
encoders (two hidden layers of `--hidden`, embedding 16), a pairwise InfoNCE loss, AdamW, on
the CPU.

Steps on the same batches and weights:
  plain    the contrastive step alone;
  unioma   + UniOMA at the trainer's defaults (pairing couplings, solved barycenter);
  prefetch the same with the next batch's stage 1 started before backward (`UniOMA.prefetch`),
           as the trainer's default `structure.prefetch = true`;
  graph, graph-prefetch (--compare-graph) the same two with stage 2 as torch expressions
           (`UniOMA.host_terms = False`, as for embeddings on a GPU);
  pot      + the same term written with POT (what a user would write today):
           ot.gromov.gromov_barycenters for C* (5 iterations, lambda weights) and
           ot.gromov.gromov_wasserstein per modality, the GW value at that fixed plan in torch.

Each kind keeps its own encoders and optimiser and runs in blocks taken in turn (`--rounds`),
so that a drift of the machine's speed meets every kind alike. Prints per-step medians and the
ratios against plain and pot.

    python bench/uniOMA_torch_step.py [--steps 30] [--rounds 5] [--batch 128] [--hidden 64]
        [--torch-threads T] [--threads T] [--phases] [--json]
"""

import argparse
import json
import statistics
import time

import numpy as np
import ot
import torch
import torch.nn.functional as F

from unioma import kernels
from unioma.torch import UniOMA, embedding_kernel, fixed_coupling_gw

DIMS = (32, 24, 16)
#: The parts of a step --phases times: encoders and contrastive loss, the term (its forward and
#: any prefetch call), zero_grad and backward, the optimiser.
PHASES = ("encoders", "term", "backward", "optimiser")


def data(n, seed):
    rng = np.random.default_rng(seed)
    latent = rng.normal(size=(n, 4))
    xs = [np.tanh(latent @ rng.normal(size=(4, d))) + 0.2 * rng.normal(size=(n, d)) for d in DIMS]
    return [torch.tensor((x - x.mean(0)) / x.std(0), dtype=torch.float32) for x in xs]


def encoders(hidden):
    torch.manual_seed(0)
    return torch.nn.ModuleList(
        torch.nn.Sequential(
            torch.nn.Linear(d, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, hidden), torch.nn.ReLU(),
            torch.nn.Linear(hidden, 16),
        )
        for d in DIMS
    )


def contrastive(zs):
    zn = [F.normalize(z, dim=1) for z in zs]
    labels = torch.arange(zn[0].shape[0])
    pairs = [(a, b) for a in range(len(zn)) for b in range(a + 1, len(zn))]
    return sum(F.cross_entropy(zn[a] @ zn[b].T / 0.07, labels) for a, b in pairs) / len(pairs)


class PotTerm:
    """The structural term with POT: barycenter, solved couplings, fixed-plan value."""

    def __init__(self, m):
        self.lam = np.full(m, 1.0 / m)
        self.alpha = None

    def __call__(self, xs, zs, lc):
        ks = [kernels.rbf(x.numpy().astype(np.float64))[0] for x in xs]
        n = ks[0].shape[0]
        p = ot.unif(n)
        cstar = ot.gromov.gromov_barycenters(
            n, ks, [p] * len(ks), p, list(self.lam), loss_fun="square_loss", max_iter=5, tol=1e-9,
            random_state=0,
        )
        ds = []
        for z in zs:
            k = embedding_kernel(z)
            kn = k.detach().double().numpy()
            plan = ot.gromov.gromov_wasserstein(cstar, 0.5 * (kn + kn.T), p, p, "square_loss")
            c = torch.as_tensor(cstar, dtype=k.dtype)
            ds.append(fixed_coupling_gw(c, k, torch.as_tensor(plan, dtype=k.dtype)))
        s = sum(float(l) * d for l, d in zip(self.lam, ds))
        if self.alpha is None:
            self.alpha = 0.1 * float(lc.detach()) / float(s.detach())
        return lc + self.alpha * s


class Runner:
    """One kind of step with its own encoders, optimiser and term, stepped in blocks (`module`:
    the class of the term, `UniOMA` unless another build's is given)."""

    def __init__(self, kind, batches, hidden, threads, module=UniOMA):
        self.kind, self.batches, self.s = kind, batches, 0
        self.enc = encoders(hidden)
        self.opt = torch.optim.AdamW(self.enc.parameters(), lr=1e-3)
        self.term = None
        if kind == "pot":
            self.term = PotTerm(3)
        elif kind != "plain":
            self.term = module(["a", "b", "c"], threads=threads)
            self.term.host_terms = not kind.startswith("graph")
        self.times = []
        self.phases = {p: [] for p in PHASES}

    def steps(self, count):
        b = self.batches
        for _ in range(count):
            xs = b[self.s % len(b)]
            t = [time.perf_counter()]
            zs = [e(x) for e, x in zip(self.enc, xs)]
            lc = contrastive(zs)
            t.append(time.perf_counter())
            if self.kind == "pot":
                loss = self.term(xs, zs, lc)
            elif self.term is not None:
                loss = self.term(xs, zs, lc).loss
                if self.kind.endswith("prefetch"):
                    self.term.prefetch(b[(self.s + 1) % len(b)])
            else:
                loss = lc
            t.append(time.perf_counter())
            self.opt.zero_grad()
            loss.backward()
            t.append(time.perf_counter())
            self.opt.step()
            t.append(time.perf_counter())
            self.times.append(t[-1] - t[0])
            for p, a, c in zip(PHASES, t, t[1:]):
                self.phases[p].append(c - a)
            self.s += 1


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--hidden", type=int, default=64, help="hidden width of the MLP encoders (two layers)")
    ap.add_argument("--torch-threads", type=int, default=None, help="torch's intra-op threads (default: torch's)")
    ap.add_argument("--threads", type=int, default=None, help="threads of the barycenter solves (default: every core)")
    ap.add_argument("--rounds", type=int, default=5, help="blocks of steps per kind, interleaved")
    ap.add_argument("--compare-graph", action="store_true",
                    help="also the term as torch expressions (UniOMA.host_terms = False: graph, graph-prefetch)")
    ap.add_argument("--phases", action="store_true", help="also the median time of each part of the step")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.torch_threads:
        torch.set_num_threads(a.torch_threads)
    batches = [data(a.batch, s) for s in range(4)]
    kinds = ("plain", "unioma", "prefetch", "pot")
    if a.compare_graph:
        kinds += ("graph", "graph-prefetch")
    runners = {k: Runner(k, batches, a.hidden, a.threads) for k in kinds}
    for r in runners.values():
        r.steps(5)  # warm-up: torch's first steps are slow
        r.times.clear()
        for v in r.phases.values():
            v.clear()
    # Blocks of each kind in turn, so that a drift of the machine's speed meets every kind.
    block = max(1, a.steps // a.rounds)
    for _ in range(a.rounds):
        for k in kinds:
            runners[k].steps(block if k != "pot" else max(1, block // 4))
    r = {k: statistics.median(runners[k].times) for k in kinds}
    measured = [k for k in kinds if k not in ("plain", "pot")]
    for k in measured:
        r[f"{k}_over_plain"] = r[k] / r["plain"]
        r[f"pot_over_{k}"] = r["pot"] / r[k]
    if a.phases:
        r["phases"] = {k: {p: statistics.median(v) for p, v in runners[k].phases.items()} for k in kinds}
    if a.json:
        print(json.dumps(r))
        return
    print(f"B = {a.batch}, M = 3, MLP hidden {a.hidden}, torch threads {torch.get_num_threads()}, "
          f"barycenter threads {a.threads or 'all'}, median of {a.steps} steps per kind in {a.rounds} interleaved blocks")
    for k in kinds:
        print(f"  {k:8s} {1e3 * r[k]:8.2f} ms/step")
    for k in measured:
        print(f"  {k} / plain {r[k + '_over_plain']:.2f}x   pot / {k} {r['pot_over_' + k]:.1f}x")
    if a.phases:
        print("  median ms per part: " + " ".join(f"{p:>10s}" for p in PHASES))
        for k in kinds:
            print(f"  {k:18s} " + " ".join(f"{1e3 * r['phases'][k][p]:10.2f}" for p in PHASES))


if __name__ == "__main__":
    main()
