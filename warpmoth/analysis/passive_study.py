"""The passive-wing study of docs/passive.md (``warpmoth passive-study``): the hawkmoth with passive torsion and bending
beside the paper's imposed strains, the effect of the air on the deformation (air vs 15 % density: the helium
experiment of Combes & Daniel 2003c) and a stiffness scan for lift per power.  All runs tethered (the paper's lift
figure), the last period of ``periods`` averaged.

Quantities: twist angle theta(X, t) = int_0^X K_X (warpmoth.analysis.strain), its first harmonic's amplitude and phase lead
over the flapping angle r(t) along the span; the tip's out-of-plane deflection = the tip position relative to the
root section, along the root section's normal n (node data of the run); lift, mechanical power, peak flapping
torque from the summary."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from warpmoth.analysis.strain import angle_field, first_harmonic
from warpmoth.core.scene import load_scene
from warpmoth.core.simulator import Simulator

HELIUM_DENSITY_FRACTION = 0.15  # helium at 85 % lower density than air (Combes & Daniel 2003c)


def _last_period(res):
    spp = res.steps_per_period
    steps = res.record_steps
    last = steps[-1]
    return steps >= last - spp


def deformation(res, instance: int = 0) -> dict:
    """Twist amplitude / phase along the span and the tip's out-of-plane deflection of one instance (right wing) over
    the last period of ``res`` (a run with record_nodes including ``instance``)."""
    sel = _last_period(res)
    t = res.time[sel, instance]
    f = float(res.frequency[instance])
    theta = angle_field(res, "torsion")[sel, instance, 0]  # [T, N]
    r = res.joint_angle[sel, instance, 0]
    amp, ph = first_harmonic(t, theta, f, ref=r)
    k = int(np.flatnonzero(res.node_instances == instance)[0])
    R0 = res.node_R[sel, k, 0, 0]  # [T, 3, 3] root section frame (world)
    dp = res.node_p[sel, k, 0, -1] - res.node_p[sel, k, 0, 0]
    local = np.einsum("tji,tj->ti", R0, dp)  # in the root section frame (s, n, a)
    defl = local[:, 1]
    d_amp, d_ph = first_harmonic(t, defl, f, ref=r)
    return {
        "x_m": res.node_x[instance].tolist() if res.node_x is not None else None,
        "twist_amplitude_rad": amp.tolist(),
        "twist_phase_lead_rad": ph.tolist(),
        "tip_twist_amplitude_deg": float(np.degrees(amp[-1])),
        "tip_twist_phase_lead_deg": float(np.degrees(ph[-1])),
        "tip_deflection_amplitude_m": float(d_amp),
        "tip_deflection_peak_m": float(np.abs(defl).max()),
        "tip_deflection_phase_lead_deg": float(np.degrees(d_ph)),
        "t": t.tolist(),
        "tip_twist_rad": theta[:, -1].tolist(),
        "tip_deflection_m": defl.tolist(),
    }


def _run(scene, periods, device, batch=1, params=None):
    sim = Simulator(scene, batch=batch, device=device, params=params)
    return sim.run(periods=periods, record_every=max(1, scene["numerics.steps_per_period"] // 100), snapshots=1,
                   record_nodes=[0])  # fmt: skip


def _metrics(res) -> dict:
    s = res.summary(squeeze=False)
    return {
        "mean_lift_N": s["mean_lift_N"],
        "mean_mechanical_power_W": s["mean_mechanical_power_W"],
        "lift_per_power_N_per_W": s["lift_per_power_N_per_W"],
        "peak_flapping_torque_Nm": s["peak_flapping_torque_Nm"],
        "status": res.status.tolist(),
    }


def run_study(periods: float = 4, device: str = "cpu", nodes: int = 32, scan_points: int = 9, overrides=None) -> dict:
    """Every number of the study (JSON-able).  ``overrides``: scene overrides for both scenes (e.g. a smaller
    numerics.nodes for a quick look)."""
    over = {"thorax.mode": "tethered", "numerics.nodes": nodes, **(overrides or {})}
    imposed = load_scene("hawkmoth", over)
    passive = load_scene("hawkmoth-passive", over)
    out: dict = {"periods": periods, "nodes": nodes, "device": device}
    ri, rp = _run(imposed, periods, device), _run(passive, periods, device)
    out["imposed"] = {**_metrics(ri), **deformation(ri)}
    out["passive"] = {**_metrics(rp), **deformation(rp)}
    rho = float(passive["environment.air_density"])
    air = {}
    for name, frac in (("air", 1.0), ("helium", HELIUM_DENSITY_FRACTION), ("vacuum", 0.0)):
        r = (
            rp
            if frac == 1.0
            else _run(passive.with_overrides({"environment.air_density": rho * frac}), periods, device)
        )
        d = deformation(r)
        air[name] = {
            "air_density": rho * frac,
            **{k: d[k] for k in ("tip_twist_amplitude_deg", "tip_twist_phase_lead_deg", "tip_deflection_amplitude_m",
                                 "tip_deflection_peak_m", "t", "tip_twist_rad", "tip_deflection_m")},
            **_metrics(r),
        }  # fmt: skip
    out["air_effect"] = air
    # stiffness scan: GJ over two decades around the scene's value, three EI levels, one batch (one launch per stage)
    gj0, ei0 = float(passive["elasticity.torsion.stiffness"]), float(passive["elasticity.bending_z.stiffness"])
    gj = gj0 * np.logspace(-1, 1, scan_points)
    ei = ei0 * np.array([0.05, 0.25, 1.0])  # 0.05: the Manduca order of magnitude (EI_eff 2.5e-5 N m^2)
    G, E = np.meshgrid(gj, ei, indexing="ij")
    params = {"elasticity.torsion.stiffness": G.ravel(), "elasticity.bending_z.stiffness": E.ravel()}
    need = int(Simulator(passive, batch=G.size, device=device, params=params).min_steps_per_period().max())
    spp = max(int(passive["numerics.steps_per_period"]), 100 * -(-need // 100))  # RK4 stable for the stiffest design
    scan_scene = passive.with_overrides({"numerics.steps_per_period": spp})
    sim = Simulator(scan_scene, batch=G.size, device=device, params=params)
    rs = sim.run(periods=periods, record_every=max(1, spp // 50))
    m = _metrics(rs)
    out["stiffness_scan"] = {
        "steps_per_period": spp,
        "torsion_stiffness_Nm2": gj.tolist(),
        "bending_stiffness_Nm2": ei.tolist(),
        **{k: np.asarray(v, dtype=float).reshape(G.shape).tolist() for k, v in m.items() if k != "status"},
        "status": np.asarray(m["status"]).reshape(G.shape).tolist(),
    }
    return out


def make_plots(study: dict, out: Path, fmt: str = "png") -> list[Path]:
    """Three figures of the study: twist along the span, air vs helium histories, the stiffness scan."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    paths = []
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4), constrained_layout=True)
    for name, style in (("imposed", "k--"), ("passive", "C0-")):
        d = study[name]
        x = np.asarray(d["x_m"]) * 1e3
        ax[0].plot(x, np.degrees(d["twist_amplitude_rad"]), style, label=name)
        ax[1].plot(x, np.degrees(d["twist_phase_lead_rad"]), style, label=name)
    ax[0].set(xlabel="span position X (mm)", ylabel="twist amplitude (deg)")
    ax[1].set(xlabel="span position X (mm)", ylabel="twist phase lead over r(t) (deg)")
    ax[0].legend(frameon=False)
    fig.suptitle("hawkmoth, tethered: first harmonic of the twist angle along the span")
    paths.append(out / f"passive_twist.{fmt}")
    fig.savefig(paths[-1], dpi=150)
    plt.close(fig)
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4), constrained_layout=True)
    for name, style in (("air", "C0-"), ("helium", "C1-"), ("vacuum", "C7:")):
        d = study["air_effect"][name]
        t = (np.asarray(d["t"]) - d["t"][0]) * 1e3
        ax[0].plot(t, np.degrees(d["tip_twist_rad"]), style, label=f"{name} ({d['air_density']:.2g} kg/m³)")
        ax[1].plot(t, np.asarray(d["tip_deflection_m"]) * 1e3, style)
    ax[0].set(xlabel="time in the period (ms)", ylabel="tip twist (deg)")
    ax[1].set(xlabel="time in the period (ms)", ylabel="tip out-of-plane deflection (mm)")
    ax[0].legend(frameon=False, fontsize=8)
    fig.suptitle("hawkmoth-passive: the air's share of the wing deformation")
    paths.append(out / f"passive_air.{fmt}")
    fig.savefig(paths[-1], dpi=150)
    plt.close(fig)
    s = study["stiffness_scan"]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4), constrained_layout=True)
    lpp = np.asarray(s["lift_per_power_N_per_W"])
    lift = np.asarray(s["mean_lift_N"])
    for j, ei in enumerate(s["bending_stiffness_Nm2"]):
        ax[0].semilogx(s["torsion_stiffness_Nm2"], lpp[:, j], "o-", label=f"EI_0 = {ei:.2g} N m²")
        ax[1].semilogx(s["torsion_stiffness_Nm2"], lift[:, j] * 1e3, "o-")
    ref = study["imposed"]
    ax[0].axhline(ref["lift_per_power_N_per_W"][0], color="k", ls="--", lw=1, label="imposed strains")
    ax[1].axhline(ref["mean_lift_N"][0] * 1e3, color="k", ls="--", lw=1)
    ax[0].set(xlabel="torsional stiffness GJ_0 (N m²)", ylabel="lift per power (N/W)")
    ax[1].set(xlabel="torsional stiffness GJ_0 (N m²)", ylabel="mean lift (mN)")
    ax[0].legend(frameon=False, fontsize=8)
    fig.suptitle("hawkmoth-passive, tethered: stiffness scan (one batch)")
    paths.append(out / f"passive_scan.{fmt}")
    fig.savefig(paths[-1], dpi=150)
    plt.close(fig)
    return paths


def write_study(out, periods: float = 4, device: str = "cpu", nodes: int = 32, fmt: str = "png", overrides=None):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    study = run_study(periods=periods, device=device, nodes=nodes, overrides=overrides)
    from warpmoth.core.fileio import atomic_write_text

    atomic_write_text(out / "passive.json", json.dumps(study, indent=1))
    return study, make_plots(study, out, fmt)
