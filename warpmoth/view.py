"""``warpmoth view``: a static, self-contained HTML player of a run (three.js inlined, no network at run time) and
a local HTTP server for it.

The page (``RUN_DIR/view.html`` by default) holds the geometry of :mod:`warpmoth.animate` (membranes of
:func:`warpmoth.usd.wing_surface_points`, leading edges, reaction arrows, thorax pose) for the node-recorded
instances, the three angular components of Lambda per node for the colouring, and the lift of every instance at full
time resolution.  Controls: play/pause, time slider, slow-motion factor, instance picker, field colouring with a
colour bar (diverging, centred on zero), and a lift plot whose cursor follows the time (a click on it seeks)."""

from __future__ import annotations

import base64
import html
import json
from importlib import resources
from pathlib import Path

import numpy as np

from .animate import FIELDS, tracks_from_result
from .scene import SceneError


def _b64(a) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype="<f4").tobytes()).decode("ascii")


def _web(name: str) -> str:
    return resources.files("warpmoth").joinpath("web", name).read_text(encoding="utf-8")


def page_data(res, instances=None, max_frames: int = 400, chord_points: int = 5, field: str = "torsion") -> dict:
    """The JSON document the page plays (float arrays as base64 little-endian float32)."""
    from .usd import COLORMAP, _colormap

    if res.node_R is None:
        raise SceneError(
            "the result has no node data: simulate with record_nodes=[...] (CLI: warpmoth run ... --video FILE or "
            "--usd FILE, which save it in trajectory.npz)"
        )
    if not (isinstance(max_frames, int) and max_frames >= 2):
        raise SceneError(f"max_frames = {max_frames!r}: must be an integer >= 2")
    T = res.node_p.shape[0]
    idx = np.arange(0, T, max(1, int(np.ceil(T / max_frames))))
    tracks = tracks_from_result(res, "torsion", 1.0, 1.0, instances, chord_points=chord_points, indices=idx)
    inst = [int(i) for i in np.asarray(res.node_instances)]
    ks = [inst.index(int(i)) for i in instances] if instances is not None else list(range(len(inst)))
    span = float(res.scene["wing.span"])
    shown = {name: fd for name, fd in FIELDS.items() if getattr(res, fd.source, None) is not None}
    if field not in shown:
        raise SceneError(f"field {field!r}: the result has no {FIELDS[field].source} (re-run it)")
    fields = {  # [K, F, 2, N] in display units
        name: np.moveaxis(getattr(res, fd.source)[idx][:, ks][..., fd.component], 1, 0) * fd.scale
        for name, fd in shown.items()
    }
    lift_t = res.time[:, inst[ks[0]]] * 1e3
    return {
        "title": f"warpmoth: {res.scene.name}",
        "instances": [t.label for t in tracks],
        "frames": int(len(idx)),
        "nodes": int(res.node_p.shape[3]),
        "chord_points": int(chord_points),
        "span": span,
        "semi_axes": [float(x) for x in res.scene["thorax.semi_axes"]],
        "offsets": [[0.0, 3.0 * span * k, 0.0] for k in range(len(tracks))],
        "time_ms": [float(x) for x in tracks[0].time * 1e3],
        "surf": _b64(np.stack([t.surf for t in tracks])),
        "arrow": _b64(np.stack([t.arrow for t in tracks])),
        "position": _b64(np.stack([t.position for t in tracks])),
        "rotation": _b64(np.stack([t.rotation.reshape(-1, 9) for t in tracks])),
        "fields": {k: _b64(v) for k, v in fields.items()},
        "field_labels": {k: FIELDS[k].text for k in fields},
        "field_units": {k: FIELDS[k].unit for k in fields},
        "ranges": {k: float(np.abs(v).max()) or 1.0 for k, v in fields.items()},
        "default_field": field,
        "cmap": _colormap(np.linspace(-1, 1, 33), -1, 1).round(4).tolist(),
        "colormap": COLORMAP,
        "lift": {"t_ms": lift_t.tolist(), "mN": [(res.lift[:, inst[k]] * 1e3).tolist() for k in ks]},
    }


def write_viewer(source, out=None, instances=None, max_frames: int = 400, field: str = "torsion") -> Path:
    """Write the page for ``source`` (a Result with node data, or a run folder / trajectory.npz) to ``out`` (default:
    ``view.html`` next to the results)."""
    from ._io import atomic_write_text
    from .result import Result

    if field not in FIELDS:
        raise SceneError(f"field = {field!r}: must be one of {sorted(FIELDS)}")
    folder = None
    if not hasattr(source, "node_R"):
        p = Path(source)
        if not (p / "trajectory.npz").exists() and not (p.is_file() and p.suffix == ".npz"):
            raise SceneError(f"'{p}': neither a run folder with trajectory.npz nor a .npz file")
        folder = p if p.is_dir() else p.parent
        source = Result.load(p)
    if out is None:
        if folder is None:
            raise SceneError("write_viewer: give out= for a Result")
        out = folder / "view.html"
    out = Path(out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise SceneError(f"viewer page '{out}': the extension must be .html")
    data = page_data(source, instances, max_frames, field=field)
    text = (
        _web("viewer.html")
        .replace("__TITLE__", html.escape(data["title"]))
        .replace("__DATA__", json.dumps(data).replace("</", "<\\/"))
        .replace("__THREE__", _web("three.min.js"))
        .replace("__APP__", _web("viewer.js"))
    )
    atomic_write_text(out, text)
    return out


def serve(folder, port: int = 8000, host: str = "127.0.0.1"):
    """A ThreadingHTTPServer serving ``folder`` (only that folder) on ``host:port`` (0: a free port); call
    ``serve_forever()`` on it, or run it in a thread.  The bound port is ``server.server_address[1]``."""
    import functools
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

    class Quiet(SimpleHTTPRequestHandler):
        def log_message(self, *args):  # no request log on stderr
            pass

    handler = functools.partial(Quiet, directory=str(folder))
    try:
        return ThreadingHTTPServer((host, int(port)), handler)
    except OSError as e:
        raise SceneError(f"cannot serve on {host}:{port}: {e.strerror or e}") from None
