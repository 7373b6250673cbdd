"""Crash-safe file output and strict JSON.

:func:`atomic_write` writes a file so that a reader (or a rerun after a kill, a power loss or a full disk) sees
either the old content or the complete new content, never a truncated file: the data go to a temporary file with an
unpredictable name (``tempfile.mkstemp``, ``O_EXCL``) in the destination's folder, are flushed and fsynced, then
renamed over the destination with ``os.replace`` and the folder is fsynced.  The destination must not be a symbolic
link (a link planted in an output folder would otherwise redirect the write): such a path is refused.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .scene import SceneError


def check_not_symlink(path: Path, what: str = "output file") -> Path:
    path = Path(path)
    if path.is_symlink():
        raise SceneError(
            f"{what} '{path}' is a symbolic link: refusing to write through it (remove the link or choose another path)"
        )
    return path


def fsync_dir(folder: Path):
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # pragma: no cover - e.g. platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _file_mode(path: Path) -> int:
    try:
        return path.stat().st_mode & 0o777
    except FileNotFoundError:
        mask = os.umask(0o022)
        os.umask(mask)
        return 0o666 & ~mask


def atomic_write(path, write: Callable[[Any], None], what: str = "output file") -> Path:
    """Write ``path`` atomically: ``write(f)`` fills a binary file object (a temporary file beside ``path``)."""
    path = check_not_symlink(Path(path), what)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        os.fchmod(fd, _file_mode(path))  # mkstemp's 0600 -> the usual mode (or the replaced file's)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        check_not_symlink(path, what)  # a link created meanwhile is refused too (os.replace would replace the link)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    fsync_dir(folder)
    return path


def atomic_write_text(path, text: str, what: str = "output file") -> Path:
    return atomic_write(path, lambda f: f.write(text.encode()), what)


def atomic_savez(path, compressed: bool = False, what: str = "output file", **arrays) -> Path:
    save = np.savez_compressed if compressed else np.savez
    return atomic_write(path, lambda f: save(f, **arrays), what)


def strict_json(obj):
    """``obj`` with every non-finite float (NaN, +-inf, numpy scalars and arrays included) replaced by None, so that
    ``json.dumps(..., allow_nan=False)`` gives standard JSON."""
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    return obj


def dumps_strict(obj, **kw) -> str:
    return json.dumps(strict_json(obj), allow_nan=False, **kw)
