"""What stage 1 on the other core costs a PyTorch step: the plain hidden-64 step of
`bench/uniOMA_torch_step.py` timed on core 0 while another process, pinned to core 1, runs
`UniOMA`'s stage 1 (RBF input kernels and the solved barycenter of the same batches) in
half-second bursts; steps are split by whether the load was on, those that straddle a switch
dropped. Linux only (CPU affinity). A benchmark, not a test.

    python bench/stage1_beside_step.py [--seconds 40] [--hidden 64]
"""

import argparse
import os
import statistics
import subprocess
import sys
import time

PERIOD = 0.5


def load(t0, seconds):
    """The background: stage 1 in bursts of PERIOD seconds, every other period."""
    os.sched_setaffinity(0, {1})
    import uniOMA_torch_step as b
    from unioma.torch import UniOMA

    m = UniOMA(["a", "b", "c"], threads=1)
    batches = [[x.numpy() for x in b.data(128, s)] for s in range(4)]
    i = 0
    while time.time() < t0 + seconds:
        if int((time.time() - t0) / PERIOD) % 2 == 0:
            m._stage1(m._host_inputs(batches[i % 4], None), 128, [1 / 3] * 3)
            i += 1
        else:
            time.sleep(0.005)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=40)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--background", type=float, help=argparse.SUPPRESS)
    a = ap.parse_args()
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    if a.background is not None:
        load(a.background, a.seconds)
        return
    os.sched_setaffinity(0, {0})
    import torch
    import uniOMA_torch_step as b

    torch.set_num_threads(1)
    runner = b.Runner("plain", [b.data(128, s) for s in range(4)], a.hidden, 1)
    runner.steps(100)
    t0 = time.time() + 4
    bg = subprocess.Popen([sys.executable, __file__, "--background", str(t0), "--seconds", str(a.seconds)])
    while time.time() < t0:
        time.sleep(0.01)
    on, off = [], []
    while time.time() < t0 + a.seconds - 1:
        s = time.time()
        runner.steps(1)
        e = time.time()
        p0, p1 = int((s - t0) / PERIOD) % 2, int((e - t0) / PERIOD) % 2
        if p0 == p1:
            (on if p0 == 0 else off).append(e - s)
    bg.wait()
    print(f"plain step, hidden {a.hidden}: stage 1 on the other core {statistics.median(on) * 1e3:.3f} ms "
          f"({len(on)} steps), the other core idle {statistics.median(off) * 1e3:.3f} ms ({len(off)} steps): "
          f"{statistics.median(on) / statistics.median(off):.3f}x")


if __name__ == "__main__":
    main()
