"""python -m unioma_gen NAME --samples N --seed S --out DIR"""
import argparse
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from tqdm import tqdm  # noqa: E402

from . import common  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(prog="unioma_gen", description=__doc__)
    ap.add_argument("name", choices=["push", "vfd", "vip", "vat"])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--vision-touch", dest="vision_touch", default=None,
                    help="vfd only: also write the Vision&Touch HDF5 chunk layout into this folder")
    a = ap.parse_args(argv)
    if a.samples < 1:
        ap.error("--samples must be at least 1")
    if a.vision_touch and a.name != "vfd":
        ap.error("--vision-touch is a vfd option")
    t0 = time.time()
    bar = tqdm(total=a.samples, unit="samples", file=sys.stderr, disable=not sys.stderr.isatty())
    if a.name == "push":
        from .push import generate
        mods, targets, arrays, params = generate(a.samples, a.seed, progress=bar.update)
    elif a.name == "vfd":
        from .vfd import generate
        mods, targets, arrays, params = generate(a.samples, a.seed, progress=bar.update, vision_touch=a.vision_touch)
    elif a.name == "vip":
        from .vip import generate
        mods, targets, arrays, params = generate(a.samples, a.seed, progress=bar.update)
    else:
        from .vat import generate
        mods, targets, arrays, params = generate(a.samples, a.seed, progress=bar.update)
    bar.close()
    group = next(t for t, k, _, _ in targets if k == "group")
    sizes = common.write_dataset(a.out, a.name, mods, targets, arrays, group, a.seed, params)
    dt = time.time() - t0
    n = sum(sizes.values())
    print(f"{a.name}: {n} samples ({', '.join(f'{k} {v}' for k, v in sizes.items())}) in {dt:.1f} s "
          f"({n / dt:.0f} samples/s) -> {a.out}")


if __name__ == "__main__":
    main()
