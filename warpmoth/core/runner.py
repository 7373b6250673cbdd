"""The loops around a Simulator's step: :func:`run` (records through a :class:`~warpmoth.core.recorder.Recorder`,
resumable through a :class:`~warpmoth.core.checkpoint.RunCheckpoint`) and :func:`run_metrics` (no records, the
metrics only), both with the flight metrics summed on the device by one :class:`MetricAccumulator`.

Records: every ``record_every``-th step, the period boundaries and the last step.  Metrics: period means
<x> = sum_i w_i x(t_i) / sum_i w_i with the quadrature weights w_i of
:func:`~warpmoth.core.result.period_weights_from_steps` (trapezoid over the whole periods after the first), and
running maxima (kernels/metrics.py ``accumulate_metrics``; :func:`~warpmoth.core.metrics.metrics_from_sums`).
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import time as _time
from typing import Callable

import numpy as np
import warp as wp

from warpmoth.core import resources
from warpmoth.core.checkpoint import LATTICE, RunCheckpoint, run_layout
from warpmoth.core.control import check_state
from warpmoth.core.errors import CheckpointError
from warpmoth.core.metrics import metrics_from_sums
from warpmoth.core.recorder import Recorder
from warpmoth.core.result import period_weights_from_steps
from warpmoth.core.scene import SceneError, is_finite_number, short_repr
from warpmoth.core.stability import MAX_STEPS
from warpmoth.core.state import STATE_FIELDS, State, allocate, struct_numpy
from warpmoth.kernels.metrics import metrics as metric_kernels

try:  # optional: the progress bar
    from tqdm import tqdm
except ImportError:  # pragma: no cover
    tqdm = None


class RunInterrupted(RuntimeError):
    """Raised by the test hook ``_stop_after_records`` of :func:`run` (simulates a killed run)."""


class MetricAccumulator:
    """Device sums of the flight metrics of a Simulator's batch (kernels/data.py MetricSums): ``add(state, w)``
    after each observation adds w x(t) of every summed quantity and updates the running maxima; ``metrics`` turns
    them into :data:`~warpmoth.core.metrics.METRICS`.  Used by :func:`run`, :func:`run_metrics`, the closed-loop
    runs of warpmoth.analysis.hover and the trim's support probe."""

    def __init__(self, sim):
        self.sim = sim
        self.kernels = metric_kernels(sim.scalar_type)
        self.sums = allocate(sim.structs.MetricSums, sim.device, sim.model.batch)

    def zero(self):
        for name in self.sums._cls.vars:
            getattr(self.sums, name).zero_()

    def add(self, state: State, weight: float):
        """sums += weight x of the simulator's last observation of ``state`` (observed with its internal wrench)."""
        sim = self.sim
        obs = sim.observation_buffers
        wp.launch(
            self.kernels.accumulate_metrics,
            dim=sim.model.batch,
            device=sim.device,
            inputs=[sim.model_data, sim.scalar_type(float(weight)), state.data, obs.sweep, obs.observation,
                    obs.internal_wrench],
            outputs=[self.sums],
        )

    def numpy(self) -> dict[str, np.ndarray]:
        """Host copies of the sums, by MetricSums field."""
        return struct_numpy(self.sums)

    def load(self, host: dict[str, np.ndarray]):
        """Set the sums from host arrays by field (a checkpoint's)."""
        for f in self.sums._cls.vars:
            getattr(self.sums, f).assign(host[f])

    def peak_internal_torque(self) -> np.ndarray:
        """[B, 3] running maxima of |Lambda_s, n, a| over the records, the span and both wings."""
        s = self.sums
        return np.stack(
            [s.peak_torsion_torque.numpy(), s.peak_bending_n_torque.numpy(), s.peak_bending_a_torque.numpy()], axis=1
        ).astype(np.float64)

    def weight_N(self) -> np.ndarray:
        """[B] the weight m |g| of every instance."""
        m = self.sim.model
        return m.total_mass * np.linalg.norm(m.value("environment.gravity"), axis=-1)

    def metrics(self, first: dict, last: dict, sums: dict | None = None) -> dict[str, np.ndarray]:
        """:func:`~warpmoth.core.metrics.metrics_from_sums` of these sums (or host ``sums``) with the first and last
        thorax states (dicts with p, q)."""
        return metrics_from_sums(self.numpy() if sums is None else sums, self.weight_N(), first, last)


# ---------------------------------------------------------------------------------------------------- arguments
def is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def int_list(x, name: str, rule: str) -> list[int]:
    """``x`` as a list of Python ints: an iterable (not a string) of integers, numpy ones included."""
    if isinstance(x, (str, bytes, dict)) or not hasattr(x, "__iter__"):
        raise SceneError(f"{name} = {short_repr(x)}: must be {rule}")
    out = list(x)
    if not all(is_int(i) for i in out):
        raise SceneError(f"{name} = {short_repr(x)}: must be {rule} (integers)")
    return [int(i) for i in out]


def record_count(model, periods, record_every) -> tuple[int, int]:
    """Validated (steps, records) of a run, without building the schedule (refused if it cannot fit): the exact
    number of records of :func:`record_steps` (every record_every-th step, the period boundaries, the last step)."""
    if not (is_finite_number(periods) and periods > 0):
        raise SceneError(f"periods = {short_repr(periods)}: must be a number > 0")
    if not is_int(record_every) or record_every < 1:
        raise SceneError(f"record_every = {short_repr(record_every)}: must be an integer >= 1")
    nsteps = int(round(float(periods) * model.steps_per_period))
    if nsteps < 1:
        raise SceneError(f"periods = {periods}: fewer than one time step")
    if nsteps > MAX_STEPS:
        raise SceneError(
            f"periods = {periods}: {nsteps} time steps, more than the step counter holds ({MAX_STEPS}): "
            "simulate fewer periods (or continue a run from its final state with initial=...)"
        )
    record_every = int(record_every)
    spp = model.steps_per_period
    both = record_every * spp // math.gcd(record_every, spp)
    n_records = (nsteps // record_every + 1) + (nsteps // spp + 1) - (nsteps // both + 1)
    n_records += int(nsteps % record_every != 0 and nsteps % spp != 0)  # the last step
    resources.check_schedule(n_records, periods, record_every)  # before anything builds the list
    return nsteps, n_records


def record_steps(model, periods, record_every) -> tuple[int, list[int]]:
    """(steps, the record steps): every record_every-th step, the last step and the period boundaries (the ends of
    the mean window must be records, also when record_every does not divide the period)."""
    nsteps, _ = record_count(model, periods, record_every)
    spp = model.steps_per_period
    rec = sorted(set(range(0, nsteps + 1, int(record_every))) | {nsteps} | set(range(0, nsteps + 1, spp)))
    return nsteps, rec


def snapshot_indices(snapshots, n_records: int) -> set[int]:
    """The record indices of the Lambda snapshots: None none, a count spread evenly, or a list of indices."""
    if snapshots is None:
        return set()
    if is_int(snapshots):
        if snapshots < 0:
            raise SceneError(f"snapshots = {snapshots}: must be a count >= 0 or a list of record indices")
        n = int(min(snapshots, n_records))  # a count beyond the records is every record
        return set(np.linspace(0, n_records - 1, max(1, n)).round().astype(int).tolist()) if n > 0 else set()
    snap = set(int_list(snapshots, "snapshots", "a count >= 0 or a list of record indices"))
    if any(s < 0 or s >= n_records for s in snap):
        raise SceneError(f"snapshots = {short_repr(sorted(snap))}: record indices must be in [0, {n_records - 1}]")
    return snap


def check_initial(sim, initial):
    """Refuse an ``initial`` that is not a State of ``sim`` (:func:`~warpmoth.core.control.check_state`: batch,
    precision, modal layout, device), or whose (finite) quaternions are not unit."""
    check_state(sim, initial, "initial")
    q = initial.q.numpy().astype(np.float64)
    with np.errstate(invalid="ignore"):  # non-finite instances are allowed: the step flags them as diverged
        bad = np.isfinite(q).all(axis=1) & (np.abs(np.linalg.norm(q, axis=1) - 1.0) > 1e-3)
    if bad.any():
        i = int(np.argmax(bad))
        raise SceneError(
            f"initial: instance {i} has the quaternion {q[i].tolist()}: must be a unit quaternion "
            "(w, x, y, z), e.g. from Simulator.initial_state()"
        )


def run_key(sim, periods, record_every, snap, record_nodes, initial) -> str:
    """Fingerprint of a run's arguments, for checkpoints."""
    h = hashlib.sha256(
        json.dumps(
            [sim.scene.values, sim.model.batch, periods, record_every, snap, record_nodes, initial is not None],
            sort_keys=True,
            default=str,
        ).encode()
    )
    for k in sorted(sim.model.overrides):
        h.update(k.encode())
        h.update(np.ascontiguousarray(sim.model.overrides[k]).tobytes())
    return h.hexdigest()


def progress_reporter(progress, total):
    """The run's progress reporter: None/False nothing (None: a bar when stderr is a terminal), a callable
    ``(done, total)``, True a tqdm bar, a string a tqdm bar with that label."""
    if progress is None:
        progress = sys.stderr.isatty()
    if progress is False:
        return None
    if callable(progress):
        return progress
    if tqdm is None:  # pragma: no cover
        return None
    bar = tqdm(total=total, unit="step", desc=progress if isinstance(progress, str) else "warpmoth")

    def update(done, tot):
        bar.update(done - bar.n)
        if done >= tot:
            bar.close()

    return update


def flag_nonfinite_metrics(status: np.ndarray, sums: np.ndarray, nsteps: int) -> np.ndarray:
    """Status of run_metrics: an instance marked ok whose accumulated metrics are not finite is flagged at the last step
    (the kernels' per-step check flags divergence at its step; this only catches what slipped through)."""
    status = status.copy()
    status[(status == 0) & ~np.isfinite(sums).all(axis=1)] = nsteps
    return status


# ---------------------------------------------------------------------------------------------------- loops
def resume(ck: RunCheckpoint, rec: Recorder, state: State, acc: MetricAccumulator) -> tuple[int, int]:
    """Load every chunk of a checkpoint: its records into ``rec``, the state and the sums after it, and under
    aerodynamics.model = "uvlm" the vortex lattice's state after the last chunk (AeroCoupling.load_state_dict, checked
    before anything is loaded); returns (step, next record index) where the run goes on."""
    step = start_ri = 0
    sim = acc.sim
    model = sim.model  # what this run's chunks must hold: a re-forged chunk is refused, not loaded
    sizes = {"instance": model.batch, "node_instance": len(rec.record_nodes or ()), "node": model.nodes}
    lattice = sim.aero.state_dict() if sim.aero is not None else None
    layout = run_layout(rec.lists, rec.record_steps, rec.snapshots, state.numpy(), acc.numpy(), sizes, lattice)
    chunks = ck.load(layout)
    if lattice is not None and chunks:  # the lattice at the last chunk's time (the step the run goes on from)
        last, n = chunks[-1], len(LATTICE)
        where = f"checkpoint '{ck.path}': chunk {ck.chunks[-1]['file']}"
        t, aero_t = float(np.max(last["state:t"])), float(last[f"{LATTICE}time"])
        if not abs(aero_t - t) <= 1e-2 * float(last[f"{LATTICE}dt"]):
            raise CheckpointError(f"{where}: the vortex lattice is at t = {aero_t!r} s, the thorax state at t = {t!r} "
                                  "s: not what this run writes (re-forged or damaged): remove it (CLI: --restart)",
                                  corrupt=True)  # fmt: skip
        sim.aero.load_state_dict({k[n:]: v for k, v in last.items() if k.startswith(LATTICE)}, where)
    for chunk in chunks:
        rec.extend({k[4:]: v for k, v in chunk.items() if k.startswith("rec:")})
        for f in STATE_FIELDS:
            getattr(state, f).assign(chunk[f"state:{f}"])
        acc.load({f: chunk[f"sums:{f}"] for f in acc.sums._cls.vars})
        step, start_ri = int(chunk["step"]), int(chunk["next_record"])
    return step, start_ri


def run(
    sim,
    periods: float = 5,
    record_every: int = 1,
    snapshots=None,
    progress: bool | str | Callable[[int, int], None] | None = None,
    initial: State | None = None,
    record_nodes: list[int] | None = None,
    use_graph: bool = True,
    checkpoint=None,
    checkpoint_every: int = 100,
    keep_checkpoint: bool = False,
    restart: bool = False,
    _stop_after_records: int | None = None,
):
    """Integrate ``periods`` flapping periods of ``sim`` (periods * steps_per_period steps) and record every
    ``record_every`` steps (``Simulator.run``).  ``snapshots``: record indices (or a count, spread evenly) at which
    the Lambda field is stored.  ``record_nodes``: instance indices whose node poses and Lambda are kept at every
    record (USD export).  ``checkpoint``: a folder (:class:`~warpmoth.core.checkpoint.RunCheckpoint`); every
    ``checkpoint_every`` records the records of that chunk and the state are appended to it, and a run started with
    the same arguments and an existing checkpoint resumes from it (the result equals an uninterrupted run's).  It is
    removed when the run completes unless ``keep_checkpoint`` (the CLI removes it only after every output is
    written); ``restart`` discards an existing one first."""
    nsteps, T = record_count(sim.model, periods, record_every)  # exact count, the list is built after the checks
    periods, record_every = getattr(periods, "item", lambda: periods)(), int(record_every)  # numpy scalars
    snap = snapshot_indices(snapshots, T)
    B = sim.model.batch
    if record_nodes is not None:
        record_nodes = int_list(record_nodes, "record_nodes", "a list of instance indices")
        if not record_nodes or any(i < 0 or i >= B for i in record_nodes):
            raise SceneError(f"record_nodes = {short_repr(record_nodes)}: instance indices must be in [0, {B - 1}]")
    if not is_int(checkpoint_every) or checkpoint_every < 1:
        raise SceneError(f"checkpoint_every = {short_repr(checkpoint_every)}: must be an integer >= 1")
    if initial is not None:
        check_initial(sim, initial)
    sim.check_step_size(initial)  # before any step: RK4 and the passive modes
    resources.check_run(sim, T, len(snap), len(record_nodes or ()), periods, record_every)
    nsteps, rec_steps = record_steps(sim.model, periods, record_every)
    assert len(rec_steps) == T
    rec = Recorder(rec_steps, snap, record_nodes)
    weights = period_weights_from_steps(rec_steps, sim.model.steps_per_period)
    acc = MetricAccumulator(sim)
    if sim.aero is not None:  # aerodynamics.model = "uvlm": every run starts the vortex lattice from rest
        sim.aero.reset()
    a = sim.new_state()
    a.assign(initial if initial is not None else sim.initial_state())
    bar = progress_reporter(progress, nsteps)
    t0 = _time.perf_counter()
    step = start_ri = 0
    ck = None
    if checkpoint is not None:
        ck = RunCheckpoint(checkpoint, run_key(sim, periods, record_every, sorted(snap), record_nodes, initial))
        if restart:
            ck.remove()  # its own files only (a user's files in that folder stay)
        elif ck.exists():
            step, start_ri = resume(ck, rec, a, acc)
            sim.resumed_from_step = step
    since = rec.lengths()
    for ri, target in enumerate(rec_steps):
        if ri < start_ri:
            continue
        while step < target:
            k = min(target - step, 50)
            sim.advance(a, k, use_graph=use_graph)
            step += k
            sim.current_step = step  # where an interruption leaves the run (the CLI reports it)
            if bar is not None:
                bar(step, nsteps)
        o = sim.observe(a, internal_wrench=True, copy_field=rec.needs_field(ri))
        acc.add(a, weights[ri])
        rec.record(ri, o, sim.node_world(a, o) if record_nodes is not None else None)
        stop = _stop_after_records is not None and ri + 1 >= _stop_after_records
        if ck is not None and (stop or (ri + 1) % checkpoint_every == 0 or (ri + 1 == T and keep_checkpoint)):
            st = a.numpy()
            ck.append(
                {
                    **{f"rec:{k}": v for k, v in rec.chunk(since).items()},
                    **{f"state:{f}": st[f] for f in STATE_FIELDS},
                    "step": np.array(step),
                    "next_record": np.array(ri + 1),
                    **{f"sums:{f}": v for f, v in acc.numpy().items()},
                    **({f"{LATTICE}{k}": v for k, v in sim.aero.state_dict().items()} if sim.aero is not None else {}),
                }
            )
            since = rec.lengths()
        if stop:
            raise RunInterrupted(f"stopped after {ri + 1} records (test hook)")
    info = {"periods": periods, "record_every": record_every, "batch": B, "snapshots": sorted(snap)}
    res = rec.result_of(sim, a, acc, _time.perf_counter() - t0, info)
    if ck is not None and not keep_checkpoint:
        ck.remove()
    return res


class RecordPairGraphs:
    """Captured graphs (CUDA graph on GPUs, Warp's CPU graph on the CPU) of two records of :func:`run_metrics` at a
    time: from ``state``, d steps, the observation and ``acc.add(w1)``, d more steps, the observation and
    ``acc.add(w2)``; back at ``state`` (ping-pong through the simulator's buffer).  One graph per (d, w1, w2, control
    engaged): the weights are launch parameters baked into the graph (a uniform spacing has at most three pairs:
    weight 0 before the mean window, trapezoid 1, 1 or Simpson 4, 2).  Kept by the simulator with its own state and
    accumulator, so that repeated runs (scan batches after ``set_params``, finite-difference and optimisation
    loops) replay the graphs captured by the first (a capture costs ~10-30 ms on a CPU)."""

    MIN_REPLAYS = 8  # a key used fewer times in a run is launched plainly (its capture would cost more than it saves)

    def __init__(self, sim):
        self.sim = sim
        self.acc = MetricAccumulator(sim)
        self.state = sim.new_state()
        if sim._pong is None:
            sim._pong = sim.new_state()
        self.graphs: dict = {}

    def launches(self, d: int, w1: float, w2: float):
        sim, x, y = self.sim, self.state, self.sim._pong
        cur, other = x, y
        for weight in (w1, w2):
            for _ in range(d):
                sim.step(cur, other)
                cur, other = other, cur
            sim.observe_on_device(cur, internal_wrench=True, metrics_only=True)
            self.acc.add(cur, weight)
        assert cur is x  # 2 d steps: back at the state

    def key(self, d: int, w1: float, w2: float):
        return d, w1, w2, self.sim.control.engaged

    def launch(self, d: int, w1: float, w2: float, capture: bool):
        key = self.key(d, w1, w2)
        if key not in self.graphs and not capture:
            self.launches(d, w1, w2)
            return
        if key not in self.graphs:
            with wp.ScopedCapture(device=self.sim.device) as cap:
                self.launches(d, w1, w2)
            self.graphs[key] = cap.graph
        wp.capture_launch(self.graphs[key])


def record_pair_plan(rec_steps, w) -> list[tuple]:
    """The records of :func:`run_metrics` as ("one", k) (advance to record k, observe it) and ("pair", k, d) (records
    k and k + 1, both d steps after the one before)."""
    plan, step, k = [], 0, 0
    while k < len(rec_steps):
        t = int(rec_steps[k])
        if k >= 1 and k + 1 < len(rec_steps) and int(rec_steps[k + 1]) - t == t - step:
            plan.append(("pair", k, t - step))
            step, k = int(rec_steps[k + 1]), k + 2
        else:
            plan.append(("one", k))
            step, k = t, k + 1
    return plan


def run_metrics(
    sim, periods: float, record_every: int = 1, use_graph: bool = True, progress: Callable | None = None
) -> dict[str, np.ndarray]:
    """:meth:`Simulator.run_metrics <warpmoth.core.simulator.Simulator.run_metrics>`: the metrics accumulated on the
    device at the records (no host copy per record), plus ``weight_N`` and ``status``."""
    nsteps, rec_steps = record_steps(sim.model, periods, record_every)
    sim.check_step_size()  # before any step: RK4 and the passive modes
    w = period_weights_from_steps(rec_steps, sim.model.steps_per_period)
    # two records of equal spacing d at a time as one captured graph (2 d steps, two observations and sums): the
    # same launches as the plain loop, so the same bits, without a host launch per kernel (B = 1, small batches,
    # the finite-difference batches).  The lattice is host-driven: no capture under uvlm.
    pairs = None
    if use_graph and sim.aero is None:
        if sim._record_pairs is None:
            sim._record_pairs = RecordPairGraphs(sim)
        pairs = sim._record_pairs
        acc, a = pairs.acc, pairs.state
        acc.zero()
    else:
        acc, a = MetricAccumulator(sim), sim.new_state()
    if sim.aero is not None:  # aerodynamics.model = "uvlm": every run starts the vortex lattice from rest
        sim.aero.reset()
    a.assign(sim.initial_state())
    first = a.numpy()
    plan = record_pair_plan(rec_steps, w) if pairs is not None else [("one", k) for k in range(len(rec_steps))]
    uses: dict = {}
    for p in plan:
        if p[0] == "pair":
            key = pairs.key(p[2], float(w[p[1]]), float(w[p[1] + 1]))
            uses[key] = uses.get(key, 0) + 1
    step = 0
    for p in plan:
        k = p[1]
        if p[0] == "pair":
            d, w1, w2 = p[2], float(w[k]), float(w[k + 1])
            pairs.launch(d, w1, w2, capture=uses[pairs.key(d, w1, w2)] >= pairs.MIN_REPLAYS)
            step = int(rec_steps[k + 1])
        else:
            sim.advance(a, int(rec_steps[k]) - step, use_graph=use_graph)
            step = int(rec_steps[k])
            sim.observe_on_device(a, internal_wrench=True, metrics_only=True)
            acc.add(a, w[k])
        if progress is not None:
            progress(step, nsteps)
    sums = acc.numpy()
    last = a.numpy()
    out = acc.metrics(first, last, sums)
    out["weight_N"] = acc.weight_N()
    out["status"] = flag_nonfinite_metrics(last["status"], np.stack(list(sums.values()), axis=1), nsteps)
    return out
