"""The paper's figures 5-8 (sec. VII) as PNG files, with matplotlib (imported lazily)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .scene import Scene
from .simulator import Simulator

COMPONENTS = ("stationary", "rotational", "added mass")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def make_figures(scene: Scene, out, periods: float = 5, device: str = "cpu") -> dict[str, Path]:
    """Simulate ``scene`` (free flight, plus tethered for the lift figure) and write fig5..fig8 PNGs into ``out``."""
    from ._io import make_output_folder
    from .scene import SceneError, is_finite_number

    if not (is_finite_number(periods) and 0 < periods <= 1e4):
        raise SceneError(f"periods = {periods!r}: the figures need a number of periods in (0, 10000]")
    plt = _plt()
    out = make_output_folder(out, "figures folder")
    f = scene["kinematics.flap.frequency"]
    spp = scene["numerics.steps_per_period"]
    n_steps = int(round(periods * spp))
    last = (int(np.ceil(periods)) - 1) / f
    t_end_stroke, t_mid_stroke = last + 0.25 / f, last + 0.5 / f  # r = +r0 and r = 0 (r = r0 sin w t)
    rec_t = np.arange(n_steps + 1) / (f * spp)
    snaps = [int(np.argmin(np.abs(rec_t - t))) for t in (t_mid_stroke, t_end_stroke)]
    free = Simulator(scene.with_overrides({"thorax.mode": "free"}), device=device).run(periods=periods, snapshots=snaps)
    teth = Simulator(scene.with_overrides({"thorax.mode": "tethered"}), device=device).run(periods=periods)
    paths = {}
    t = free.time[:, 0] * 1e3

    fig, ax = plt.subplots(figsize=(6.4, 4))
    for k, name in enumerate("xyz"):
        ax.plot(t, free.position[:, 0, k] * 1e3, label=name)
    (
        ax.set_xlabel("time (ms)"),
        ax.set_ylabel("thorax position (mm)"),
        ax.set_title("Fig. 5: thorax position, free flight"),
    )
    ax.legend(), ax.grid(alpha=0.3)
    paths["fig5"] = _save(fig, out / "fig5_thorax_position.png", plt)

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    X = free.node_x[0] * 1e3
    for ax, s, title in zip(axes, range(2), ("middle of the stroke (r = 0)", "end of the stroke (r = r0)")):
        lam = free.internal_wrench[s, 0, 0]  # right wing [N, 6]
        for k, name in enumerate(("torsion (s)", "bending (n)", "bending (a)")):
            ax.plot(X, lam[:, 3 + k] * 1e3, label=name)
        ax.set_title(f"{title}, t = {free.snapshot_time[s, 0] * 1e3:.1f} ms")
        ax.set_xlabel("span position X (mm)"), ax.grid(alpha=0.3)
    axes[0].set_ylabel("internal torque (mN m)"), axes[0].legend()
    fig.suptitle("Fig. 6: internal torque field of the right wing (angular part of Lambda)")
    paths["fig6"] = _save(fig, out / "fig6_internal_torque.png", plt)

    fig, ax = plt.subplots(figsize=(6.4, 4))
    for res, style, mode in ((free, "-", "free"), (teth, "--", "tethered")):
        Fz = res.aero_force[:, 0, 0, :, 2]  # right wing, components
        ax.plot(res.time[:, 0] * 1e3, Fz.sum(-1) * 1e3, "k" + style, label=f"total ({mode})")
        if mode == "free":
            for k, name in enumerate(COMPONENTS):
                ax.plot(res.time[:, 0] * 1e3, Fz[:, k] * 1e3, style, label=f"{name} ({mode})")
    ax.set_xlabel("time (ms)"), ax.set_ylabel("lift of the right wing (mN)"), ax.grid(alpha=0.3)
    ax.set_title("Fig. 7: lift of one wing and its components"), ax.legend(fontsize=8)
    paths["fig7"] = _save(fig, out / "fig7_lift_one_wing.png", plt)

    fig, ax = plt.subplots(figsize=(6.4, 4))
    for k, name in enumerate(("s", "n", "a (flapping axis)")):
        ax.plot(t, free.reaction_wrench[:, 0, 0, 3 + k] * 1e3, label=f"torque about {name}")
    ax.set_xlabel("time (ms)"), ax.set_ylabel("reaction torque (mN m)"), ax.grid(alpha=0.3)
    ax.set_title("Fig. 8: thorax - right wing reaction torques (joint frame)"), ax.legend()
    paths["fig8"] = _save(fig, out / "fig8_reaction_torques.png", plt)
    return paths


def _save(fig, path, plt):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
