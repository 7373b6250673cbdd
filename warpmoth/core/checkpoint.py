"""Append-only checkpoints of a run, bound to the run's fingerprint, verified on load.

A checkpoint is a folder: ``meta.json`` (format, the run's fingerprint, and per chunk its file name and the sha256
of its bytes) and one ``chunk_<k>.npz`` per chunk with the records of that chunk, the thorax state after it, the
record index and step reached and the running peak of the internal torques.  Each chunk file is written once, to an
unpredictable temporary name in the folder, fsynced, then renamed; ``meta.json`` (small: one line per chunk) is
rewritten the same way after it.  So the bytes written per chunk do not grow with the history, a kill at any moment
leaves the last complete chunk, and a file changed after writing (a forged or damaged chunk) fails its checksum.

Re-forging (a chunk rewritten with its checksum recomputed in the index) is outside what the checksums protect, but
such a chunk never reaches numpy or Warp unchecked: given the run's :class:`ChunkLayout` (:func:`run_layout`),
:meth:`RunCheckpoint.load` refuses, naming the chunk and the array, an index entry that is not a chunk file of this
folder, a file that is not a numeric npz (no object arrays), a missing or unknown array, a shape, dtype or record count
other than this run writes, and a ``step`` / ``next_record`` that does not continue the previous chunk within the
run.

Under ``aerodynamics.model = "uvlm"`` every chunk also holds the vortex lattice's state after it
(:meth:`~warpmoth.core.aero_coupling.AeroCoupling.state_dict`, arrays ``uvlm:<entry>``, among them ``uvlm:version``):
its entries are fixed arrays of the layout (``run_layout(..., lattice=...)``), so a chunk without them (written before
uvlm runs could resume) or with another shape or dtype is refused by name, and the coupling checks the version and
the bookkeeping of the last chunk's when it loads them (``AeroCoupling.load_state_dict``)."""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpmoth.core.errors import CheckpointError
from warpmoth.core.fileio import atomic_write
from warpmoth.core.quantities import COMPONENTS, QUANTITIES

FORMAT = "warpmoth-checkpoint-1"
CHUNK_NAME = re.compile(r"chunk_[0-9]{6}\.npz")
SHA256 = re.compile(r"[0-9a-f]{64}")
NUMERIC_KINDS = "biuf"  # bool, signed and unsigned integers, floats
LATTICE = "uvlm:"  # the prefix of the vortex lattice's arrays in a chunk (uvlm runs)


@dataclass
class ChunkLayout:
    """What every chunk of a run holds (:func:`run_layout`): ``fixed`` arrays (the state and metric sums after the
    chunk: name -> (shape, dtype)), record arrays (name -> (shape of one record, with None for a size only required to
    be the same in every chunk; "time" or "snapshot": one entry per record or per snapshot record)), the record steps
    and the snapshot record indices of the run."""

    fixed: dict[str, tuple[tuple[int, ...], np.dtype]]
    records: dict[str, tuple[tuple[int | None, ...], str]]
    record_steps: list[int]
    snapshots: set[int]


def run_layout(record_lists, record_steps, snapshots, state: dict, sums: dict, sizes: dict[str, int],
               lattice: dict | None = None) -> ChunkLayout:  # fmt: skip
    """The layout of a run's chunks: ``record_lists`` the names the recorder keeps (``Recorder.lists``), their
    per-record shapes from their dimensions (:data:`warpmoth.core.quantities.QUANTITIES`) with ``sizes`` (instance,
    node_instance, node, mode) and the component sizes (:data:`~warpmoth.core.quantities.COMPONENTS`); ``state`` and
    ``sums`` the host arrays of this run's state and metric sums (the shapes and dtypes a chunk must have);
    ``lattice`` (uvlm runs) this run's AeroCoupling.state_dict (the ``uvlm:`` arrays every chunk must have)."""
    known = {**{k: len(v) for k, v in COMPONENTS.items()}, **sizes}
    records = {}
    for name in record_lists:
        dims = QUANTITIES[name].dims
        per, entry = (dims[0], dims[1:]) if dims[0] in ("time", "snapshot") else ("time", dims)  # total_mass
        records[f"rec:{name}"] = (tuple(known.get(d) for d in entry), per)
    fixed = {f"state:{k}": (v.shape, v.dtype) for k, v in state.items()}
    fixed.update({f"sums:{k}": (v.shape, v.dtype) for k, v in sums.items()})
    fixed.update({f"{LATTICE}{k}": (v.shape, v.dtype) for k, v in (lattice or {}).items()})
    return ChunkLayout(fixed, records, [int(x) for x in record_steps], {int(x) for x in snapshots})


def _scalar_int(arrays: dict, name: str, refuse) -> int:
    v = arrays[name]
    if v.shape != ():
        refuse(f"'{name}' has shape {v.shape}, not a scalar")
    if v.dtype.kind not in "iu":
        value = f" (value {v.item():.10g})" if v.dtype.kind == "f" else ""
        refuse(f"'{name}' has dtype {v.dtype}, not an integer{value}")
    return int(v)


def check_chunks(where: str, files: list[str], chunks: list[dict[str, np.ndarray]], layout: ChunkLayout):
    """Refuse (CheckpointError, corrupt) chunks that are not what this run writes (module doc)."""
    T = len(layout.record_steps)
    expected = set(layout.fixed) | set(layout.records) | {"step", "next_record"}
    trailing: dict[str, tuple] = {}
    dtypes: dict[str, np.dtype] = {}
    done = 0
    for file, arrays in zip(files, chunks):

        def refuse(what, file=file):
            raise CheckpointError(f"checkpoint '{where}': chunk {file}: {what}; not what this run writes (re-forged or "
                                  "damaged): remove it (CLI: --restart)", corrupt=True)  # fmt: skip

        unknown = sorted(set(arrays) - expected)
        if unknown:
            refuse(f"unknown array(s) {unknown}")
        for name, v in arrays.items():
            if v.dtype.kind not in NUMERIC_KINDS:
                refuse(f"'{name}' has dtype {v.dtype} (not a numeric type)")
        missing = sorted(k for k in set(layout.fixed) | {"step", "next_record"} if k not in arrays)
        lattice = [k for k in layout.fixed if k.startswith(LATTICE)]
        if lattice and all(k in missing for k in lattice):
            refuse("holds no vortex-lattice state (no 'uvlm:' arrays, which aerodynamics.model = 'uvlm' needs to "
                   "resume: a checkpoint written before uvlm runs could resume)")  # fmt: skip
        if missing:
            refuse(f"lacks the array(s) {missing}")
        for name, (shape, dtype) in layout.fixed.items():
            v = arrays[name]
            if v.shape != tuple(shape):
                refuse(f"'{name}' has shape {v.shape}, this run's is {tuple(shape)}")
            if v.dtype != dtype:
                refuse(f"'{name}' has dtype {v.dtype}, this run's is {np.dtype(dtype)}")
        nxt = _scalar_int(arrays, "next_record", refuse)
        if not done < nxt <= T:
            refuse(f"'next_record' = {nxt}: must be in [{done + 1}, {T}] (after the previous chunk's {done}, within "
                   f"the run's {T} records)")  # fmt: skip
        step = _scalar_int(arrays, "step", refuse)
        if step != layout.record_steps[nxt - 1]:
            refuse(f"'step' = {step}: record {nxt - 1} is at step {layout.record_steps[nxt - 1]}")
        counts = {"time": nxt - done, "snapshot": sum(1 for i in layout.snapshots if done <= i < nxt)}
        for name, (entry, per) in layout.records.items():
            n = counts[per]
            if name not in arrays:
                if n:
                    refuse(f"lacks the array(s) ['{name}']")
                continue
            v = arrays[name]
            if v.ndim != 1 + len(entry) or v.shape[0] != n:
                if v.ndim >= 1 and v.ndim == 1 + len(entry):
                    refuse(f"'{name}' holds {v.shape[0]} {per} records, the chunk's records {done}..{nxt - 1} have {n}")
                refuse(f"'{name}' has shape {v.shape}, not ({n}, ...) with {len(entry)} more dimensions")
            want = tuple(trailing.get(name, v.shape[1:])[j] if e is None else e for j, e in enumerate(entry))
            if v.shape[1:] != want:
                refuse(f"'{name}' has shape {v.shape}, this run's records have ({n}, {', '.join(map(str, want))})")
            if name in dtypes and v.dtype != dtypes[name]:
                refuse(f"'{name}' has dtype {v.dtype}, the previous chunks' is {dtypes[name]}")
            trailing[name], dtypes[name] = v.shape[1:], v.dtype
        done = nxt


def write_atomic(path: Path, data: bytes):
    """Write bytes atomically (warpmoth.core.fileio.atomic_write: unpredictable temporary name, fsync, rename, no
    symlinks)."""
    atomic_write(path, lambda f: f.write(data), what="checkpoint file")


def short(x) -> str:
    r = repr(x)
    return r if len(r) <= 60 else r[:57] + "..."


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


class RunCheckpoint:
    """The checkpoint folder of one run (``key`` = the run's fingerprint)."""

    def __init__(self, path, key: str):
        self.path = Path(path)
        self.key = key
        self.chunks: list[dict] = []
        self.bytes_written: list[int] = []  # per append (chunk + index), for the I/O test

    @property
    def meta_path(self) -> Path:
        return self.path / "meta.json"

    def exists(self) -> bool:
        return self.meta_path.exists()

    def load(self, layout: ChunkLayout | None = None) -> list[dict[str, np.ndarray]]:  # noqa: C901
        """The chunks of an existing checkpoint, in order, each verified (checksum; with ``layout``, the arrays,
        shapes, dtypes and record counts of this run: :func:`check_chunks`); raises CheckpointError naming what is
        wrong (another run's checkpoint, a damaged or re-forged index or chunk) so the caller can say how to
        restart."""
        try:
            meta = json.loads(self.meta_path.read_text())
            assert meta["format"] == FORMAT and isinstance(meta["chunks"], list)
            assert all(isinstance(c, dict) for c in meta["chunks"])
        except Exception:
            raise CheckpointError(
                f"checkpoint '{self.path}': its index meta.json is damaged or not a warpmoth checkpoint", corrupt=True
            ) from None
        if meta.get("key") != self.key:
            raise CheckpointError(
                f"checkpoint '{self.path}' belongs to a different run (scene, batch, parameters, "
                "periods or recording differ): remove it (CLI: --restart) or use another output "
                "folder",
                corrupt=False,
            )
        out, seen = [], set()
        for c in meta["chunks"]:
            name = c.get("file") if isinstance(c, dict) else None
            if not (isinstance(name, str) and CHUNK_NAME.fullmatch(name)) or name in seen:
                raise CheckpointError(
                    f"checkpoint '{self.path}': its index names {short(name)} (not a chunk file name of this folder, "
                    "or twice): damaged or re-forged", corrupt=True
                )
            seen.add(name)
            if not (isinstance(c.get("sha256"), str) and SHA256.fullmatch(c["sha256"])):
                raise CheckpointError(f"checkpoint '{self.path}': chunk {name} has no valid checksum in the index",
                                      corrupt=True)  # fmt: skip
            f = self.path / name
            try:
                if f.is_symlink():
                    raise OSError
                data = f.read_bytes()
            except OSError:
                raise CheckpointError(f"checkpoint '{self.path}': chunk {name} is missing", corrupt=True) from None
            if hashlib.sha256(data).hexdigest() != c["sha256"]:
                raise CheckpointError(
                    f"checkpoint '{self.path}': chunk {name} does not match its checksum "
                    "(damaged or changed after writing)",
                    corrupt=True,
                )
            try:
                with np.load(io.BytesIO(data), allow_pickle=False) as d:
                    out.append({k: d[k] for k in d.files})
            except ValueError as e:
                what = "holds an object array" if "allow_pickle" in str(e) else f"is not a readable npz file ({e})"
                raise CheckpointError(f"checkpoint '{self.path}': chunk {name} {what}: damaged or re-forged",
                                      corrupt=True) from None  # fmt: skip
            except (OSError, EOFError, zipfile.BadZipFile, KeyError) as e:
                raise CheckpointError(f"checkpoint '{self.path}': chunk {name} is not a readable npz file ({e}): "
                                      "damaged or re-forged", corrupt=True) from None  # fmt: skip
        if layout is not None:
            check_chunks(str(self.path), [c["file"] for c in meta["chunks"]], out, layout)
        self.chunks = meta["chunks"]
        return out

    def append(self, arrays: dict[str, np.ndarray]):
        """Write one more chunk (atomically) and its entry in the index."""
        if self.path.is_symlink():
            raise CheckpointError(f"checkpoint '{self.path}' is a symbolic link: refusing to write through it")
        self.path.mkdir(parents=True, exist_ok=True)
        name = f"chunk_{len(self.chunks):06d}.npz"
        data = _npz_bytes(arrays)
        write_atomic(self.path / name, data)
        self.chunks.append({"file": name, "sha256": hashlib.sha256(data).hexdigest()})
        meta = json.dumps({"format": FORMAT, "key": self.key, "chunks": self.chunks}).encode()
        write_atomic(self.meta_path, meta)
        self.bytes_written.append(len(data) + len(meta))

    def remove(self):
        """Delete the checkpoint: its index, chunk files and the temporaries of a write killed half-way
        (warpmoth.core.fileio.atomic_write: ``.<name>.<random>.tmp``) -- whatever run they belong to, and nothing
        else; the folder itself goes when that leaves it empty."""
        self.chunks = []
        if not self.path.is_dir():
            return
        for pattern in ("meta.json", "chunk_*.npz", ".chunk_*.npz.*.tmp", ".meta.json.*.tmp"):
            for f in self.path.glob(pattern):
                f.unlink()
        try:
            self.path.rmdir()
        except OSError:  # something else is in the folder: leave it
            pass

    def move_aside(self) -> Path:
        """Rename a damaged checkpoint out of the way (``<name>.bad-<time>``, never over an existing path) and return
        the new path."""
        stamp = time.strftime("%Y%m%d-%H%M%S")
        dest, k = self.path.with_name(f"{self.path.name}.bad-{stamp}"), 1
        while dest.exists() or dest.is_symlink():
            dest, k = self.path.with_name(f"{self.path.name}.bad-{stamp}-{k}"), k + 1
        os.replace(self.path, dest)
        self.chunks = []
        return dest
