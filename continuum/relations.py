"""Closed-form relations of the granular-pipe physics (shared/SPEC.md §3, §4, §7).

All functions are pure, vectorised over numpy arrays, and in SI units. z grows downward,
downward velocities are positive (SPEC §3).

Equations
---------
- mixture sound speed (SPEC §4.7):            v_s² = γ p / (ρ c (1 − c))
- Carman–Kozeny permeability (SPEC §4.5):     K = (1 − c)³ d² / (180 c²)
- pressure diffusivity (SPEC §4.4):           D = γ p K / ((1 − c) η_a)
- isentropic slope dp/dc, consistent (SPEC §4.6): γ p / (c (1 − c))
  (air carried by the grains, (1 − c)/c of air per unit grain volume, is conserved)
- isentropic slope dp/dc, as the paper draws it:  γ p₀ / (1 − c̄)
- blockage-front speed (SPEC §4.8):           |v_bf| = v⁺ c⁺ / (c_max − c⁺)
- diffusion length:                           ℓ = √(D T)
- Janssen length (SPEC §4.9):                 λ = R / (2 μ K_J)
- regime number of a section (SPEC §7):       L v_s / D  (≳ 10: the air is trapped)
"""
from __future__ import annotations

import numpy as np

# SPEC §3 constants (SI).
GAMMA_AIR = 1.4                     # adiabatic index of air, dimensionless
P0_PA = 1.0e5                       # ambient pressure p₀, Pa
AIR_VISCOSITY_PA_S = 1.85e-5        # η_a, Pa·s
GRAVITY_M_S2 = 9.81                 # g, m/s²
GRAIN_DENSITY_KG_M3 = 2500.0        # ρ, kg/m³
GRAIN_DIAMETER_M = 175e-6           # d, m
C_MAX_ASSUMED = 0.63                # static packing fraction the paper assumes (SPEC §1)
# Numerical cap on c where the air sees it (drag, open fraction 1 − c, face fluxes): a bin
# whose beads overlap its walls can read c > 1; 1 − c is held at 0.05 so drag stays finite.
PARTICLE_FRACTION_CAP = 0.95
TUBE_RADIUS_M = 1.5e-3              # R, m
TUBE_LENGTH_M = 1.25                # L, m


def mixture_sound_speed(c, p=P0_PA, gamma=GAMMA_AIR, rho=GRAIN_DENSITY_KG_M3):
    """Sound speed of the grain–air mixture, m/s: √(γ p / (ρ c (1 − c))) (SPEC §4.7)."""
    c = np.asarray(c, dtype=float)
    return np.sqrt(gamma * np.asarray(p, dtype=float) / (rho * c * (1.0 - c)))


def carman_kozeny(c, d, scale=1.0):
    """s (1 − c)³ d² / (180 c²), m²: the one Carman–Kozeny expression (SPEC §4.5).

    Plain arithmetic, so the same expression serves floats, numpy arrays and compiled code
    (continuum/tube.py compiles it with numba; coupling/_kernels_air.py's
    ``carman_kozeny_bins`` is its compiled per-bin twin, tested equal).
    """
    one_c = 1.0 - c
    return scale * one_c * one_c * one_c * d * d / (180.0 * c * c)


def carman_kozeny_permeability(c, d=GRAIN_DIAMETER_M):
    """Carman–Kozeny permeability K, m², at particle fraction c for bead diameter d (SPEC §4.5)."""
    return carman_kozeny(np.asarray(c, dtype=float), np.asarray(d, dtype=float))


def permeability_m2(c, fixed_m2=None, scale=1.0, d=GRAIN_DIAMETER_M):
    """The permeability choice (SPEC §4.5, §7): K = ``fixed_m2`` everywhere if given, else
    Carman–Kozeny at c; either times ``scale`` (SPEC §7's permeability scaling). m², shape of c."""
    c = np.asarray(c, dtype=float)
    if fixed_m2 is not None:
        return np.full_like(c, fixed_m2 * scale)
    return scale * carman_kozeny_permeability(c, d)


def pressure_diffusivity(K, c, p=P0_PA, gamma=GAMMA_AIR, eta=AIR_VISCOSITY_PA_S):
    """Pressure diffusivity D = γ p K / ((1 − c) η_a), m²/s (SPEC §4.4)."""
    c = np.asarray(c, dtype=float)
    return gamma * np.asarray(p, dtype=float) * np.asarray(K, dtype=float) / ((1.0 - c) * eta)


def isentropic_slope_consistent(c, p=P0_PA, gamma=GAMMA_AIR):
    """dp/dc of air carried with the grains, Pa: γ p / (c (1 − c)) (SPEC §4.6, the physical one)."""
    c = np.asarray(c, dtype=float)
    return gamma * np.asarray(p, dtype=float) / (c * (1.0 - c))


def isentropic_slope_paper(c_mean, p0=P0_PA, gamma=GAMMA_AIR):
    """dp/dc as the paper draws it, Pa: γ p₀ / (1 − c̄) (SPEC §4.6; smaller by a factor c̄)."""
    c_mean = np.asarray(c_mean, dtype=float)
    return gamma * np.asarray(p0, dtype=float) / (1.0 - c_mean)


def blockage_front_speed(v_plus, c_plus, c_max=C_MAX_ASSUMED):
    """|v_bf|, m/s, from grain mass balance across a jam: v⁺ c⁺ / (c_max − c⁺) (SPEC §4.8).

    ``v_plus`` (m/s, downward positive) and ``c_plus`` are taken just above the front.
    """
    c_plus = np.asarray(c_plus, dtype=float)
    return np.asarray(v_plus, dtype=float) * c_plus / (c_max - c_plus)


def diffusion_length(D, T):
    """Diffusion length √(D T), m, for diffusivity D (m²/s) over time T (s)."""
    return np.sqrt(np.asarray(D, dtype=float) * np.asarray(T, dtype=float))


def janssen_length(R, mu_wall, K_janssen):
    """Janssen screening length λ = R / (2 μ K_J), m (SPEC §4.9)."""
    return np.asarray(R, dtype=float) / (2.0 * np.asarray(mu_wall, dtype=float)
                                         * np.asarray(K_janssen, dtype=float))


def regime_number(L, c, K, p=P0_PA, gamma=GAMMA_AIR, rho=GRAIN_DENSITY_KG_M3,
                  eta=AIR_VISCOSITY_PA_S):
    """L v_sound / D for a section of length L, m (SPEC §7).

    ≳ 10: the air cannot drain across the section during a wave's transit (air-controlled
    fronts); ≲ 1: the air drains and fronts run at the grain skeleton's speed.
    """
    return (np.asarray(L, dtype=float) * mixture_sound_speed(c, p, gamma, rho)
            / pressure_diffusivity(K, c, p, gamma, eta))
