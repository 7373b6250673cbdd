"""Design optimisation with the batched gradients: ``warpmoth optimize SPEC.toml --out DIR``.

A spec (TOML)::

    scene = "hawkmoth"                 # built-in name or a .toml path
    periods = 2                        # the metrics: period means of run_metrics over these periods
    starts = 8                         # independent starts, all in one batch
    seed = 0                           # starts: Latin hypercube in the bounds (the scene's design is start 0)
    method = "SLSQP"                   # or "trust-constr" (scipy.optimize.minimize)
    max_iter = 60
    tol = 1e-7
    device = "cpu"
    gradient = "adjoint"               # or "finite_difference" (required under uvlm; step: fd_step x box width)

    [set]                              # scene overrides
    "thorax.mode" = "tethered"

    [objective]
    metric = "mean_mechanical_power_W"
    sense = "minimize"                 # or "maximize"

    [variables]                        # per-instance scene keys (float keys) and their bounds
    "kinematics.flap.amplitude_deg" = [40.0, 80.0]

    [[constraints]]                    # metric >= min and/or metric <= max
    metric = "lift_to_weight"
    min = 1.0

Every start runs its own scipy optimiser (in a thread); the threads' requests for the metrics and gradients at their
points are collected and evaluated together as one batch (one forward pass and one backward pass per metric for all
starts, :class:`~warpmoth.core.gradients.GradientEngine`; with finite differences one forward pass of starts x (2 d + 1)
instances, :class:`~warpmoth.analysis.fd_gradients.FiniteDifferenceGradients`); a finished start keeps its slot.  The
variables are scaled to [0, 1] by their bounds, the objective and the constraints by their magnitude at the first
point.  Outputs: ``OUT/optimize.json`` (spec, best design, its metrics before/after, simulations used, per-start
results), ``OUT/best.toml`` (the best feasible design as a scene that ``warpmoth run`` accepts), ``OUT/iterates.npz``
(every batched evaluation: points, metrics, gradients, start index), ``OUT/convergence.png``.  ``workers = K`` (a spec
key, or run_optimize's argument): each evaluation split over K CPU worker processes, bitwise the same results
(:mod:`warpmoth.analysis.optimize_pool`; by default one per core where the run is large enough).

Progress is kept: after every batched evaluation ``iterates.npz``, ``optimize.json`` (``status = "running"``, the
evaluations so far, the best feasible design so far) and ``best.toml`` (that design) are rewritten atomically.  The
same call on that folder resumes: the optimisers are deterministic given the values they receive, so the stored
evaluations are replayed to them (each requested point must equal the stored one bitwise) without simulating, and the
run continues from the first evaluation not stored.  A folder holding a finished optimisation is refused unless
``force``; one of another spec too.
"""

from __future__ import annotations

import math
import threading
import time as _time
from pathlib import Path

import numpy as np

from warpmoth.analysis.optimize_spec import OptimizeSpec, OptimizeSpecError, cma_popsize, spec_fingerprint  # noqa: F401
from warpmoth.analysis.optimize_spec import feasible as _feasible


class OptimizeInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_optimize`; the evaluations so far are in OUT (the same call resumes)."""

    def __str__(self):
        return str(self.args[0]) if self.args else "interrupted"


def _stored_run(outdir: Path, spec: OptimizeSpec, force: bool):
    """The stored evaluations of an earlier, unfinished run of the same spec in ``outdir`` ({"U", "values", "grads",
    "active"}, None if none); a finished run or another spec's is refused unless ``force`` (then discarded)."""
    import json

    doc_path, it_path = outdir / "optimize.json", outdir / "iterates.npz"
    if not doc_path.exists():
        return None
    try:
        doc = json.loads(doc_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        doc = {}
    if force:
        return None
    if doc.get("status", "finished") == "finished":
        raise OptimizeSpecError(f"--out '{outdir}': holds a finished optimisation ({doc_path}); give another --out, "
                                "or --force to replace it")  # fmt: skip
    if doc.get("spec") != json.loads(json.dumps(spec_fingerprint(spec))):
        raise OptimizeSpecError(f"--out '{outdir}': holds the unfinished optimisation of another spec ({doc_path}); "
                                "give another --out, or --force to discard it")  # fmt: skip
    try:
        z = np.load(it_path, allow_pickle=False)
        metrics = [k[6:] for k in z.files if k.startswith("value:")]
        return {"U": z["U"], "active": z["active"], "values": {m: z[f"value:{m}"] for m in metrics},
                "grads": {m: z[f"grad:{m}"] for m in metrics}}  # fmt: skip
    except (OSError, ValueError, KeyError):
        return None  # unreadable: start over (nothing is lost that a rerun does not recompute)


class _Budget(Exception):
    """A start used its evaluations (``max_evaluations``)."""


class _BatchOracle:
    """Collects the requests of the per-start optimiser threads and evaluates them as one batch."""

    def __init__(self, n, evaluate, budget):
        self.n = n
        self.budget = budget
        self.used = [0] * n
        self.evaluate = evaluate
        self.cond = threading.Condition()
        self.pending: dict[int, np.ndarray] = {}
        self.results: dict[int, dict] = {}
        self.active = set(range(n))
        self.last = [None] * n
        self.cache: list = [None] * n
        self.error = None

    def request(self, i, u):
        c = self.cache[i]
        if c is not None and np.array_equal(c[0], u):
            return c[1]
        if self.used[i] >= self.budget:
            raise _Budget()
        self.used[i] += 1
        with self.cond:
            self.pending[i] = u.copy()
            self.cond.notify_all()
            while i not in self.results:
                if self.error is not None:
                    raise RuntimeError("evaluation failed") from self.error
                self.cond.wait()
            r = self.results.pop(i)
        self.cache[i] = (u.copy(), r)
        return r

    def done(self, i):
        with self.cond:
            self.active.discard(i)
            self.cond.notify_all()

    def serve(self):
        while True:
            with self.cond:
                while self.active and len(self.pending) < len(self.active):
                    self.cond.wait()
                if not self.active:
                    return
                batch = dict(self.pending)
                self.pending.clear()
            for i, u in batch.items():
                self.last[i] = u
            first = batch[next(iter(batch))]
            U = np.stack([self.last[i] if self.last[i] is not None else first for i in range(self.n)])
            try:
                out = self.evaluate(U, sorted(batch))
            except BaseException as e:  # wake the threads with the error
                with self.cond:
                    self.error = e
                    self.cond.notify_all()
                raise
            with self.cond:
                for i in batch:
                    self.results[i] = out[i]
                self.cond.notify_all()


def run_optimize(spec: OptimizeSpec, out, progress=True, force: bool = False, log=None, workers=None) -> dict:
    """Run the spec (module doc); returns the summary document written to OUT/optimize.json.  Resumes an unfinished
    run of the same spec in ``out``; ``force`` replaces a finished one (or another spec's).  Ctrl-C raises
    :class:`OptimizeInterrupted` naming the evaluations kept.  ``log``: one-line notes (default: none).  ``workers``:
    worker processes (default: the spec's ``workers``; automatic when that is unset, optimize_pool.default_workers)."""
    from scipy.optimize import minimize
    from scipy.stats import qmc

    from warpmoth.analysis.optimize_pool import check_workers, make_engine
    from warpmoth.core.fileio import make_output_folder

    spec.validate()  # an OptimizeSpec made or changed in code: refused before the folder or a simulator
    check_workers(workers, spec.device)
    workers = spec.workers if workers is None else workers
    log_note = log
    outdir = make_output_folder(Path(out), "--out")
    replay = _stored_run(outdir, spec, force)
    budget = spec.max_evaluations or 3 * spec.max_iter
    scene = spec.scene_obj()
    keys, lo, hi = spec.box()
    B, d = spec.starts, len(keys)
    u0 = qmc.LatinHypercube(d=d, seed=spec.seed).random(B) if B > 1 else np.zeros((1, d))
    u0[0] = spec.scene_point_unit(scene)  # start 0: the scene's own design (clipped to the bounds)
    objective = spec.objective["metric"]
    sign = spec.sign
    metrics = [objective] + [c["metric"] for c in spec.constraints if c["metric"] != objective]
    params_of = spec.from_unit

    # adjoint or finite differences (uvlm, or asked for: one batch of B (2d + 1) instances), here or on a pool
    eng = make_engine(spec, scene, params_of(u0)[0], metrics, workers, f"; {outdir} keeps the evaluations so far")
    log = {"U": [], "X": [], "values": {m: [] for m in metrics}, "grads": {m: [] for m in metrics}, "active": []}
    if replay is not None and (set(replay["values"]) != set(metrics) or replay["U"].shape[1:] != (B, d)):
        replay = None
    if replay is not None and log_note is not None:
        log_note(f"resuming from {len(replay['U'])} stored batched evaluations in {outdir}")
    if eng.workers > 1 and log_note is not None:
        log_note(f"each batched evaluation on {eng.workers} worker processes (workers = 1: in this process)")
    scale = {}
    n_eval = [0]
    running = [math.inf]
    t0 = _time.perf_counter()
    bar = None
    if progress:
        try:
            from tqdm import tqdm

            # batched evaluations (line searches included); the budget per start bounds them: the ETA is an upper one
            bar = tqdm(total=budget, unit="eval", desc=f"optimize (at most {budget} batched evaluations)")
        except ImportError:  # pragma: no cover
            bar = None

    stored = [replay]

    def evaluate(U, active):
        e, rp = n_eval[0], stored[0]
        if rp is not None and e < len(rp["U"]) and np.array_equal(rp["U"][e], U):
            vals = {m: rp["values"][m][e].copy() for m in metrics}  # replayed: what the run computed then
            grads = {m: rp["grads"][m][e].copy() for m in metrics}
        else:
            if rp is not None and e < len(rp["U"]) and log_note is not None:
                log_note(f"evaluation {e} requests another point than the stored one: recomputing from there")
            stored[0] = None
            eng.set_params(params_of(U)[0])
            G = eng.gradients(metrics, keys, periods=spec.periods)
            vals = {m: G[m].value.copy() for m in metrics}
            grads = {m: np.stack([G[m][k] for k in keys], axis=1) for m in metrics}
        n_eval[0] += 1
        log["U"].append(np.array(U, dtype=np.float64))
        log["X"].append(params_of(U)[1])
        log["active"].append(np.isin(np.arange(B), active))
        for m in metrics:
            log["values"][m].append(vals[m])
            log["grads"][m].append(grads[m])
        if not scale:
            for m in metrics:
                v = np.abs(vals[m][np.isfinite(vals[m])])
                scale[m] = float(np.median(v)) if v.size and np.median(v) > 0 else 1.0
        feas = _feasible(spec, vals)
        f = sign * vals[objective]
        if (feas & np.isin(np.arange(B), active)).any():
            running[0] = min(running[0], float(np.min(f[feas & np.isin(np.arange(B), active)])))
        _save_progress(outdir, spec, scene, keys, metrics, log, budget, B)
        if bar is not None:
            bar.set_postfix_str(f"best feasible {objective} = {sign * running[0]:.6g}")
            bar.update(1)
        out = {}
        for i in range(B):
            out[i] = {m: (float(vals[m][i]), grads[m][i] * (hi - lo)) for m in metrics}
        return out

    oracle = _BatchOracle(B, evaluate, budget)
    results = [None] * B

    def worker(i):
        try:

            def fun(u):
                r = oracle.request(i, u)
                v, g = r[objective]
                s = sign / scale[objective]
                return s * v, s * g

            cons = []
            for c in spec.constraints:
                m = c["metric"]
                for bound, sgn in (("min", 1.0), ("max", -1.0)):
                    if bound in c:
                        b = float(c[bound])

                        def cf(u, m=m, b=b, sgn=sgn):
                            return sgn * (oracle.request(i, u)[m][0] - b) / scale[m]

                        def cj(u, m=m, sgn=sgn):
                            return sgn * oracle.request(i, u)[m][1] / scale[m]

                        cons.append({"type": "ineq", "fun": cf, "jac": cj})
            opts = {"maxiter": spec.max_iter}
            if spec.method == "SLSQP":
                opts["ftol"] = spec.tol
            else:
                opts["gtol"] = spec.tol
                opts["xtol"] = spec.tol
            results[i] = minimize(
                fun, u0[i], jac=True, bounds=[(0.0, 1.0)] * d, constraints=cons, method=spec.method, options=opts
            )
        except _Budget:
            results[i] = RuntimeError(f"evaluation budget ({oracle.budget}) used")
        except Exception as e:  # noqa: BLE001 - reported per start
            results[i] = e
        finally:
            oracle.done(i)

    threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(B)]
    try:
        for t in threads:
            t.start()
        try:
            oracle.serve()
        finally:
            eng.close()  # the workers end (also after an error or Ctrl-C), before _finish's forward runs
        for t in threads:
            t.join()
        if bar is not None:
            bar.close()
        return _finish(spec, outdir, scene, keys, lo, hi, u0, metrics, log, results, n_eval[0], t0)
    except KeyboardInterrupt:
        with oracle.cond:  # wake the optimiser threads (they end with an error)
            oracle.error = oracle.error or RuntimeError("interrupted")
            oracle.cond.notify_all()
        if bar is not None:
            bar.close()
        raise OptimizeInterrupted(
            f"interrupted after {n_eval[0]} batched evaluations (of at most {budget}); {outdir} keeps them "
            "(iterates.npz, optimize.json, best.toml so far) — run the same command to resume"
        ) from None


def _best_so_far(spec, keys, metrics, log, B):
    """(evaluation, start, point X, value) of the best feasible evaluated design, or None."""
    X = np.stack(log["X"])  # [E, B, d]
    V = {m: np.stack(log["values"][m]) for m in metrics}
    feas = _feasible(spec, V) & np.stack(log["active"])
    f = spec.sign * V[spec.objective["metric"]]
    fe = np.where(feas & np.isfinite(f), f, np.inf)
    if not np.isfinite(fe).any():
        return None
    e, b = np.unravel_index(np.argmin(fe), fe.shape)
    return int(e), int(b), X[e, b], float(spec.sign * fe[e, b])


def _save_iterates(outdir, keys, metrics, log, feas=None):
    from warpmoth.core.fileio import atomic_savez

    X, A = np.stack(log["X"]), np.stack(log["active"])
    V = {m: np.stack(log["values"][m]) for m in metrics}
    extra = {} if feas is None else {"feasible": feas}
    atomic_savez(outdir / "iterates.npz", keys=np.array(keys), U=np.stack(log["U"]), X=X, active=A, **extra,
                 **{f"value:{m}": V[m] for m in metrics},
                 **{f"grad:{m}": np.stack(log["grads"][m]) for m in metrics})  # fmt: skip


def _save_progress(outdir, spec, scene, keys, metrics, log, budget, B):
    """After every batched evaluation: iterates.npz, then best.toml (the best feasible design so far), then
    optimize.json (status "running"), each atomically (a kill leaves the previous complete set or the new one)."""
    from warpmoth.core.fileio import atomic_write_text, dumps_strict

    _save_iterates(outdir, keys, metrics, log)
    best = _best_so_far(spec, keys, metrics, log, B)
    if best is not None:
        atomic_write_text(outdir / "best.toml", scene.with_overrides({k: float(v) for k, v in zip(keys, best[2])})
                          .to_toml())  # fmt: skip
    doc = {
        "status": "running",
        "spec": spec_fingerprint(spec),
        "objective": {"metric": spec.objective["metric"], "sense": spec.objective.get("sense", "minimize")},
        "batched_evaluations": len(log["X"]),
        "evaluation_budget": budget,
        "best_so_far": None if best is None else {
            "design": {k: float(v) for k, v in zip(keys, best[2])}, "value": best[3], "start": best[1],
            "evaluation": best[0], "scene": "best.toml"},
        "notes": "an unfinished optimisation: the same command resumes it (the stored evaluations are replayed)",
    }  # fmt: skip
    atomic_write_text(outdir / "optimize.json", dumps_strict(doc, indent=2) + "\n")


def _finish(spec, outdir, scene, keys, lo, hi, u0, metrics, log, results, n_evals, t0) -> dict:
    from warpmoth.core.fileio import atomic_write_text, dumps_strict
    from warpmoth.core.simulator import Simulator

    B = spec.starts
    objective, sign = spec.objective["metric"], spec.sign
    wall = _time.perf_counter() - t0
    # every evaluated point: the best feasible one
    X = np.stack(log["X"])  # [E, B, d]
    V = {m: np.stack(log["values"][m]) for m in metrics}  # [E, B]
    A = np.stack(log["active"])
    feas = _feasible(spec, V) & A
    f = sign * V[objective]
    fe = np.where(feas & np.isfinite(f), f, np.inf)
    if not np.isfinite(fe).any():
        raise OptimizeSpecError("no feasible design was found (loosen the constraints or widen the bounds)")
    e_best, b_best = np.unravel_index(np.argmin(fe), fe.shape)
    x_best = X[e_best, b_best]
    best_scene = scene.with_overrides({k: float(v) for k, v in zip(keys, x_best)})
    atomic_write_text(outdir / "best.toml", best_scene.to_toml())
    # before / after with the forward build (run_metrics): the scene's design and the best one
    before = Simulator(scene, batch=1, device=spec.device).run_metrics(periods=spec.periods)
    after = Simulator(best_scene, batch=1, device=spec.device).run_metrics(periods=spec.periods)
    from warpmoth.core.gradients import GRADIENT_METRICS

    per_start = []
    for i in range(B):
        r = results[i]
        ok = not isinstance(r, Exception)
        fi = np.where(feas[:, i], f[:, i], np.inf)
        j = int(np.argmin(fi))
        per_start.append(
            {
                "start": {k: float(v) for k, v in zip(keys, lo + u0[i] * (hi - lo))},
                "success": bool(ok and r.success),
                "message": str(r.message) if ok else f"error: {r}",
                "iterations": int(getattr(r, "nit", 0)) if ok else 0,
                "best_feasible": None if not np.isfinite(fi[j]) else float(sign * fi[j]),
                "best_design": {k: float(v) for k, v in zip(keys, X[j, i])},
            }
        )
    doc = {
        "objective": {"metric": objective, "sense": spec.objective.get("sense", "minimize")},
        "constraints": spec.constraints, "variables": spec.variables, "method": spec.method, "starts": B,
        "batched_evaluations": int(n_evals),
        "design_simulations": int(n_evals * B),  # runs of one design with its gradient
        "gradient": spec.gradient_method(scene),  # finite_difference: a design's run is 2 d + 1 forward instances
        "wall_time_s": wall,
        "best": {
            "design": {k: float(v) for k, v in zip(keys, x_best)},
            "start": int(b_best),
            "evaluation": int(e_best),
            "metrics_before": {m: float(before[m][0]) for m in GRADIENT_METRICS},
            "metrics_after": {m: float(after[m][0]) for m in GRADIENT_METRICS},
        },
        "per_start": per_start,
        "scene": "best.toml", "status": "finished", "spec": spec_fingerprint(spec),
        "evaluation_budget": spec.max_evaluations or 3 * spec.max_iter,
    }  # fmt: skip
    _save_iterates(outdir, keys, metrics, log, feas)
    _plot(outdir / "convergence.png", V[objective], feas, A, objective)
    atomic_write_text(outdir / "optimize.json", dumps_strict(doc, indent=2) + "\n")  # last: marks it finished
    return doc


def _plot(path, f, feas, active, metric):
    """Objective of every start against the batched evaluation (filled: feasible)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover
        return
    fig, ax = plt.subplots(figsize=(7, 4))
    E, B = f.shape
    for i in range(B):
        e = np.nonzero(active[:, i])[0]
        ax.plot(e, f[e, i], "-", lw=0.8, color=plt.cm.viridis(i / max(B - 1, 1)))
        ef = e[feas[e, i]]
        ax.plot(ef, f[ef, i], "o", ms=2.5, color=plt.cm.viridis(i / max(B - 1, 1)))
    ax.set(xlabel="batched evaluation (all starts at once)", ylabel=metric, title="convergence of every start (dots: "
           "feasible)")  # fmt: skip
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def grid_best(spec: OptimizeSpec, levels: int, batch: int = 4096) -> dict:
    """Reference for the optimum: a full grid of ``levels`` per variable (forward build, run_metrics), its best
    feasible design and value, and the number of design simulations."""
    from warpmoth.core.simulator import Simulator

    spec.check_grid(levels, "levels")
    scene = spec.scene_obj()
    keys = list(spec.variables)
    axes = [np.linspace(*spec.variables[k], levels) for k in keys]
    pts = np.stack([a.reshape(-1) for a in np.meshgrid(*axes, indexing="ij")], axis=1)
    objective = spec.objective["metric"]
    sign = spec.sign
    vals = {}
    for s in range(0, len(pts), batch):
        P = pts[s : s + batch]
        m = Simulator(scene, batch=len(P), device=spec.device, params={k: P[:, j] for j, k in enumerate(keys)})
        r = m.run_metrics(periods=spec.periods)
        for k, v in r.items():
            vals.setdefault(k, []).append(np.asarray(v))
    vals = {k: np.concatenate(v) for k, v in vals.items()}
    feas = _feasible(spec, vals)
    f = np.where(feas, sign * vals[objective], np.inf)
    i = int(np.argmin(f))
    return {
        "levels": levels,
        "design_simulations": len(pts),
        "best_design": {k: float(v) for k, v in zip(keys, pts[i])},
        "best_value": float(sign * f[i]) if math.isfinite(f[i]) else None,
    }


def cma_best(
    spec: OptimizeSpec,
    max_simulations: int = 2000,
    popsize: int = 0,
    sigma0: float = 0.25,
    seed: int = 0,
    targets: dict | None = None,
) -> dict:
    """Gradient-free baseline: CMA-ES (Hansen's ``cma``; constraints by its augmented Lagrangian,
    ``cma.ConstrainedFitnessAL``) on the spec's objective, bounds and constraints, with the forward build only.

    The variables are scaled to [0, 1] by their bounds (CMA-ES's box bounds, initial step ``sigma0`` of that box),
    the objective and the constraints by their magnitude at the scene's design (the mean of the first generation,
    which starts from it).  One generation = one batch of ``popsize`` designs (default 4 + 3 ln d, at least 8) in one
    ``run_metrics``; stops after ``max_simulations`` design runs or at CMA-ES's own stopping rules.  A design whose
    run diverged is infeasible.  Returns the best feasible design and value, the history of the best feasible value
    against the design simulations, and for each of ``targets`` (name -> value) the number of design simulations
    after which the best feasible value was at least as good (None: not reached)."""
    try:
        import cma
    except ImportError as e:  # pragma: no cover - optional dependency
        raise OptimizeSpecError("the CMA-ES baseline needs the package cma (pip install warpmoth[optimize])") from e
    from warpmoth.core.simulator import Simulator

    spec.check_cma(max_simulations, "max_simulations")
    scene = spec.scene_obj()
    keys = list(spec.variables)
    d = len(keys)
    objective = spec.objective["metric"]
    sign = spec.sign
    lam = int(popsize) or cma_popsize(d)
    u0 = spec.scene_point_unit(scene)
    params_of = spec.from_unit

    sim = Simulator(scene, batch=lam, device=spec.device, params=params_of(np.tile(u0, (lam, 1)))[0])
    scale: dict[str, float] = {}
    cache: dict[bytes, dict] = {}

    def g_of(v):
        g = []
        for c in spec.constraints:
            m = c["metric"]
            if "min" in c:
                g.append((float(c["min"]) - v[m]) / scale[m])
            if "max" in c:
                g.append((v[m] - float(c["max"])) / scale[m])
        return [x if math.isfinite(x) else 1e6 for x in g]

    def fun(u):
        v = cache[np.asarray(u, dtype=np.float64).tobytes()]
        f = sign * v[objective] / scale[objective]
        return f if math.isfinite(f) else 1e6

    def constraints(u):
        return g_of(cache[np.asarray(u, dtype=np.float64).tobytes()])

    # nothing written into the working directory: cma's strategy logs (verb_log) and its augmented Lagrangian's
    # loggers, which create outcmaes/ even with logging=0 (cma's own switch: its module's _Logger -> LoggerDummy,
    # restored below), and no convergence archives
    import cma.constraints_handler as cma_ch

    cma_logger, cma_ch._Logger = cma_ch._Logger, cma.logger.LoggerDummy
    try:
        cfun = cma.ConstrainedFitnessAL(fun, constraints, logging=0, archives=False)
        opts = {"bounds": [[0.0] * d, [1.0] * d], "popsize": lam, "seed": int(seed) + 1, "verbose": -9, "verb_log": 0}
        es = cma.CMAEvolutionStrategy(u0.tolist(), sigma0, opts)
        sims, best, best_x, history = 0, math.inf, None, []
        t0 = _time.perf_counter()
        while not es.stop() and sims + lam <= max_simulations:
            U = [np.asarray(u, dtype=np.float64) for u in es.ask()]
            params, X = params_of(np.clip(np.stack(U), 0.0, 1.0))
            sim.set_params(params)
            r = sim.run_metrics(periods=spec.periods)
            names = set([objective] + [c["metric"] for c in spec.constraints])
            vals = {m: np.asarray(r[m], dtype=np.float64) for m in names}
            if not scale:
                for m, v in vals.items():
                    a = np.abs(v[np.isfinite(v)])
                    scale[m] = float(np.mean(a)) if a.size and np.mean(a) > 0 else 1.0
            feas = _feasible(spec, vals)
            for i, u in enumerate(U):
                cache[u.tobytes()] = {m: float(v[i]) for m, v in vals.items()}
                f = sign * vals[objective][i]
                if feas[i] and f < best:
                    best, best_x = f, X[i].copy()
            sims += lam
            history.append((sims, sign * best if math.isfinite(best) else None))
            es.tell(U, [cfun(u) for u in U])
            cfun.update(es)
            cache.clear()
    finally:
        cma_ch._Logger = cma_logger
    reach = {}
    for name, target in (targets or {}).items():
        hit = [n for n, b in history if b is not None and sign * b <= sign * float(target)]
        reach[name] = {"value": float(target), "design_simulations": hit[0] if hit else None}
    return {
        "method": "CMA-ES (cma %s, augmented Lagrangian constraints)" % cma.__version__,
        "popsize": lam,
        "sigma0": sigma0,
        "seed": int(seed),
        "design_simulations": sims,
        "generations": len(history),
        "stop": {k: str(v) for k, v in es.stop().items()} if es.stop() else "simulation budget",
        "wall_time_s": _time.perf_counter() - t0,
        "best_value": None if best_x is None else float(sign * best),
        "best_design": None if best_x is None else {k: float(v) for k, v in zip(keys, best_x)},
        "history": [[n, b] for n, b in history],
        "reach": reach,
    }
