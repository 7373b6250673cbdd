"""Throughput of the passive-wing layouts against the CUDA block size of the sweep kernels (register pressure probe):
every ``wp.launch`` of the simulator gets ``block_dim`` (Warp compiles a module per block size).

    python bench/block_dim_probe.py --layouts imposed,6 --block-dims 64,128,256 --precision float32
"""

import argparse
import json
import os
import sys

import warp as wp

sys.path.insert(0, os.path.dirname(__file__))
import passive_throughput as pt  # noqa: E402

_launch = wp.launch


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--layouts", default="imposed,6")
    ap.add_argument("--block-dims", default="64,128,256")
    ap.add_argument("--precision", default="float32")
    ap.add_argument("--batch", type=int, default=262144)
    ap.add_argument("--out", default=".")
    a = ap.parse_args()
    rows = []
    for bd in [int(x) for x in a.block_dims.split(",")]:

        def launch(*args, _bd=bd, **kw):
            kw.setdefault("block_dim", _bd)
            return _launch(*args, **kw)

        wp.launch = launch
        for lay in a.layouts.split(","):
            rate, ok = pt.measure(pt.scene(lay, 32, a.precision), a.batch, "cuda", 0.5, lay != "imposed")
            rows.append({"block_dim": bd, "layout": lay, "precision": a.precision, "moth_steps_per_s": rate, "ok": ok})
            print(json.dumps(rows[-1]), flush=True)
    wp.launch = _launch
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "block_dim_probe.json"), "w") as f:
        json.dump({"device": wp.get_device("cuda").name, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
