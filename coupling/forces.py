"""Air force on every particle, split so bin sums are exact (SPEC §4 eq. 9 note, §6).

The whole air force on the grains per unit tube volume is −∂p/∂z (SPEC §4.9). Per bead it is
split into a pressure-gradient part and a drag on the bead's OWN velocity:

    f_i = −V_i ∂p/∂z + K_i (u − v_i),    K_i = β V_i / c,   β = η_a (1 − c)² / K,

with u the interstitial air velocity. Darcy (eq. 3) in the bin, (1 − c)(u − v̄) = −(K/η_a) ∂p/∂z,
gives β (u − v̄) = −(1 − c) ∂p/∂z, hence

    f_i = −(V_i / c) ∂p/∂z + K_i (v̄ − v_i).

Summed over the bin with the volume split V_ij of coupling/binning.py (Σ_i V_ij = c V_bin,
Σ_i V_ij v_i = c V_bin v̄) this is exactly −∂p/∂z V_bin at the instant the fields are refreshed,
while between refreshes each bead is still dragged towards the bin's grain velocity by its own
current velocity (LIGGGHTS evaluates −B_i v_i every step).
With the per-bin ∂p/∂z the mean of its two face gradients, the column sum telescopes:
Σ_i f_i = π R² (p_top_end − p_bottom_end) (z down), to round-off.

Per bead, downward positive: f_i = A_i − B_i v_i with
    A_i = Σ_j V_ij (−G_j + β_j v̄_j) / c_j,    B_i = Σ_j V_ij β_j / c_j,
(c_j floored at ``c_floor`` in nearly empty bins, where the exact sum is then given up; the
gradient there is ≈ 0). In LIGGGHTS (z up) F_z = −A_i − B_i v_z: the per-atom fields of
``fix couple/cfd/force/implicit`` hold the explicit force a_up = −A_i (``dragforce``, z) and the
drag coefficient b = B_i (``Ksl``), and LIGGGHTS adds a_up − b·v every step (coupling/hook.py).

Coupling-interval criterion (checkCouplingInterval-style): the drag relaxation time of a bead is
τ = m_i / B_i = ρ c / β; the refresh interval N Δt must be ≪ τ (and Δt itself < τ for the
explicit drag in the DEM integrator to be stable).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from continuum.relations import GRAIN_DENSITY_KG_M3, PARTICLE_FRACTION_CAP
from coupling import _kernels_air
from coupling.native import kernel as _kernel

# the loop over bins is a compiled kernel (coupling/_kernels_air.py): the hook calls it every
# refresh, where a dozen numpy operations on 40-element arrays cost more than the arithmetic
_force_coefficients = _kernel(_kernels_air, "force_coefficients", __name__)

__all__ = ["bin_force_coefficients", "drag_coefficient_per_volume", "CouplingIntervalCheck",
           "check_coupling_interval"]


def drag_coefficient_per_volume(c, permeability_m2, viscosity_pa_s, c_floor):
    """β = η_a (1 − c)² / K, Pa·s/m² (force per unit mixture volume per unit slip velocity)."""
    c = np.clip(np.asarray(c, dtype=float), c_floor, PARTICLE_FRACTION_CAP)
    return viscosity_pa_s * (1.0 - c) ** 2 / np.asarray(permeability_m2, dtype=float)


def bin_force_coefficients(c, grain_velocity_m_s, pressure_gradient_pa_m, permeability_m2,
                           viscosity_pa_s, c_floor):
    """Per-bin coefficients (per unit particle volume) of the per-bead force, SPEC z down.

    Parameters
    ----------
    c : (n,) array
        Particle fraction per bin.
    grain_velocity_m_s : (n,) array
        Volume-weighted grain velocity v̄ per bin, m/s, downward positive.
    pressure_gradient_pa_m : (n,) array
        ∂p/∂z per bin, Pa/m, z down.
    permeability_m2 : (n,) array
        K per bin, m².
    viscosity_pa_s, c_floor : float

    Returns
    -------
    a_n_m3 : (n,) array
        (−G + β v̄)/c, N per m³ of particle volume (downward positive).
    b_n_s_m4 : (n,) array
        β / c, N·s/m⁴: B_i = Σ_j V_ij b_j is bead i's drag coefficient, N·s/m.
    """
    arrays = [np.asarray(x, dtype=float) for x in (c, grain_velocity_m_s, pressure_gradient_pa_m,
                                                   permeability_m2)]
    return _force_coefficients(*arrays, float(viscosity_pa_s), float(c_floor))


@dataclass(frozen=True)
class CouplingIntervalCheck:
    """Drag relaxation time against the refresh interval.

    Attributes
    ----------
    relaxation_time_s : float
        Smallest τ = ρ c/β over bins with c ≥ c_dense (the packed region), s.
    interval_s : float
        N Δt, s.
    ratio : float
        N Δt / τ; ≪ 1 required (≤ 0.1 reported as ok).
    step_ratio : float
        Δt / τ; must be < 1 for the explicit drag to be stable in the DEM integrator.
    ok : bool
    """

    relaxation_time_s: float
    interval_s: float
    ratio: float
    step_ratio: float
    ok: bool

    def to_mapping(self):
        return {"relaxation_time_s": self.relaxation_time_s, "interval_s": self.interval_s,
                "interval_over_relaxation": self.ratio, "step_over_relaxation": self.step_ratio,
                "ok": self.ok}


def check_coupling_interval(c, permeability_m2, viscosity_pa_s, dt_s, interval_steps,
                            c_floor=0.05, c_dense=0.3, rho_kg_m3=GRAIN_DENSITY_KG_M3,
                            limit=0.1):
    """N Δt against the drag relaxation time τ = ρ c / β of the packed bins (see module doc)."""
    c = np.asarray(c, dtype=float)
    beta = drag_coefficient_per_volume(c, permeability_m2, viscosity_pa_s, c_floor)
    tau = rho_kg_m3 * np.maximum(c, c_floor) / beta
    dense = c >= c_dense
    tau_min = float(np.min(tau[dense])) if np.any(dense) else float(np.min(tau))
    interval = float(dt_s * interval_steps)
    ratio = interval / tau_min
    return CouplingIntervalCheck(tau_min, interval, ratio, float(dt_s) / tau_min, ratio <= limit)
