"""Warp's initialisation for a CPU process without the native CUDA-driver warning line (the CLI's commands and the
optimize and scan worker processes).  Warp is imported inside the function, so importing this module does not import
warp (the CLI's scene commands run without it)."""

from __future__ import annotations

import os
import sys
import tempfile

CUDA_DRIVER_WARNING = "Could not find or load the NVIDIA CUDA driver"


def quiet_warp_logs(wp) -> None:
    """Warp's log level for warpmoth: warnings only, no per-module load lines (WARPMOTH_VERBOSE=1 shows them)."""
    if not os.environ.get("WARPMOTH_VERBOSE"):
        wp.config.log_level = wp.LOG_WARNING


def init_warp_quietly(device) -> None:
    """Initialise Warp for a CPU command without its native 'Could not find or load the NVIDIA CUDA driver' line.

    Warp (1.20) prints it from C (``init_cuda_driver`` in native/cuda_util.cpp, fprintf to stderr) during
    ``wp.init()``, with no configuration setting to turn it off; so for a CPU device the process's stderr (fd 2) is
    sent to a temporary file during ``wp.init()`` and everything else Warp printed there is passed on.  A CUDA
    device keeps the line (it says why the device is missing)."""
    if not str(device or "cpu").startswith("cpu"):
        return
    import warp as wp

    quiet_warp_logs(wp)

    try:
        from warp._src import context as _ctx

        if getattr(_ctx, "runtime", None) is not None:
            return
    except ImportError:  # pragma: no cover - another warp layout: initialise plainly
        wp.init()
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        tmp.seek(0)
        text = tmp.read().decode("utf-8", errors="replace")
    rest = "".join(ln for ln in text.splitlines(keepends=True) if CUDA_DRIVER_WARNING not in ln)
    if rest:
        sys.stderr.write(rest)
