"""``warpmoth trim``, ``optimize`` and ``passive-study``: thin click layers over :mod:`warpmoth.analysis`."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from warpmoth.cli.main import Interrupted, cli, force_option, init_warp_quietly, scene_of, vary_batch
from warpmoth.core.scene import SceneError


@cli.command()
@click.argument("scene_name", default="hawkmoth")
@click.option("--vary", "vary", required=True, metavar="KEY,KEY,...", help="per-instance scene keys to solve for")
@click.option(
    "--out", "out", required=True, type=click.Path(), help="folder for trim.json and the trimmed scene(s)"
)
@click.option(
    "--balance",
    default=None,
    metavar="C,C,...",
    help="residual components to zero, of fx,fy,fz,mx,my,mz (default: the first len(--vary) of fz,my,fx,mx,fy,mz)",
)
@click.option(
    "--design",
    "design_vary",
    multiple=True,
    metavar="KEY=LO:HI|KEY=FILE.npy",
    help="a design parameter over --designs designs (repeatable), as run --vary (LO:HI:COUNT sets --designs)",
)
@click.option("--designs", default=None, type=int,
              help="number of designs trimmed at once [default: 1, or the COUNT of --design KEY=LO:HI:COUNT]")
@click.option("--bound", "bounds", multiple=True, metavar="KEY=LO:HI", help="bounds of a --vary key (repeatable)")
@click.option("--tol", default=1e-6, show_default=True, help="tolerance on |balanced residual|")
@click.option("--max-iter", default=30, show_default=True, help="Levenberg-Marquardt iterations at most")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE", help="override a scene value (repeatable)")
@click.option("--device", default="cpu", show_default=True, help="cpu, cuda or cuda:N")
@click.option(
    "--free",
    is_flag=True,
    help="free-flight trim (a periodic orbit per design, all designs in one batch) and its Floquet multipliers, "
    "in OUT/trim.json",
)
@force_option("trim (trim.json)")
def trim(scene_name, vary, out, balance, design_vary, designs, bounds, tol, max_iter, sets, device, free, force):
    """Trim SCENE tethered: values of the --vary keys for which the period-mean support wrench on the held moth
    vanishes (mean lift = weight, no mean moment about the centre of mass, ...; see warpmoth/trim.py).  Writes
    OUT/trim.json (values, residual, power at trim, status) and the trimmed scene OUT/trimmed.toml (one design)
    or OUT/design_<i>.toml, which `warpmoth run` accepts.  Each design's line names its --design values; with
    --free it says whether the orbit is stable (every Floquet multiplier |mu| <= 1) and which modes are not.  An
    explicit --out holding a trim.json is refused unless --force."""
    from warpmoth.analysis.trim import CLI_NAMES, check_trim_request  # imports warp: inside the command
    from warpmoth.core.scene import parse_vary

    sc = scene_of(scene_name, sets)
    keys = tuple(k.strip() for k in vary.split(",") if k.strip())
    bal = tuple(c.strip() for c in balance.split(",")) if balance else None
    if designs is not None and designs < 1:
        raise SceneError(f"--designs = {designs}: must be >= 1")
    design_vary, designs = vary_batch(design_vary, designs, "--designs")
    dv = dict(parse_vary(v, designs) for v in design_vary)
    bd = {}
    for b in bounds:
        k, _, r = b.partition("=")
        try:
            lo, hi = (float(x) for x in r.split(":"))
        except ValueError:
            raise SceneError(f"--bound {b!r}: must be KEY=LO:HI") from None
        if k.strip() in bd:
            raise SceneError(f"--bound {b!r}: a second --bound for '{k.strip()}' (one per key)")
        bd[k.strip()] = (lo, hi)
    # everything the trim would refuse or get wrong, before Warp starts or anything is simulated
    if free:
        check_trim_request(sc, keys, None, None, tol, max_iter, dv, CLI_NAMES)
    else:
        check_trim_request(sc, keys, bal, bd, tol, max_iter, dv, CLI_NAMES)
    init_warp_quietly(device)
    from warpmoth.jobs import trim_job

    job = trim_job(sc, keys, out, designs=dv, n_designs=designs, balance=bal, bounds=bd, tol=tol, max_iter=max_iter,
                   device=device, free=free, force=force)  # fmt: skip
    n = len(job.designs)
    for d, st in enumerate(job.designs):
        vals = ", ".join(f"{k} = {v:.6g}" for k, v in st["values"].items())
        if free:
            mods = ", ".join(f"{m['modulus']:.4g}" for m in st["floquet"]["modes"])
            click.echo(f"{design_head(dv, d, n)}{st['status']}: {vals}; |residual| = {st['residual_norm']:.2e}; "
                       f"|multipliers| = {mods}")  # fmt: skip
            click.echo(f"  {stability_words(st['floquet']['modes'])}")
        else:
            line = design_head(dv, d, n, always=True).rstrip(": ") + f": {st['status']}"
            line += f" ({st['reason']})" if st["reason"] else ""
            res = " ".join(f"{c}={v:+.2e}" for c, v in st["residual"].items())
            click.echo(f"{line}: {vals}; P = {st['mean_mechanical_power_W']:.4g} W; {res}")
    click.echo(f"wrote {Path(out) / 'trim.json'} and {n} trimmed scene(s)")


def design_head(dv: dict, d: int, n: int, always: bool = False) -> str:
    """'design d (KEY = value, ...): ' -- the design's own --design values, so each line says which design it is."""
    if n == 1 and not always:
        return ""
    vals = ", ".join(f"{k} = {float(np.broadcast_to(v, (n,))[d]):.6g}" for k, v in dv.items())
    return f"design {d}" + (f" ({vals})" if vals else "") + ": "


def stability_words(modes: list[dict], tol: float = 1e-6) -> str:
    """The Floquet verdict in words: stable when every multiplier has |mu| <= 1 + tol (neutral ones, |mu| = 1 within
    tol, are the position and heading), else unstable, naming each growing mode (|mu|, dominant coordinates)."""
    grow = [m for m in modes if m["modulus"] > 1 + tol]
    neutral = sum(abs(m["modulus"] - 1) <= tol for m in modes)
    if not grow:
        largest = max((m["modulus"] for m in modes if abs(m["modulus"] - 1) > tol), default=float("nan"))
        return (f"the orbit is stable: every Floquet multiplier has |mu| <= 1 ({neutral} neutral, |mu| = 1: "
                f"position and heading; largest other |mu| = {largest:.4g})")  # fmt: skip
    parts = [f"|mu| = {m['modulus']:.4g} ({', '.join(m['dominant']) or 'mixed'})" for m in grow]
    return (f"the orbit is unstable: {len(grow)} mode(s) grow each period: " + "; ".join(parts))


@cli.command()
@click.argument("spec_path", metavar="SPEC.toml", type=click.Path())
@click.option("--out", "out", required=True, type=click.Path(), help="folder for the results")
@click.option("--device", default=None, help="cpu, cuda or cuda:N (default: the spec's)")
@click.option("--grid", default=0, show_default=True, help="also a grid scan of this many levels per variable")
@click.option(
    "--cma",
    "cma_sims",
    default=0,
    show_default=True,
    help="also the gradient-free CMA-ES baseline with at most this many design simulations (needs cma)",
)
@click.option("--workers", default=None, type=int,
              help="CPU worker processes for each batched evaluation (default: the spec's, else one per core when "
                   "the run is large enough to gain; results are bitwise the same)")  # fmt: skip
@force_option("optimisation (optimize.json), or an unfinished one of another spec,")
def optimize(spec_path, out, device, grid, cma_sims, force, workers):
    """Maximise or minimise a period-mean metric under bounds and metric constraints from many starts at once
    (one batch), with scipy SLSQP / trust-constr on the batched gradients (warpmoth/optimize.py).  Writes
    OUT/optimize.json, OUT/best.toml (a scene `warpmoth run` accepts), OUT/iterates.npz, OUT/convergence.png.

    The three are rewritten after every batched evaluation (optimize.json says "running" and the best feasible
    design so far); the same command on an unfinished OUT resumes (the stored evaluations are replayed without
    simulating).  Ctrl-C says how many evaluations are kept and exits with code 130.  An explicit --out holding a
    finished optimisation is refused unless --force."""
    from warpmoth.core.fileio import atomic_write_text, dumps_strict
    from warpmoth.analysis.optimize import OptimizeInterrupted, OptimizeSpec, cma_best, grid_best, run_optimize

    from warpmoth.jobs import check_device

    spec = OptimizeSpec.from_toml(spec_path)
    if device:
        spec.device = device
    spec.check_grid(grid)  # the references after the optimisation: checked before it
    spec.check_cma(cma_sims)
    init_warp_quietly(spec.device)
    check_device(spec.device)
    try:
        doc = run_optimize(spec, out, progress=True, force=force, log=lambda m: click.echo(m, err=True),
                           workers=workers)
    except OptimizeInterrupted as e:
        raise Interrupted(str(e)) from None
    b = doc["best"]
    m = doc["objective"]["metric"]
    vals = ", ".join(f"{k} = {v:.6g}" for k, v in b["design"].items())
    click.echo(f"best: {vals}; {m} {b['metrics_before'][m]:.6g} -> {b['metrics_after'][m]:.6g}")
    n, sims, wall = doc["batched_evaluations"], doc["design_simulations"], doc["wall_time_s"]
    click.echo(f"{n} batched evaluations of {doc['starts']} starts ({sims} runs with gradients), {wall:.1f} s")
    if grid:
        g = grid_best(spec, grid)
        doc["grid"] = g
        atomic_write_text(Path(out) / "optimize.json", dumps_strict(doc, indent=2) + "\n")
        click.echo(f"grid of {g['design_simulations']} designs: best {m} = {g['best_value']}")
    if cma_sims:
        target = b["metrics_after"][m]
        # 1 % worse than the optimum (above it when minimising)
        c = cma_best(spec, cma_sims, targets={"gradient optimum + 1%": target + spec.sign * 0.01 * abs(target)})
        doc["cma"] = c
        atomic_write_text(Path(out) / "optimize.json", dumps_strict(doc, indent=2) + "\n")
        n1 = c["reach"]["gradient optimum + 1%"]["design_simulations"]
        click.echo(
            f"CMA-ES, {c['design_simulations']} designs: best {m} = {c['best_value']}; within 1% of the gradient "
            f"optimum after {n1 if n1 is not None else 'never'} design simulations"
        )
    click.echo(f"wrote {Path(out) / 'optimize.json'} and {Path(out) / 'best.toml'}")


@cli.command("passive-study")
@click.option("--out", "out", default="passive", show_default=True, type=click.Path(file_okay=False),
              help="output folder")  # fmt: skip
@click.option("--periods", default=4.0, show_default=True, help="flapping periods per run (the last is analysed)")
@click.option("--nodes", default=32, show_default=True, help="cross-sections per wing")
@click.option("--device", default="cpu", show_default=True, help="cpu, cuda or cuda:N")
@click.option(
    "--format", "fmt", default="png", show_default=True, type=click.Choice(["png", "pdf", "svg"]), help="file type"
)
def passive_study(out, periods, nodes, device, fmt):
    """The passive-wing study (docs/passive.md): hawkmoth-passive beside the imposed hawkmoth
    (twist along the span, tip deflection, lift, power, peak torque), air vs 15 % density vs vacuum, and a
    stiffness scan (GJ x EI, one batch) for lift per power; writes passive.json and three figures."""
    from warpmoth.analysis.passive_study import write_study

    init_warp_quietly(device)

    if not (periods > 1):
        raise SceneError(f"--periods = {periods}: must be > 1 (the last whole period is analysed)")
    study, paths = write_study(out, periods=periods, device=device, nodes=nodes, fmt=fmt)
    p, i = study["passive"], study["imposed"]
    click.echo(
        f"tip twist amplitude: passive {p['tip_twist_amplitude_deg']:.1f} deg, imposed "
        f"{i['tip_twist_amplitude_deg']:.1f} deg; mean lift {p['mean_lift_N'][0]:.4g} vs "
        f"{i['mean_lift_N'][0]:.4g} N"
    )
    click.echo(f"{Path(out) / 'passive.json'}")
    for path in paths:
        click.echo(f"{path}")
