"""The ``warpmoth`` command group, its one error style and exit codes, and the helpers the command modules share.

Exit codes (every command): 0 success; 1 ``scan --verify --check-only`` found damage; 2 an error (a bad value, a
missing file or dependency, a click usage error), printed as one line ``warpmoth: error: ...``; 3 ``run``: an
instance diverged or gave an implausible result (outputs written; ``--allow-diverged`` gives 0); 130 interrupted by
Ctrl-C (``run`` and ``optimize``: the same command resumes).

Output folders: an explicit --out holding a finished result is never replaced silently: ``run``, ``trim`` and
``optimize`` refuse it, naming --force (an unfinished one is resumed: run's checkpoints, optimize's iterates); ``scan``
never rewrites a store: on a finished one of the same spec it checks it and computes nothing, one of another spec is
refused, and --force discards the store and scans anew.

This module imports neither warp nor a simulating module: the commands import those inside their functions, so that
``scene list``, ``scene show``, ``scan-export``, ``scan-plot`` and ``--version`` start without warp."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click

from warpmoth import __version__
from warpmoth.core.errors import SceneError, WarpmothError
from warpmoth.core.scene import load_scene, parse_override
from warpmoth.core.warp_init import CUDA_DRIVER_WARNING, init_warp_quietly  # noqa: F401  (used by the commands)

EXIT_OK, EXIT_DAMAGE, EXIT_ERROR, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
FIELD_CHOICES = ["torsion", "bending_n", "bending_a", "aero_normal"]  # warpmoth.viz.animate.FIELDS (not imported)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", "-V", prog_name="warpmoth", message="%(prog)s %(version)s")
def cli():
    """warpmoth: batched hybrid dynamics of a flapping-wing MAV with soft wings (Belkhiri et al. 2012).

    Exit codes: 0 ok; 1 scan --verify --check-only found damage; 2 error (one line 'warpmoth: error: ...');
    3 run: an instance diverged or is implausible (--allow-diverged: 0); 130 Ctrl-C (run, optimize: the same
    command resumes)."""


class Interrupted(Exception):
    """Ctrl-C during a run or an optimisation (its checkpoint / iterates stay: the same command resumes)."""


class Diverged(Exception):
    """``run``: instances diverged or gave implausible results (exit code 3 unless --allow-diverged)."""


def scene_of(scene: str, sets: tuple[str, ...]):
    """The scene ``scene`` (built-in name or .toml path) with the --set KEY=VALUE overrides."""
    overrides = dict(parse_override(s) for s in sets)
    return load_scene(scene, overrides)


def force_option(what: str):
    return click.option("--force", is_flag=True, help=f"replace a finished {what} in an explicit --out (refused "
                        "otherwise, naming this option)")  # fmt: skip


def vary_batch(varies: tuple[str, ...], batch: int | None, what: str = "--batch") -> tuple[tuple[str, ...], int]:
    """--vary values and the batch they imply: KEY=LO:HI:COUNT is KEY=LO:HI over COUNT instances (the batch is COUNT
    unless --batch says otherwise, then they must agree); KEY=LO:HI needs a batch > 1 (one instance at LO is never
    what was meant)."""
    out, counts = [], []
    for v in varies:
        key, eq, raw = v.partition("=")
        parts = raw.split(":")
        if eq and len(parts) == 3 and not raw.strip().endswith(".npy"):
            try:
                n = int(parts[2])
            except ValueError:
                raise SceneError(f"--vary {v!r}: COUNT of KEY=LO:HI:COUNT must be an integer >= 1") from None
            if n < 1:
                raise SceneError(f"--vary {v!r}: COUNT of KEY=LO:HI:COUNT must be an integer >= 1")
            counts.append((v, n))
            v = f"{key}={parts[0]}:{parts[1]}"
        out.append(v)
    if counts:
        n = counts[0][1]
        for v, c in counts:
            if c != n:
                raise SceneError(f"--vary {v!r}: COUNT {c} differs from {counts[0][0]!r}'s {n}")
        if batch is not None and batch != n:
            raise SceneError(f"--vary {counts[0][0]!r}: COUNT {n} differs from {what} {batch}")
        batch = n
    batch = 1 if batch is None else batch
    if batch == 1:
        for v in out:
            raw = v.partition("=")[2]
            if len(raw.split(":")) == 2 and not raw.strip().endswith(".npy"):
                raise SceneError(f"--vary {v!r} over one instance would run only LO: give {what} N, or "
                                 "KEY=LO:HI:COUNT")  # fmt: skip
    return tuple(out), batch


def fresh_default_out(out):
    """--out: the given folder; by default ``out``, or the first of out-1, out-2, ... that does not hold a finished
    result (summary.json without a checkpoint to resume), so that an earlier result is never overwritten silently."""
    if out is not None:
        return Path(out), None
    base = Path("out")

    def finished(p: Path) -> bool:
        return (p / "summary.json").exists() and not (p / "checkpoint").exists()

    cand, k = base, 0
    while finished(cand):
        k += 1
        cand = Path(f"out-{k}")
    return cand, (f"out/ holds an earlier result: writing to {cand}/" if k else None)


def echo_err(msg: str):
    click.echo(msg, err=True)


def elapsed(t0: float) -> str:
    return f"{time.perf_counter() - t0:.1f} s"


def main(argv=None):
    """The entry point (``warpmoth``): runs the group, turns every named error, click usage error, missing optional
    dependency and environment failure into one line ``warpmoth: error: ...`` and an exit code (module doc)."""
    try:
        rc = cli.main(args=argv, prog_name="warpmoth", standalone_mode=False)
        return EXIT_OK if rc is None else rc
    except WarpmothError as e:  # every named error: scene, spec, store, checkpoint, device, resources, output exists
        return fail(str(e))
    except Interrupted as e:
        print(f"warpmoth: {e}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Diverged as e:
        return fail(str(e), EXIT_DIVERGED)
    except ImportError as e:  # a missing optional dependency (errors.require names the pip line)
        return fail(str(e).removeprefix("warpmoth: "))
    except click.exceptions.UsageError as e:  # bad option, bad value, missing argument: the same style, code 2
        cmd = e.ctx.command_path if e.ctx is not None else "warpmoth"
        return fail(f"{e.format_message()} (see '{cmd} --help')")
    except click.exceptions.ClickException as e:
        return fail(e.format_message())
    except click.exceptions.Abort:  # pragma: no cover
        return 1
    except MemoryError as e:  # what the up-front estimates did not foresee
        return fail(f"out of memory ({e or 'MemoryError'}): use a smaller batch, fewer periods or records")
    except OSError as e:  # the environment: full disk, I/O error, permissions changed mid-run
        where = f" '{e.filename}'" if getattr(e, "filename", None) else ""
        return fail(f"{e.strerror or e}{where}")


def fail(msg: str, code: int = EXIT_ERROR) -> int:
    """Print ``warpmoth: error: MSG`` on one line (a multi-line message is joined) and return ``code`` (2)."""
    one = " / ".join(line.strip() for line in str(msg).splitlines() if line.strip()) or "unknown error"
    print(f"warpmoth: error: {one}", file=sys.stderr)
    return code
