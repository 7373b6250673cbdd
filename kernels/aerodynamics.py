"""Quasi-steady blade-element aerodynamics per unit span (paper sec. V, eq 27).

Section frame (s, n, a) at the leading-edge point P: s spanwise, n normal to the membrane, a in the membrane;
the chord runs from P along e_c = side * a (side = -1 right wing, +1 left wing) for a length c.

- Relative velocity of the aerodynamic centre r_ac = x_ac c e_c:  U = V + Omega x r_ac - R^T wind;  the spanwise
  component is dropped: U_p = (0, U_n, U_a), q = |U_p|; angle of attack alpha = atan2(|U_n|, |U_a|) in [0, 90 deg]
  between the (unsigned) chord line and the flow, valid over the whole stroke including reversal and trailing-edge-first
  motion.
- Stationary term  F_stat = 1/2 rho c q^2 (C_L e_L - C_D u), u = U_p / q, with e_L the unit vector normal to u in the
  (n, a) plane on the side of the plate's normal force -sign(U_n) n (so lift and drag flip consistently with the
  stroke).
  On the chord line (U_n = 0) and on its normal (U_a = 0) the lift direction is undefined and the fitted C_L jumps
  (Dickinson: C_L(0) = 0.027, C_L(90 deg) = 0.101); within a relative band |U_n| or |U_a| <= LIFT_TIE_BAND q (1e-9
  in float64, 1e-4 in float32: far above the round-off of the time laws, far below any resolved angle) the lift takes
  the mean of its two one-sided values, which is zero.  That is the value a trapezoid/Simpson rule needs at a jump
  that falls on a sample (it then integrates the jump exactly), and it makes samples taken exactly at the jump
  instants independent of the rounding of t (e.g. phi = 0, 45, 90 deg on a 200-step grid).
- Rotational circulation  F_rot = rho c^2 q C_rot (side Omega_s) n.  Thin-airfoil theory (Pistolesi's 3/4-chord
  theorem; Fung 1969; Sane & Dickinson 2002): the circulation of a plate in rigid motion is Gamma = pi c w(3/4 c), with
  w the normal velocity relative to the air at 3/4 chord.  The section's velocity field is linear along the chord,
  w(x) = w(x_v c) + Omega c (x - x_v c) (sign per the section's side), so with the stationary term evaluated at the
  velocity point x_v (here the aerodynamic centre x_ac) the pitch-rate part left for the rotational term is
  Omega c (0.75 - x_v): C_rot = pi (0.75 - x_v).  The pitch axis does not enter (the often-quoted pi (0.75 - x0) is
  the same statement for the velocity taken at the pitch axis x0); ``aerodynamics.rotational_coefficient = "auto"``
  (default) sets C_rot = pi (0.75 - center_chord_fraction) per instance, a number overrides it (e.g. a measured
  1.55).  With the potential-flow flat-plate fits (``thin_airfoil``: normal force 2 pi sin(alpha), C_L = pi sin 2a,
  C_D = 2 pi sin^2 a) stationary + rotational then reproduce the thin-airfoil force rho U Gamma for any x_ac (tested).
- Both act at the aerodynamic centre and are carried to P with Ad* (eq 27): moment r_ac x f.
- Added mass  F_add = -(M_add eta_r' - ad*_eta_r(M_add eta_r)) (Kirchhoff form of d(M_add eta)/dt in the moving frame,
  eta_r = twist relative to the air, so a uniform wind and a uniform motion give the same force) with
  the 2-D flat-plate M_add = m22 b b^T + m66 e_s e_s^T, m22 = rho pi c^2 / 4 for the normal velocity of the mid-chord
  b.eta = V_n - side (c/2) Omega_s, m66 = rho pi c^4 / 128 about the mid-chord.  M_add is added to the section inertia
  (the eta_dot part then sits in M_j of (24) and the solve (10) has no algebraic loop; the velocity part in F-bar).
"""

import functools
import math
import types

import numpy as np
import warp as wp

from .data import AeroTerms, Coefficients
from .spatial import spatial

LIFT_TIE_BAND = {wp.float64: 1.0e-9, wp.float32: 1.0e-4}  # relative band |U_n|/q, |U_a|/q of the lift tie-break


def rotational_coefficient_auto(velocity_point_fraction):
    """C_rot = pi (0.75 - x_v) consistent with the stationary term taken at the chord fraction x_v (module
    docstring)."""
    return np.pi * (0.75 - np.asarray(velocity_point_fraction, dtype=np.float64))


def aerodynamics(S, smooth_ties: bool = False):
    """The quasi-steady functions (:func:`_aerodynamics`), one namespace per (S, smooth_ties) however the arguments
    are passed (an lru_cache keys ``f(S)`` and ``f(S, smooth_ties=False)`` apart: the functions would be built
    twice)."""
    return _aerodynamics(S, bool(smooth_ties))


@functools.lru_cache(maxsize=None)
def _aerodynamics(S, smooth_ties: bool):
    """``smooth_ties`` (the differentiable build, warpmoth/gradients.py): inside the tie band the lift and drag are
    the means of their two one-sided branches, each continued analytically across the jump (value: the forward
    build's to the band's relative size; derivative: the mean of the one-sided derivatives, instead of zero)."""
    sp = spatial(S)
    vec3, vec6, mat66 = sp.vec3, sp.vec6, sp.mat66
    zero = S(0.0)
    half = S(0.5)
    vec2 = wp.types.vector(2, S)
    off_l = 7.20 * math.pi / 180.0
    off_d = 9.82 * math.pi / 180.0
    band = S(LIFT_TIE_BAND[S])
    DICKINSON, SINUSOIDAL, WANG = int(Coefficients.DICKINSON), int(Coefficients.SINUSOIDAL), int(Coefficients.WANG)
    STAT, ROT, ADD = int(AeroTerms.STATIONARY), int(AeroTerms.ROTATIONAL), int(AeroTerms.ADDED_MASS)
    two_pi = 2.0 * math.pi  # computed here: Warp evaluates S(2.0 * math.pi) inside a function in float32

    @wp.func
    def force_coefficients(model: int, alpha: S) -> vec2:
        """(C_L, C_D) at alpha in [0, pi/2]: Dickinson et al. 1999 fit, the sinusoidal fits, Wang et al. 2004, or the
        potential-flow flat plate without leading-edge suction (normal force 2 pi sin a: C_L = pi sin 2a, C_D = 2 pi
        sin^2 a)."""
        if model == DICKINSON:
            return vec2(
                S(0.225) + S(1.58) * wp.sin(S(2.13) * alpha - S(off_l)),
                S(1.92) - S(1.55) * wp.cos(S(2.04) * alpha - S(off_d)),
            )
        if model == SINUSOIDAL:
            return vec2(S(1.8) * wp.sin(S(2.0) * alpha), S(1.9) - S(1.5) * wp.cos(S(2.0) * alpha))
        if model == WANG:
            return vec2(S(1.2) * wp.sin(S(2.0) * alpha), S(1.4) - wp.cos(S(2.0) * alpha))
        sa = wp.sin(alpha)
        return vec2(S(math.pi) * wp.sin(S(2.0) * alpha), S(two_pi) * sa * sa)

    @wp.func
    def section_wrench(terms: int, model: int, rho: S, c: S, side: S, x_ac: S, c_rot: S, eta: vec6, wind_local: vec3):
        """(F_stat, F_rot) per unit span in the section frame at P (eq 27, Ad* from the aerodynamic centre)."""
        fs = vec6()
        fr = vec6()
        if rho == zero or c == zero:
            return fs, fr
        r_ac = vec3(zero, zero, side * x_ac * c)
        U = sp.lin(eta) + wp.cross(sp.ang(eta), r_ac) - wind_local
        Un = U[1]
        Ua = U[2]
        q2 = Un * Un + Ua * Ua
        if q2 == zero:
            return fs, fr
        q = wp.sqrt(q2)
        un = Un / q
        ua = Ua / q
        if (terms & STAT) != 0:
            alpha = wp.atan2(wp.abs(Un), wp.abs(Ua))
            cl_cd = force_coefficients(model, alpha)
            eL = vec3(zero, -wp.sign(Un) * wp.abs(ua), wp.abs(un) * wp.sign(Ua))
            if wp.static(smooth_ties):
                lift = cl_cd[0] * eL
                cd = cl_cd[1]
                if wp.abs(Un) <= band * q:  # sides sign(U_n) = +-1 of the chord line
                    cp = force_coefficients(model, wp.atan2(Un, wp.abs(Ua)))
                    cm = force_coefficients(model, wp.atan2(-Un, wp.abs(Ua)))
                    lift = half * (cp[0] - cm[0]) * vec3(zero, -wp.abs(ua), un * wp.sign(Ua))
                    cd = half * (cp[1] + cm[1])
                elif wp.abs(Ua) <= band * q:  # sides sign(U_a) = +-1 of the chord normal
                    cp = force_coefficients(model, wp.atan2(wp.abs(Un), Ua))
                    cm = force_coefficients(model, wp.atan2(wp.abs(Un), -Ua))
                    lift = half * (cp[0] - cm[0]) * vec3(zero, -wp.sign(Un) * ua, wp.abs(un))
                    cd = half * (cp[1] + cm[1])
                f = half * rho * c * q2 * (lift - cd * vec3(zero, un, ua))
            else:
                if wp.abs(Un) <= band * q or wp.abs(Ua) <= band * q:
                    eL = vec3(zero, zero, zero)  # on a jump of the lift: the mean of both sides
                f = half * rho * c * q2 * (cl_cd[0] * eL - cl_cd[1] * vec3(zero, un, ua))
            fs = sp.join(f, wp.cross(r_ac, f))
        if (terms & ROT) != 0:
            f = vec3(zero, rho * c * c * q * c_rot * side * eta[3], zero)
            fr = sp.join(f, wp.cross(r_ac, f))
        return fs, fr

    @wp.func
    def added_mass(terms: int, rho: S, c: S, side: S) -> mat66:
        """Flat-plate 2-D added-mass matrix per unit span at P: m22 b b^T + m66 e_s e_s^T."""
        Ma = mat66()
        if (terms & ADD) == 0 or rho == zero:
            return Ma
        pi = S(math.pi)
        m22 = rho * pi * c * c * S(0.25)
        m66 = rho * pi * c * c * c * c / S(128.0)
        bo = -side * c * half  # b = (0, 1, 0, bo, 0, 0)
        Ma[1, 1] = m22
        Ma[1, 3] = m22 * bo
        Ma[3, 1] = m22 * bo
        Ma[3, 3] = m22 * bo * bo + m66
        return Ma

    @wp.func
    def added_mass_velocity_force(Ma: mat66, eta: vec6, wind_local: vec3) -> vec6:
        """Velocity part of F_add relative to the air: ad*_{eta_r}(M_add eta_r) - M_add (Omega x w, 0), with
        eta_r = eta - (w, 0) the twist relative to the (uniform, steady) wind w in the section frame and
        d(eta_r)/dt = eta_dot + (Omega x w, 0); the eta_dot part -M_add eta_dot is carried by the inertia."""
        eta_r = eta - sp.join(wind_local, vec3(zero, zero, zero))
        return sp.coad(eta_r, Ma * eta_r) - Ma * sp.join(wp.cross(sp.ang(eta), wind_local), vec3(zero, zero, zero))

    @wp.func
    def added_mass_force(Ma: mat66, etadot: vec6, f_vel: vec6) -> vec6:
        """F_add = -(M_add d(eta_r)/dt - ad*_{eta_r}(M_add eta_r)) per unit span at P, from its velocity part."""
        return f_vel - Ma * etadot

    return types.SimpleNamespace(
        section_wrench=section_wrench,
        added_mass=added_mass,
        added_mass_force=added_mass_force,
        added_mass_velocity_force=added_mass_velocity_force,
        force_coefficients=force_coefficients,
    )
