"""The lattice's unsteady validation as figures (issue 22, validation 2-3): the impulsive start against Wagner's
function and harmonic plunge and pitch against Theodorsen's function, k = 0.1-1.  The runs and the references are
those of tests/kernels/test_uvlm.py (imported from there: one place for each case), which asserts the numbers; this
script only draws them.  Writes docs/figures/uvlm_wagner_theodorsen.png.  Usage: python bench/uvlm_figures.py
(~1 min on one CPU thread)."""

import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests"), os.path.join(ROOT, "tests", "kernels")]

import test_uvlm as T  # noqa: E402


def main():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(14, 4.0))
    s4, r4 = T._impulsive_mid_strip(100, 4, 10, 12.0)
    s8, r8 = T._impulsive_mid_strip(100, 8, 10, 12.0)
    ext = 2 * r8 - np.interp(s8, s4, r4)
    ss = np.linspace(0.05, 12, 300)
    ax[0].plot(ss, T.wagner_jones(ss), "k", lw=2, label="Wagner (R. T. Jones' fit)")
    ax[0].plot(s4[1:], r4[1:], ":", label="lattice M = 4")
    ax[0].plot(s8[1:], r8[1:], "--", label="lattice M = 8")
    ax[0].plot(s8[1:], ext[1:], "o", ms=3, label="extrapolate 2 L(8) - L(4)")
    ax[0].set(xlabel="s = 2 U t / c", ylabel="lift / steady lift", ylim=(0.4, 1.05),
              title="impulsive start, AR 100 mid-span strip")  # fmt: skip
    ks = np.array([0.1, 0.25, 0.5, 0.75, 1.0])
    kk = np.linspace(0.05, 1.05, 120)
    a, b = -0.5, 0.5
    for j, (name, fun, ref_of) in enumerate((
        ("plunge h", lambda k, M: T._plunge_mid_strip(k, M),
         lambda k: np.pi * 0.25 * (2 * k) ** 2 - 2 * np.pi * 0.5 * T.theodorsen(k) * 1j * (2 * k)),
        ("pitch about c/4", lambda k, M: T._harmonic_mid_strip(k, M, a0=np.deg2rad(1.0)) / np.deg2rad(1.0),
         lambda k: np.pi * b * b * (1j * 2 * k + b * a * (2 * k) ** 2)
         + 2 * np.pi * b * T.theodorsen(k) * (1 + b * (0.5 - a) * 1j * 2 * k)),
    )):  # fmt: skip
        ref = np.array([ref_of(k) for k in kk])
        lat = []
        for k in ks:
            M = 4 if k <= 0.25 else 8
            lat.append(2 * fun(k, 2 * M) - fun(k, M))
        lat = np.array(lat)
        axa = ax[1 + j]
        axa.plot(kk, np.abs(ref), "k", lw=2, label="Theodorsen |L|")
        axa.plot(ks, np.abs(lat), "o", label="lattice |L| (extrapolated)")
        axb = axa.twinx()
        axb.plot(kk, np.degrees(np.angle(ref)), "C3", lw=1.5, label="Theodorsen phase")
        axb.plot(ks, np.degrees(np.angle(lat)), "s", color="C3", ms=4, label="lattice phase")
        axa.set(xlabel="reduced frequency k = w c / (2 U)", ylabel="lift amplitude per unit (rho = U = c = 1)",
                title=f"harmonic {name}")  # fmt: skip
        axb.set_ylabel("phase (deg)", color="C3")
        err = np.max(np.abs(np.abs(lat) / np.abs([ref_of(k) for k in ks]) - 1))
        ph = np.max(np.abs(np.degrees(np.angle(lat / np.array([ref_of(k) for k in ks])))))
        axa.text(0.05, 0.9, f"max error {100 * err:.2f} %, {ph:.2f} deg", transform=axa.transAxes)
        print(f"{name}: max amplitude error {100 * err:.2f} %, max phase error {ph:.2f} deg")
        h1, l1 = axa.get_legend_handles_labels()
        h2, l2 = axb.get_legend_handles_labels()
        axa.legend(h1 + h2, l1 + l2, fontsize=7, loc="lower right")
    ax[0].legend(fontsize=7)
    for x in ax:
        x.grid(alpha=0.3)
    fig.tight_layout()
    out = os.path.join(ROOT, "docs", "figures", "uvlm_wagner_theodorsen.png")
    fig.savefig(out, dpi=110)
    print("wrote", out)


if __name__ == "__main__":
    main()
