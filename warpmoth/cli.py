"""Command line: ``warpmoth run``, ``warpmoth scene show``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

try:
    import click
except ImportError:  # pragma: no cover
    click = None

from .scene import SceneError, load_scene, parse_override


def _scene(scene: str, sets: tuple[str, ...]):
    overrides = dict(parse_override(s) for s in sets)
    return load_scene(scene, overrides)


if click is not None:

    @click.group(context_settings={"help_option_names": ["-h", "--help"]})
    def cli():
        """warpmoth: batched hybrid dynamics of a flapping-wing MAV with soft wings (Belkhiri et al. 2012)."""

    @cli.group()
    def scene():
        """Inspect scenes."""

    @scene.command("show")
    @click.argument("scene_name", default="hawkmoth")
    @click.option("--set", "sets", multiple=True, metavar="KEY=VALUE", help="override a scene value (repeatable)")
    def scene_show(scene_name, sets):
        """Print the resolved scene (defaults and overrides applied) as TOML."""
        click.echo(_scene(scene_name, sets).to_toml(), nl=False)

    @cli.command()
    @click.argument("scene_name", default="hawkmoth")
    @click.option("--periods", default=5.0, show_default=True, help="flapping periods to simulate")
    @click.option("--batch", default=1, show_default=True, help="instances simulated at once")
    @click.option("--device", default="cpu", show_default=True, help="cpu, cuda or cuda:N")
    @click.option("--out", "out", default="out", show_default=True, type=click.Path(file_okay=False), help="output folder")
    @click.option("--record-every", default=1, show_default=True, help="record every k-th step")
    @click.option("--snapshots", default=0, show_default=True, help="number of internal-wrench (Lambda) snapshots")
    @click.option("--set", "sets", multiple=True, metavar="KEY=VALUE", help="override a scene value (repeatable)")
    @click.option("--quiet", is_flag=True, help="no progress bar")
    def run(scene_name, periods, batch, device, out, record_every, snapshots, sets, quiet):
        """Simulate SCENE and write OUT/summary.json and OUT/trajectory.npz."""
        from .simulator import Simulator

        sc = _scene(scene_name, sets)
        sim = Simulator(sc, batch=batch, device=device)
        res = sim.run(periods=periods, record_every=record_every, snapshots=snapshots or None, progress=not quiet)
        outdir = Path(out)
        outdir.mkdir(parents=True, exist_ok=True)
        res.save_npz(outdir / "trajectory.npz")
        summary = {"scene": sc.name, "source": sc.source, "device": device, "batch": batch, "periods": periods,
                   "precision": sc["numerics.precision"], "nodes": sc["numerics.nodes"],
                   "steps_per_period": sc["numerics.steps_per_period"], **res.summary(),
                   "units": {"time": "s", "length": "m", "torque": "N m", "momentum": "kg m/s, kg m^2/s", "mass": "kg"}}
        (outdir / "summary.json").write_text(json.dumps(summary, indent=2))
        click.echo(f"wrote {outdir / 'summary.json'} and {outdir / 'trajectory.npz'} "
                   f"({res.time.shape[0]} records x {batch} instances, {res.wall_time:.2f} s)")


def main(argv=None):
    if click is None:  # pragma: no cover
        print("warpmoth: the command line needs click and tqdm: pip install 'warpmoth[cli]'", file=sys.stderr)
        return 2
    try:
        return cli.main(args=argv, prog_name="warpmoth", standalone_mode=False)
    except SceneError as e:
        print(f"warpmoth: error: {e}", file=sys.stderr)
        return 2
    except click.exceptions.ClickException as e:
        e.show()
        return e.exit_code
    except click.exceptions.Abort:  # pragma: no cover
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
