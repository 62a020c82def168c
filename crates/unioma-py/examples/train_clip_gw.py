"""A short PyTorch training loop: a CLIP-style contrastive loss between two modalities plus
the UniOMA structural term (GW between each modality's embedding kernel and the consensus of
the input kernels), with unioma solving the couplings in Rust.

    python examples/train_clip_gw.py --steps 50 [--device cuda]

The data are synthetic: two noisy nonlinear views of a shared latent variable.
"""

import argparse

import numpy as np
import torch
import torch.nn.functional as F

from unioma import kernels
from unioma.torch import GWStructureLoss, consensus


def make_data(n, seed):
    rng = np.random.default_rng(seed)
    latent = rng.normal(size=(n, 3))
    a = np.tanh(latent @ rng.normal(size=(3, 16))) + 0.1 * rng.normal(size=(n, 16))
    b = np.sin(latent @ rng.normal(size=(3, 24))) + 0.1 * rng.normal(size=(n, 24))
    return a.astype(np.float32), b.astype(np.float32)


def encoder(d_in, d_out=16):
    return torch.nn.Sequential(torch.nn.Linear(d_in, 64), torch.nn.ReLU(), torch.nn.Linear(64, d_out))


def clip_loss(za, zb, temperature=0.1):
    za, zb = F.normalize(za, dim=1), F.normalize(zb, dim=1)
    logits = za @ zb.T / temperature
    target = torch.arange(len(za), device=za.device)
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--alpha", type=float, default=1.0, help="weight of the GW term")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.manual_seed(args.seed)
    xa, xb = make_data(1024, args.seed)
    enc_a, enc_b = encoder(xa.shape[1]).to(args.device), encoder(xb.shape[1]).to(args.device)
    opt = torch.optim.AdamW([*enc_a.parameters(), *enc_b.parameters()], lr=3e-3)
    gw = GWStructureLoss(kernel="rbf", gamma_max=16.0)
    lam = [0.5, 0.5]  # modality weights of the consensus
    rng = np.random.default_rng(args.seed)
    history = []
    for step in range(args.steps):
        rows = rng.choice(len(xa), size=args.batch, replace=False)
        a, b = xa[rows], xb[rows]
        # Stage 1 (no gradient): input kernels of the batch and their consensus C*.
        ka, _ = kernels.rbf(a, standardize=True)
        kb, _ = kernels.rbf(b, standardize=True)
        cstar = consensus([ka, kb], lam).to(args.device)
        # Stage 2: contrastive loss plus the GW terms of both modalities.
        za = enc_a(torch.from_numpy(a).to(args.device))
        zb = enc_b(torch.from_numpy(b).to(args.device))
        l_clip = clip_loss(za, zb)
        l_gw = lam[0] * gw(cstar, za) + lam[1] * gw(cstar, zb)
        loss = l_clip + args.alpha * l_gw
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append((l_clip.item(), l_gw.item()))
        if step % 10 == 0 or step == args.steps - 1:
            print(f"step {step:3d}  clip {l_clip.item():.4f}  gw {l_gw.item():.5f}")
    return history


if __name__ == "__main__":
    main()
