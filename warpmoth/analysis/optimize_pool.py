"""The batched evaluations of ``warpmoth optimize`` on a local pool of worker processes (``workers``, issue 25).

Why.  Warp's CPU kernels run on one thread, so one evaluation (all starts at once) uses one core.  With ``workers``
> 1 each evaluation is split over that many persistent ``spawn`` processes; each builds its engine once (its kernels
loaded from the cache that this process warmed) and then answers requests (new designs, then their gradients).

Splits (:func:`plan`), chosen by measurement (2-core AMD EPYC, shared; examples/optimize_hawkmoth.toml, 8 starts,
N = 16, 200 steps; CPU seconds of one evaluation, measured together: forward 0.13 s and backward 0.79 s per metric
at 8 starts, 0.09 s and 0.50 s at 4: the per-launch Python and tape overhead is not shared by a slice):

* adjoint: the metrics over g_m groups (a worker runs the forward pass of its starts and the backward passes of its
  group's metrics only) times the starts over g_s contiguous slices, g_m g_s <= workers, minimising the modelled cost
  of the slowest worker, (ceil(B / g_s) + b0) (1 + rho ceil(M / g_m)) with b0 = :data:`OVERHEAD_INSTANCES` (the
  per-launch overhead in instances) and rho = :data:`BACKWARD_PER_FORWARD`, both fitted to such timings.  Two
  workers, two metrics (the example): one backward pass each, 0.92 s instead of 1.71 s (by starts: 1.09 s).  Its
  limit: each worker repeats the forward pass, so an evaluation is at best (f + 2 b) / (f + b) ~ 1.86 x faster
  (bench/optimize_pool.py: 1.108 s -> 0.610 s, f = 0.092 s, b = 0.505 s, requests and replies 5 ms).
* finite differences: the one ``run_metrics`` of B (2d + 1) instances in ``workers`` contiguous slices; the stencil
  stays here (:class:`~warpmoth.analysis.fd_gradients.FiniteDifferenceGradients` with a :class:`PoolRunner`).  A
  worker's 36 of the example's 72 instances cost 0.307 s of 0.553 s (56 %: the per-step launches are not split).

Bitwise.  Every instance's kernels read its own parameters and state only (one thread per instance and wing), and
the host's seeds, chain rule and stencil are per instance, so a slice of the batch, or a backward pass without the
other metrics' before it, gives the bits of the whole batch in one process (tests/analysis/test_optimize_pool.py
compares the gradients and whole optimisations; the stored evaluations resume whatever ``workers`` was).

Processes.  Started with SIGINT ignored (Ctrl-C reaches the whole foreground process group: this process stops
them; a watcher thread ends a worker whose parent is gone).  A worker that ends, or whose request fails, is reported
by name (:class:`OptimizePoolError`, a WarpmothError) instead of waited for; closing the pool ends every worker.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import threading
import time as _time

import numpy as np

from warpmoth.core.errors import WarpmothError
from warpmoth.core.scene import short_repr

OVERHEAD_INSTANCES = 4.0  # b0: the fixed per-launch cost of a pass, in instances (fit of 1..64 starts, N = 8..32)
BACKWARD_PER_FORWARD = 6.0  # rho: a backward pass per metric / the forward pass (4.6..7.0 measured, same fit)
# a CPU optimisation starts the pool by default only when its in-process work over the evaluation budget is worth
# the workers' start (~1.2 s of CPU each: Python, warp, the engine, the kernels from the cache; 2.4 s wall for two on
# a loaded 2-core machine): forward-equivalent instance x step x node updates (a backward pass = BACKWARD_PER_FORWARD
# forwards), ~10 s at ~3e-6 s each (8 starts, N = 16, overhead included); the test suite's small specs stay here
POOL_MIN_WORK = 3.0e6
NAME = "warpmoth-optimize-worker-{}"


class OptimizePoolError(WarpmothError, RuntimeError):
    """A worker process of the optimisation pool ended or failed; the message names it."""


def cpu_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS tells it, else the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _cpu(device) -> bool:
    return isinstance(device, str) and device.split(":")[0] == "cpu"


def check_workers(workers, device, name: str = "workers"):
    """``workers``: None (automatic) or an integer >= 1; more than 1 only on the CPU (OptimizeSpecError by name)."""
    from warpmoth.analysis.optimize_spec import OptimizeSpecError

    if workers is None:
        return
    if not (isinstance(workers, (int, np.integer)) and not isinstance(workers, (bool, np.bool_)) and workers >= 1):
        raise OptimizeSpecError(f"{name} = {short_repr(workers)}: must be an integer >= 1 (worker processes; leave "
                                "it out: one per core where the optimisation is large enough)")  # fmt: skip
    if workers > 1 and not _cpu(device):
        raise OptimizeSpecError(f"{name} = {workers} with device = {short_repr(device)}: the worker pool splits CPU "
                                "evaluations (Warp's CPU kernels run on one thread); on a GPU leave it out or set "
                                "1")  # fmt: skip


def default_workers(spec, scene, n_metrics: int) -> int:
    """Workers when none are asked: one per core (:func:`cpu_cores`) on the CPU when the run's work reaches
    :data:`POOL_MIN_WORK` (module doc), else 1 (in this process)."""
    if not _cpu(spec.device) or cpu_cores() == 1:
        return 1
    budget = spec.max_evaluations or 3 * spec.max_iter
    d = len(spec.variables)
    per = 2 * d + 1 if spec.gradient_method(scene) == "finite_difference" else 1 + BACKWARD_PER_FORWARD * n_metrics
    steps = float(spec.periods) * scene["numerics.steps_per_period"]
    work = budget * spec.starts * per * steps * scene["numerics.nodes"]
    return cpu_cores() if work >= POOL_MIN_WORK else 1


def plan(workers: int, batch: int, n_metrics: int, fd: bool, stride: int = 1) -> tuple[int, int]:
    """(metric groups g_m, batch slices g_s) of ``workers`` processes (module doc); finite differences: (1, slices
    of the batch x stride instances)."""
    if fd:
        return 1, max(1, min(workers, batch * stride))
    best = None
    for gm in range(1, min(workers, n_metrics) + 1):
        for gs in range(1, min(workers // gm, batch) + 1):
            cost = (math.ceil(batch / gs) + OVERHEAD_INSTANCES) * (1 + BACKWARD_PER_FORWARD * math.ceil(n_metrics / gm))
            if best is None or (cost, gm * gs) < best[0]:  # equal cost: fewer workers
                best = ((cost, gm * gs), gm, gs)
    return best[1], best[2]


def slices(n: int, parts: int) -> list[tuple[int, int]]:
    """``parts`` contiguous ranges of 0..n whose sizes differ by at most one."""
    edges = [(i * n) // parts for i in range(parts + 1)]
    return list(zip(edges[:-1], edges[1:]))


def _slice(params: dict | None, a: int, b: int, n: int) -> dict:
    """Instances a..b of per-instance values (leading dimension n); the others as they are."""
    out = {}
    for k, v in (params or {}).items():
        arr = np.asarray(v)
        out[k] = arr[a:b] if arr.ndim >= 1 and arr.shape[0] == n else v
    return out


# ---------------------------------------------------------------------------------------------------- worker side
def _watch_parent(parent: int):
    """Exit as soon as the optimising process is gone (its requests would never come)."""
    while os.getppid() == parent:
        _time.sleep(0.5)
    os._exit(1)


def _worker_main(conn, parent: int):
    """A worker: its engine from the first message (setup), then one reply per request until None or EOF."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    import warp as wp

    wp.config.quiet = True
    from warpmoth.analysis.fd_gradients import InstanceRunner
    from warpmoth.core.gradients import GradientEngine
    from warpmoth.core.simulator import Simulator
    from warpmoth.core.warp_init import init_warp_quietly  # no CUDA-driver line per worker on a CPU-only machine

    engine = None
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        try:
            if msg[0] == "setup":
                _, kind, spec, device, params, n = msg
                if init_warp_quietly is not None:
                    init_warp_quietly(device)
                scene = spec.scene_obj()
                if kind == "adjoint":
                    engine = GradientEngine(Simulator(scene, batch=n, device=device, params=params))
                else:
                    engine = InstanceRunner(scene, n, device, params)
                out = None
            elif msg[0] == "gradients":
                _, params, metrics, keys, periods, record_every = msg
                engine.set_params(params)
                G = engine.gradients(metrics, keys, periods=periods, record_every=record_every)
                out = {m: (g.value, g.status, dict(g), g.info) for m, g in G.items()}
            else:  # "run"
                _, params, periods, record_every = msg
                engine.set_params(params)
                r = engine.run_metrics(periods, record_every)
                out = {k: np.asarray(v) for k, v in r.items()}
            conn.send(("ok", out, _time.process_time()))
        except Exception as e:  # noqa: BLE001 - sent back, raised there with this worker's name
            import traceback

            conn.send(("error", f"{type(e).__name__}: {e}", traceback.format_exc()))


# ---------------------------------------------------------------------------------------------------- parent side
class _Pool:
    """``len(setups)`` spawned workers; :meth:`ask` sends one request to each of some of them and waits for their
    replies, raising :class:`OptimizePoolError` (naming the worker) for a failed request or a worker that ended."""

    def __init__(self, setups: list[tuple], roles: list[str], warm, where: str = ""):
        ctx = multiprocessing.get_context("spawn")
        self.roles, self.where, self.closed, self.busy, self.ready = roles, where, False, False, False
        self.procs, self.conns, self.cpu_s = [], [], [0.0] * len(setups)  # each worker's CPU seconds so far
        try:
            old = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited through exec: ignored from birth
        except ValueError:  # not the main thread
            old = None
        try:
            for i in range(len(setups)):
                here, there = ctx.Pipe()
                p = ctx.Process(target=_worker_main, args=(there, os.getpid()), name=NAME.format(i), daemon=True)
                p.start()
                there.close()
                self.procs.append(p)
                self.conns.append(here)
        finally:
            if old is not None:
                signal.signal(signal.SIGINT, old)
        try:
            warm()  # the kernels into the cache here, while the workers import: not compiled once per worker
            for c, s in zip(self.conns, setups):
                c.send(("setup", *s))
        except BaseException:
            self.close()
            raise

    def _name(self, i: int) -> str:
        return f"optimize worker '{self.procs[i].name}' (pid {self.procs[i].pid}; {self.roles[i]})"

    def _ended(self, i: int):
        self.procs[i].join(2.0)
        code = self.procs[i].exitcode
        try:
            how = f"signal {-code} ({signal.Signals(-code).name})" if code is not None and code < 0 else (
                f"exit code {code}")  # fmt: skip
        except ValueError:  # pragma: no cover - a signal without a name
            how = f"signal {-code}"
        when = "during a batched evaluation" if self.ready else "while starting (importing, building its engine)"
        raise OptimizePoolError(f"{self._name(i)} ended ({how}) {when}{self.where}; rerun the same command to resume "
                                "(workers = 1: in this process)")  # fmt: skip

    def _wait(self, idx) -> dict:
        from multiprocessing.connection import wait

        replies, waiting = {}, set(idx)
        while waiting:
            order = sorted(waiting)
            # a timeout: back in Python twice a second, so that a Ctrl-C taken by another thread is raised here
            ready = wait([self.conns[i] for i in order] + [self.procs[i].sentinel for i in order], timeout=0.5)
            for i in order:
                if self.conns[i] in ready:  # a reply, or the end of the pipe (the worker is gone)
                    try:
                        replies[i] = self.conns[i].recv()
                    except (EOFError, OSError):
                        self._ended(i)
                    waiting.discard(i)
                elif self.procs[i].sentinel in ready and not self.conns[i].poll():
                    self._ended(i)  # (a reply written just before the end is read in the next round)
        for i in sorted(replies):
            if replies[i][0] == "error":
                raise OptimizePoolError(f"{self._name(i)}: {replies[i][1]}\n(in the worker: {replies[i][2].strip()})")
        for i, r in replies.items():
            self.cpu_s[i] = r[2]
        return {i: r[1] for i, r in replies.items()}

    def ask(self, requests: dict[int, tuple]) -> dict:
        """{worker: request} -> {worker: reply}; any error or interruption here ends the pool."""
        if self.closed:
            raise OptimizePoolError("the optimisation's worker pool is closed")
        self.busy = True
        try:
            if not self.ready:
                self._wait(range(len(self.procs)))  # their engines built
                self.ready = True
            for i, r in requests.items():
                try:
                    self.conns[i].send(r)
                except (OSError, ValueError):  # the pipe of a worker that is gone
                    self._ended(i)
            out = self._wait(requests)
            self.busy = False
            return out
        except BaseException:
            self.close()
            raise

    def close(self):
        """End every worker: asked to stop when idle, else (mid-request, after an error or Ctrl-C) terminated."""
        if self.closed:
            return
        self.closed = True
        for c in self.conns:
            try:
                if not self.busy:
                    c.send(None)
            except (OSError, ValueError):
                pass
        for p in self.procs:
            p.join(2.0 if not self.busy else 0.05)
            if p.is_alive():
                p.terminate()
                p.join(2.0)
            if p.is_alive():  # pragma: no cover - ignored SIGTERM
                p.kill()
                p.join()
        for c in self.conns:
            c.close()


class PooledGradients:
    """:class:`~warpmoth.core.gradients.GradientEngine`'s ``set_params`` / ``gradients`` for B starts, on ``gm x gs``
    workers (module doc: worker g gs + s holds starts slice s and runs the backward passes of metric group g)."""

    def __init__(self, spec, scene, batch: int, params0: dict, metrics: list[str], workers: int, where: str = ""):
        from warpmoth.core.gradients import GradientEngine
        from warpmoth.core.simulator import Simulator

        self.batch = batch
        self.gm, self.gs = plan(workers, batch, len(metrics), fd=False)
        self.ranges = slices(batch, self.gs)
        self.params = params0
        setups, roles = [], []
        for g in range(self.gm):
            for a, b in self.ranges:
                setups.append(("adjoint", spec, spec.device, _slice(params0, a, b, batch), b - a))
                mine = [m for j, m in enumerate(metrics) if j % self.gm == g]
                roles.append(f"starts {a}..{b - 1}, backward of {', '.join(mine)}")
        self.workers = len(setups)
        self.pool = _Pool(setups, roles, lambda: GradientEngine(Simulator(scene, batch=1, device=spec.device)), where)

    def set_params(self, params: dict | None):
        self.params = params

    def gradients(self, metric, params, periods, record_every: int = 1):
        from warpmoth.core.gradients import MetricGradient, check_gradient_request

        metrics, keys = check_gradient_request(metric, params, periods)
        groups = [[m for j, m in enumerate(metrics) if j % self.gm == g] for g in range(self.gm)]
        req = {}
        for g, mine in enumerate(groups):
            for s, (a, b) in enumerate(self.ranges):
                if mine:
                    req[g * self.gs + s] = ("gradients", _slice(self.params, a, b, self.batch), mine, keys, periods,
                                            record_every)  # fmt: skip
        rep = self.pool.ask(req)
        res = {}
        for g, mine in enumerate(groups):
            for m in mine:
                parts = [rep[g * self.gs + s][m] for s in range(self.gs)]
                grads = {k: np.concatenate([p[2][k] for p in parts]) for k in keys}
                info = {"workers": self.workers, "split": [self.gm, self.gs], "per_worker": [p[3] for p in parts]}
                res[m] = MetricGradient(m, np.concatenate([p[0] for p in parts]),
                                        np.concatenate([p[1] for p in parts]), grads, info)  # fmt: skip
        return res[metric] if isinstance(metric, str) else res

    def close(self):
        self.pool.close()


class PoolRunner:
    """The finite differences' ``run_metrics`` of ``instances`` instances in contiguous slices over the workers
    (:class:`~warpmoth.analysis.fd_gradients.InstanceRunner` in each); the signature of ``InstanceRunner``."""

    def __init__(self, spec, scene, instances: int, params: dict, workers: int, where: str = ""):
        from warpmoth.core.simulator import Simulator

        self.n = instances
        self.ranges = slices(instances, plan(workers, instances, 1, fd=True)[1])
        self.params = params
        setups = [("forward", spec, spec.device, _slice(params, a, b, instances), b - a) for a, b in self.ranges]
        roles = [f"instances {a}..{b - 1} of {instances}" for a, b in self.ranges]
        self.workers = len(setups)
        self.pool = _Pool(setups, roles, lambda: Simulator(scene, batch=1, device=spec.device), where)

    def set_params(self, params: dict | None):
        self.params = params

    def run_metrics(self, periods, record_every: int = 1) -> dict:
        req = {i: ("run", _slice(self.params, a, b, self.n), periods, record_every) for i, (a, b) in
               enumerate(self.ranges)}  # fmt: skip
        rep = self.pool.ask(req)
        parts = [rep[i] for i in range(len(self.ranges))]
        out = {}
        for k, v in parts[0].items():
            lead = all(np.ndim(p[k]) >= 1 and len(p[k]) == b - a for p, (a, b) in zip(parts, self.ranges))
            out[k] = np.concatenate([p[k] for p in parts]) if lead else v
        return out

    def close(self):
        self.pool.close()


class _Engine:
    """An engine's ``set_params`` and ``gradients`` with the processes it uses and their ``close``."""

    def __init__(self, engine, workers: int = 1, close=None):
        self.engine, self.workers = engine, workers
        self.set_params, self.gradients = engine.set_params, engine.gradients
        self.close = close or (lambda: None)


def make_engine(spec, scene, params0: dict, metrics: list[str], workers=None, where: str = ""):
    """The engine of :func:`~warpmoth.analysis.optimize.run_optimize`: ``set_params({key: [B]})``, ``gradients(metrics,
    keys, periods)``, ``close()`` and ``workers`` (the processes used).  ``workers``: None: :func:`default_workers`;
    1: in this process (GradientEngine / FiniteDifferenceGradients); more: on a pool (:func:`plan`; a plan of one
    worker runs in this process).  ``where``: words for a worker's error (the folder that keeps the evaluations)."""
    from warpmoth.analysis.fd_gradients import FiniteDifferenceGradients
    from warpmoth.core.gradients import GradientEngine
    from warpmoth.core.simulator import Simulator

    check_workers(workers, spec.device)
    if workers is None:
        workers = default_workers(spec, scene, len(metrics))
    keys, lo, hi = spec.box()
    B, fd = spec.starts, spec.gradient_method(scene) == "finite_difference"
    gm, gs = plan(workers, B, len(metrics), fd, 2 * len(keys) + 1)
    if fd:
        runner = None
        if gm * gs > 1:

            def runner(sc, n, device, params):
                return PoolRunner(spec, sc, n, params, workers, where)

        eng = FiniteDifferenceGradients(scene, dict(zip(keys, zip(lo, hi))), B, spec.device, spec.fd_rel_step(),
                                        params0, runner=runner)  # fmt: skip
        return _Engine(eng) if runner is None else _Engine(eng, eng.runner.workers, eng.runner.close)
    if gm * gs == 1:
        return _Engine(GradientEngine(Simulator(scene, batch=B, device=spec.device, params=params0)))
    return PooledGradients(spec, scene, B, params0, metrics, workers, where)
