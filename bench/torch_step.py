"""The UniOMA training step (Pairwise + GW, Algorithm 1) in PyTorch + POT, timed on the same
data as `unioma bench train`, for `bench/compare_torch.sh`.

Same encoders as unioma's defaults (strided CNN, causal dilated conv1d stack, MLP, two-layer
heads), same losses (CLIP over all pairs; square-loss GW of RBF embedding kernels against the
barycenter of RBF input kernels, couplings held fixed), AdamW. Prints one JSON line.
"""
import json
import sys
import time

import numpy as np
import ot
import torch
from safetensors.numpy import load_file

N = int(sys.argv[2]) if len(sys.argv) > 2 else 128
STEPS = int(sys.argv[3]) if len(sys.argv) > 3 else 10
data = load_file(sys.argv[1])
rng = np.random.default_rng(0)
torch.manual_seed(0)


def standardise_channels(x, axis_groups):
    mean = x.mean(axis=axis_groups, keepdims=True)
    std = x.std(axis=axis_groups, keepdims=True)
    return (x - mean) / np.where(std > 1e-6, std, 1.0)


img = standardise_channels(data["image"], (0, 2, 3)).astype(np.float32)  # (n,1,32,32)
force = standardise_channels(data["force"], (0, 1)).astype(np.float32)  # (n,32,6)
prop = standardise_channels(data["proprio"], (0,)).astype(np.float32)  # (n,4)

# Stage-1 features: pooled, standardised pixels; flattened standardised force; proprio.
def zscore(f):
    return (f - f.mean(0)) / np.where(f.std(0) > 1e-12, f.std(0), 1.0)

n_all = img.shape[0]
pooled = data["image"].reshape(n_all, 1, 16, 2, 16, 2).mean(axis=(3, 5)).reshape(n_all, -1)
feats = [zscore(pooled.astype(np.float64)), zscore(data["force"].reshape(n_all, -1).astype(np.float64)),
         zscore(data["proprio"].astype(np.float64))]


def rbf(f):
    d2 = ((f[:, None, :] - f[None, :, :]) ** 2).sum(-1)
    off = d2[~np.eye(len(f), dtype=bool)]
    return np.exp(-d2 / np.median(off))


class Img(torch.nn.Module):
    def __init__(s, w=16):
        super().__init__()
        s.c = torch.nn.ModuleList([torch.nn.Conv2d(1, w, 3, 2, 1), torch.nn.Conv2d(w, 2 * w, 3, 2, 1),
                                   torch.nn.Conv2d(2 * w, 4 * w, 3, 2, 1)])
        s.out = 4 * w

    def forward(s, x):
        for c in s.c:
            x = torch.relu(c(x))
        return x.mean(dim=(2, 3))


class Series(torch.nn.Module):
    def __init__(s, v=6, w=32):
        super().__init__()
        s.d = [1, 2, 4, 8, 16]
        s.c = torch.nn.ModuleList([torch.nn.Conv1d(v if i == 0 else w, w, 3, dilation=d) for i, d in enumerate(s.d)])
        s.out = w

    def forward(s, x):
        x = x.transpose(1, 2)
        for c, d in zip(s.c, s.d):
            x = torch.relu(c(torch.nn.functional.pad(x, (2 * d, 0))))
        return x[:, :, -1]


class Vec(torch.nn.Module):
    def __init__(s, d=4, w=32):
        super().__init__()
        s.l = torch.nn.Sequential(torch.nn.Linear(d, w), torch.nn.ReLU(), torch.nn.Linear(w, w), torch.nn.ReLU())
        s.out = w

    def forward(s, x):
        return s.l(x)


class Enc(torch.nn.Module):
    def __init__(s, body):
        super().__init__()
        s.body = body
        s.head = torch.nn.Sequential(torch.nn.Linear(body.out, 64), torch.nn.ReLU(), torch.nn.Linear(64, 32))

    def forward(s, x):
        return s.head(s.body(x))


encs = torch.nn.ModuleList([Enc(Img()), Enc(Series()), Enc(Vec())])
log_scale = torch.nn.Parameter(torch.tensor(np.log(1 / 0.07), dtype=torch.float32))
w = torch.nn.Parameter(torch.zeros(3))
opt = torch.optim.AdamW(list(encs.parameters()) + [log_scale, w], lr=1e-3, weight_decay=1e-4)


def clip(a, b, s):
    logits = s * a @ b.T
    t = torch.arange(len(a))
    return (torch.nn.functional.cross_entropy(logits, t) + torch.nn.functional.cross_entropy(logits.T, t)) / 2


def step(idx, gw_term):
    times = {}
    t0 = time.perf_counter()
    lam = torch.softmax(w, 0)
    if gw_term:
        ks = [rbf(f[idx]) for f in feats]
        t1 = time.perf_counter()
        lam_np = lam.detach().double().numpy()
        lam_np = lam_np / lam_np.sum()
        p = ot.unif(len(idx))
        init = sum(l * k for l, k in zip(lam_np, ks))
        cstar = ot.gromov.gromov_barycenters(len(idx), ks, [p] * 3, p, list(lam_np), loss_fun="square_loss",
                                             max_iter=5, init_C=init, random_state=0)
        times["kernels"] = t1 - t0
        times["barycenter"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    xs = [torch.from_numpy(img[idx]), torch.from_numpy(force[idx]), torch.from_numpy(prop[idx])]
    z = [torch.nn.functional.normalize(e(x), dim=1) for e, x in zip(encs, xs)]
    s = log_scale.clamp(max=np.log(100)).exp()
    loss = clip(z[0], z[1], s) + clip(z[0], z[2], s) + clip(z[1], z[2], s)
    times["forward"] = time.perf_counter() - t2
    if gw_term:
        t3 = time.perf_counter()
        terms = []
        for zm in z:
            d2 = (2 - 2 * zm @ zm.T).clamp(min=0)
            off = d2.detach()[~torch.eye(len(idx), dtype=torch.bool)]
            gamma = min(1.0 / float(off.median()), 16.0)
            kz = torch.exp(-gamma * d2)
            kz_np = kz.detach().double().numpy()
            plan = ot.gromov.gromov_wasserstein(cstar, kz_np, p, p, loss_fun="square_loss")
            g = torch.from_numpy(plan.T @ cstar @ plan).float()
            q = 1.0 / len(idx)
            terms.append((cstar ** 2).sum() * q * q + (kz ** 2).sum() * q * q - 2 * (kz * g).sum())
        loss = loss + (lam * torch.stack(terms)).sum()
        times["couplings"] = time.perf_counter() - t3
    t4 = time.perf_counter()
    opt.zero_grad()
    loss.backward()
    opt.step()
    times["backward_optimiser"] = time.perf_counter() - t4
    times["total"] = time.perf_counter() - t0
    return times


def bench(gw_term):
    out = []
    for k in range(STEPS + 2):
        idx = rng.choice(img.shape[0], N, replace=False)
        t = step(idx, gw_term)
        if k >= 2:
            out.append(t)
    return {key: float(np.mean([t[key] for t in out])) for key in out[0]}


print(json.dumps({"torch": torch.__version__, "pot": ot.__version__, "threads": torch.get_num_threads(),
                  "batch": N, "pairwise": bench(False), "pairwise+gw": bench(True)}))
