"""Cold start of the forward kernels with and without their adjoints (``enable_backward``), in empty kernel caches.

    python bench/cold_start.py --device cpu|cuda --out DIR

Each measurement is a fresh Python process with its own empty WARP_CACHE_PATH: import warpmoth, build a hawkmoth
Simulator (batch 4) and run its first steps; then the same again with the now warm cache.  ``backward=on`` sets
WARPMOTH_ENABLE_BACKWARD=1, which compiles the adjoints as the forward module did before they were switched off.
Writes DIR/cold_start_<device>.json.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CODE = (
    "import time; t=time.perf_counter(); import warpmoth; "
    "s=warpmoth.Simulator(warpmoth.load_scene('hawkmoth', {{'numerics.precision': '{p}'}}), batch=4, device='{d}'); "
    "r=s.run(periods=0.02); print(time.perf_counter()-t)"
)


def measure(device: str, precision: str, backward: bool) -> dict:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, WARP_CACHE_PATH=cache, WARPMOTH_ENABLE_BACKWARD="1" if backward else "0")
        out = []
        for _ in range(2):
            p = subprocess.run(
                [sys.executable, "-c", CODE.format(p=precision, d=device)],
                env=env,
                capture_output=True,
                text=True,
                cwd=cache,
            )
            if p.returncode != 0:
                raise RuntimeError(p.stderr[-2000:])
            out.append(float(p.stdout.strip().splitlines()[-1]))
    return {"precision": precision, "backward": backward, "cold_s": out[0], "warm_s": out[1]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=".")
    ap.add_argument("--precisions", default="float32,float64")
    ap.add_argument("--backward", default="on,off", help="which adjoint settings to measure: on, off or on,off")
    a = ap.parse_args()
    import warp as wp

    wp.init()
    info = {
        "device": a.device,
        "device_name": wp.get_device(a.device).name,
        "warp": wp.__version__,
        "date": time.strftime("%Y-%m-%d"),
        "runs": [],
    }
    for prec in a.precisions.split(","):
        for backward in [b == "on" for b in a.backward.split(",")]:
            r = measure(a.device, prec, backward)
            info["runs"].append(r)
            print(json.dumps(r), flush=True)
    out = Path(a.out) / f"cold_start_{a.device.split(':')[0]}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(info, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
