"""The PyTorch module's step under two builds of unioma in one process, in interleaved blocks,
so that a machine whose speed drifts between runs (by up to 2x on small cloud machines) meets
both builds alike: `plain` (the step without the term), `base` (the build in BASE, imported as
`unioma_base`) and `new` (the installed `unioma`), both with `prefetch`. Same set-up as
`bench/uniOMA_torch_step.py` (B = 128, M = 3, MLP encoders, torch on one thread, the
barycenter on one thread). Prints the median step of each and new / base.

Make BASE from an earlier checkout's wheel (the package imports itself relatively, so it runs
under another name):

    pip install --no-deps --target /tmp/base path/to/unioma-*.whl
    mv /tmp/base/unioma /tmp/base/unioma_base
    python bench/torch_step_ab.py /tmp/base [--hidden 64] [--rounds 10] [--block 25]
"""

import argparse
import os
import statistics
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import uniOMA_torch_step as step  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("base", help="a folder holding the other build as the package unioma_base")
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=10, help="blocks per kind, interleaved")
    ap.add_argument("--block", type=int, default=25, help="steps per block")
    a = ap.parse_args()
    sys.path.insert(0, a.base)
    import unioma.torch as new
    import unioma_base.torch as base

    torch.set_num_threads(1)
    batches = [step.data(128, s) for s in range(4)]
    kinds = {
        "plain": step.Runner("plain", batches, a.hidden, 1),
        "base": step.Runner("prefetch", batches, a.hidden, 1, module=base.UniOMA),
        "new": step.Runner("prefetch", batches, a.hidden, 1, module=new.UniOMA),
    }
    for k in kinds.values():
        k.steps(10)  # warm-up
        k.times.clear()
    for _ in range(a.rounds):
        for k in kinds.values():
            k.steps(a.block)
    med = {name: statistics.median(k.times) for name, k in kinds.items()}
    print(
        f"hidden {a.hidden}: "
        + "  ".join(f"{n} {1e3 * v:.2f} ms ({v / med['plain']:.2f}x)" for n, v in med.items())
        + f"  new / base {med['new'] / med['base']:.3f}"
    )


if __name__ == "__main__":
    main()
