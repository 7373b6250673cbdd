"""Aerodynamic wrench density per unit span (paper sec. V, eq 27).

Slot of the forward sweep for the external wrench density F-bar of each cross-section: returns the
stationary, rotational and added-mass parts separately.  The quasi-steady model itself is the subject
of the aerodynamics work item; until it lands this returns zero wrenches (vacuum), and the simulator
refuses scenes with air_density > 0 so that nothing silently runs without the aerodynamics it asks for.
"""


import functools
import types

import warp as wp

from .spatial import spatial


@functools.lru_cache(maxsize=None)
def aerodynamics(S):
    sp = spatial(S)
    vec6 = sp.vec6

    @wp.func
    def section_wrench(rho: S, c: S, side: S, eta: vec6):
        """(F_stat, F_rot, F_add) per unit span in the section frame (eq 27); vacuum placeholder."""
        return vec6(), vec6(), vec6()

    return types.SimpleNamespace(section_wrench=section_wrench)
