"""Lab-frame 1D model of the whole tube: hopper, compact column, constriction (issue 7).

The paper's model (SPEC §4) follows one bubble in the frame of its blockage front. This
module solves the same physics on the full 1.25 m tube in the laboratory frame, with a
hopper on top and a constriction at the bottom, so that the intermittent cycle can arise
(or not) by itself.

Equations (SPEC §3 conventions: z downward from the top, downward velocities positive)
-----------------------------------------------------------------------------------------
- grain volume (SPEC §4.1):  ∂c/∂t + ∂(c v)/∂z = 0
- air mass (SPEC §4.2):      ∂m/∂t + ∂(ρ_a q_a)/∂z = S_inj,  m = ρ_a (1 − c)
- isentropic air:            p = p₀ (ρ_a/ρ_a0)^γ
- Darcy (SPEC §4.3):         q_a = (1 − c) v − (K/η_a) ∂p/∂z
- permeability (SPEC §4.5):  Carman–Kozeny K(c), or a constant K
- J closure (SPEC §4.10):    ∂v/∂t + v ∂v/∂z = J ũ (g − (1/(ρ c)) ∂p/∂z),  ũ = (c_max − c)₊
                             (optionally smoothed over a length ℓ_m: (1 − ℓ_m² ∂²_z) ũ = (c_max − c)₊)
- jamming rule:              a face whose velocity would carry grains INTO a cell that is
                             at c_max gets v = 0; a flux that would push a cell above c_max
                             is cut to what fills it exactly. A jammed packing therefore
                             only grows by the shock condition of SPEC §4.8,
                             |v_bf| = v⁺ c⁺ / (c_max − c⁺).

Why air mass + Darcy rather than the pressure equation of SPEC §4.4: the two are the same
physics (§4.4 is §4.2 + §4.3 with one quadratic term dropped), but the air-mass form is
conservative, so the air content of a closed tube is conserved to round-off and the
isentropic link between c and p (dp/dc = γp/(c(1−c)) for air carried by the grains,
SPEC §4.6) comes out of the discretisation instead of being imposed.

Discretisation
--------------
Finite volumes on N cells of width dz: c and m in cells, the grain velocity v on the N+1
faces (face 0 = hopper/tube junction, face N = constriction). Per step:

1. v on faces, explicit: upwind v ∂v/∂z, mobility J (c_max − c̄_face)₊ from the mean of the
   two neighbouring cells, ∂p/∂z centred; then the jamming rule.
2. grain fluxes G = c_upwind v, cut by the jamming limiter (a sweep from the bottom up),
   c updated conservatively.
3. air carried with the grains A = (m/c)_face G (the (1 − c) v part of q_a), explicit; the
   face value from the upwind cell with a Koren-limited slope (second order, bounded).
4. Darcy permeation, linearly implicit (one Newton step of backward Euler: the face fluxes use
   p* + (∂p/∂m) δm, solved as a tridiagonal system), then applied as conservative face fluxes,
   so pressure diffusion does not limit the step.

Time step: dt = cfl · dz / max(|v| + √(J (c_max − c)₊ γ p / (ρ c (1 − c)))), the speed of the
J-closure acoustic wave (the mixture sound speed of SPEC §4.7 scaled by √(J (c_max − c))).

Why ℓ_m exists (a property of the local closure, measured here)
-----------------------------------------------------------------
Into static packing (ũ = 0) the J closure has zero mobility, and linearised about it the
gravity term gives ∂²u/∂t² ≈ c J g ∂u/∂z for the deficit u: a leading edge u ∝ e^{z/ℓ}
advances at s ≈ √(c J g ℓ), faster the smoother it is, with no minimum. With a sharp
(jammed) region ahead the steepest edge the grid holds, ℓ ~ dz, is selected: the first
decompaction front of the local closure (ℓ_m = 0) runs at 4.03, 2.82, 1.97 m/s for
dz = 4, 2, 1 mm (∝ √dz, not converged). With ℓ_m = 20 mm it converges: 12.2, 12.1,
12.06 m/s. ℓ_m is not in SPEC; runs that use it say so.

Boundaries
----------
- top: hopper packing at c_max and pressure p_h (= p₀ by default). The top face follows the
  J closure with the hopper's c_max on its upper side; the grain flux into the tube is
  c_max v₀, capped at the hopper's maximum rate. Air enters from the hopper by Darcy flow
  (ghost pressure p_h half a cell above) plus the air carried with the grains. The hopper's
  air inlet then carries Q_a/(πR²) = q_a,top + q_top (the hopper's volume is fixed).
- bottom (pressure-blind law): the constriction discharges the bottom cell at a Beverloo-type rate
  q_out = q_B (c_N/c_max)^α, q_B = C_B c_max √g (δ − k_B d)^{5/2} / (π R²)
  (Beverloo's circular-orifice law for mass flow W = C_B ρ c √g (δ − k_B d)^{5/2}, with the
  textbook constants C_B = 0.58, k_B = 1.5, α = 1: bulk density). q_B can be given directly
  (``outlet_flux_max_m_s``) — the hook for the law dem/ measures. Outside p = p₀, reached by
  Darcy flow across half a cell; the air in the pores leaves with the grains.
- outlet with air (``outlet_law="air"``, the default; the "ticking hourglass" mechanism of
  Wu, Måløy, Hansen, Ammi & Bideau, PRL 71, 1993): the grain momentum balance (SPEC §4.9, z
  down) in the orifice has the air force −∂p/∂z ≈ (p_o − p_out)/ℓ_o per unit volume, so the
  grains there feel g_eff = g + (p_o − p_out)/(ρ c ℓ_o) — a column pressure BELOW the
  outside reduces it — and Beverloo's √g becomes √g_eff:
      q_out = q_B (c_N/c_max)^α √(max(0, g_eff/g)).
  ℓ_o (``outlet_pressure_length_m``) is the length over which the orifice's pressure drop
  acts; default the aperture δ (physical choice: the converging-flow zone above an orifice is
  about one aperture deep). With ℓ_o = δ = 1.5 mm the depression that stops the outlet is
  only ρ c g ℓ_o ≈ 23 Pa. Air crosses the orifice by Darcy flow through the packing in it,
  area fraction A_o/πR² = (δ/2R)² (``outlet_area_fraction``) over the length ℓ_o, in series
  with the half cell above: conductance K/(η (dz/2 + ℓ_o πR²/A_o)) per unit tube section.
  p_o is the pressure at the orifice entrance from that series split:
  p_o − p_out = φ (p_N − p_out), φ = (ℓ_o πR²/A_o)/(dz/2 + ℓ_o πR²/A_o). The pore air also
  leaves with the grains (m_N/c_N per grain volume), so the air budget closes to round-off.
  Because 23 Pa is tiny against the column's acoustic pressures the law is stiff; it is solved
  backward-Euler with the bottom cell's grain and air update (bisection on a monotone scalar
  equation, :func:`outlet_air_flux`). Optional hysteresis: once stopped, restart only when
  g_eff/g ≥ ``outlet_restart_g_ratio`` (arch strength; 0 = Beverloo, no hysteresis).
  ``outlet_law="beverloo"`` keeps the pressure-blind law above, with p_out half a cell below.
- optional forcing: a periodic air mass source in one cell near the outlet (injection and
  suction, SPEC §2 last item).

What the air outlet does (measured, see the report of issue 7): it throttles — the bottom
cell's pressure settles within the ≈ 23 Pa stopping depression and q̄ falls below q_B (by
≈ 10 % at the base parameters, to 0.16 q_B with a 1 %-area orifice) — with sub-millisecond
outlet stops, but no whole-tube cycle: the Darcy leak through the orifice refills the bottom
within ≈ 30 µs (the bottom cell's relaxation time dz ℓ_eff (1 − c) η_a/(γ p K)), far faster
than a column-scale depression can build there. A further structural reason: the J closure
has no steady flowing state with ũ > 0 (it accelerates unless ∂p/∂z = ρ c g), so flow in the
tube is always cell-scale stop-and-go.
- ``closed_ends=True`` shuts both ends for grains and air (conservation tests).

Candidate mechanisms of a whole-tube cycle (measured for issue 7; ``--compare``, ``--scan``)
-------------------------------------------------------------------------------------------
(a) The arch at the constriction as a hysteretic outlet (``outlet_restart_g_ratio`` = r, an
    arch strength in units of g_eff/g; not from SPEC or DEM — SPEC §6 only says cohesion is
    the knob). Its hold time is bimodal, with nothing in between: for r up to ≈ 1.1 (base)
    every stop ends within ≈ 2 ms (the orifice's Darcy leak refills the bottom cell in
    ≈ 30 µs, and a still-flowing column keeps g_eff/g swinging over ≈ −0.3…1.9); for
    r ≳ 1.15 the first stop is final. Reason: once the outlet is blocked the column comes to
    rest and its pressure relaxes monotonically to p₀ (pressure diffusion), so g_eff/g → 1
    and the only excursion above 1 is the ≈ 10 % overshoot of the compaction right after the
    stop. No slow restart clock exists, so (a) cannot hold a blockage for ≳ L/|v_bf|.
    r → 0 gives back the plain law exactly (tested). Not needed for the cycle below.
(b) A closure with a flowing state. With ℓ_m = 20 mm the whole column does flow, steadily;
    at the paper's J = 450 and Carman–Kozeny K it never jams: the depression it builds
    (a few 100 Pa) keeps ∂p/∂z below ρ c g (the J closure decelerates only above it) on all
    but ≈ 0.1 % of faces and frames. A rate-independent Janssen resistance was not added:
    J ũ already is the fraction of the weight the walls do not carry, and a rate-independent
    term cannot give a flowing steady state either.
(c) The J closure's own air-driven instability, once the outlet does not cap the flux
    (δ = 3 mm: q_B ≈ 0.063 m/s, the circular-orifice equivalent of the experiment's largest
    q̄ ≈ 0.08 m/s) and the air cannot drain across a flowing band (K scaled ×0.1–0.3, NAMED).
    - J = 450: a train of bands rising from the outlet, T ≈ 0.02–0.06 s, several in the tube
      at once, so the tube never stops as a whole.
    - J = 30–100 (J is SPEC's adjustable parameter; the paper's 450 is not a measurement),
      K ×0.1–0.2, ℓ_m = 20 mm: the WHOLE-TUBE CYCLE, one band per period and the tube
      static in between. Base cycle J = 60, K ×0.1, ℓ_m = 20 mm, δ = 3 mm: flow starts at
      the bottom, a decompaction front runs up at ≈ 7.8 m/s (same at δ = 2.75 mm, i.e.
      independent of q̄), the blockage front follows from the bottom at ≈ 13–21 m/s (growing
      with q̄), grains move at ≈ 0.18 m/s, δp falls to −3 kPa at 950 mm and −8 kPa at
      200 mm, overshoots above p₀ after blockage, T_f shrinks toward the top (0.10 s at
      950 mm → 0.028 s at 200 mm), δp/δc ≈ γp₀/(c(1−c)), ⟨Q_a⟩/(πR²) ≈ q̄/c̄ within 4 %,
      T ≈ 0.13–0.15 s. The same at dz = 4 and 2 mm within 7 % (tested); at 1 mm T is
      ≈ 17 % shorter. The air outlet law lengthens and cleans the cycle (the band's
      depression throttles the orifice to ≈ 15 % of q_B, which recovers as it relaxes), but
      is not its trigger: with the pressure-blind outlet the bands remain (T ≈ 0.07–0.1 s).
      At Carman–Kozeny K (same J, δ, ℓ_m) the column flows continuously.
    It is a TRANSIENT: it lasts the first ≈ 3–4 s after the outlet opens (≈ 25 cycles).
    Over (L/2)²/D ≈ 8.5 s (K ×0.1) the mean depression of the column relaxes (⟨δp⟩ at 700 mm
    −1.4 kPa → −20 Pa) and the column decompacts (c̄ 0.6276 → 0.6246 over 10 s); at
    27–30 s the same case is a train of several bands at once (swing 0.35, T ≈ 0.05 s).
    J = 30 and ℓ_m = 0 behave the same way (measured over 10 s).
    What it does not reproduce: a cycle that persists; K ×0.1–0.2 is needed (so
    √(D T) ≈ 0.08 m ≪ L/2, where the experiment has √(D T) ~ L/2); T is ≈ 2× short and
    grows (not falls) with q̄; δp is ≈ 3× too deep; T_f/T near the top is ≈ 0.3 (experiment
    0.1); while it lasts ⟨δp⟩ is a mean depression of ≈ 1.4 kPa (experiment within 25 Pa).
    See the cycle table of ``--compare``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from continuum import relations as rel
from continuum.validate import ParameterError, require_choice, require_positive, require_range

__all__ = ["TubeParams", "TubeState", "TubeResult", "TubeStepper", "advance_tube",
           "beverloo_flux_m_s", "initial_static_column", "state_from_profiles", "run_tube",
           "air_density_at", "pressure_from_state", "analyse_tube", "COMPARISON_CASES",
           "comparison_row", "observations_table", "cycle_table", "cases_table", "PROBE_HEIGHTS_M"]

# Reference air density at p₀ (kg/m³; dry air at 20 °C). Air inertia is neglected, so only
# ratios ρ_a/ρ_a0 enter the dynamics; the value sets the unit of the air-mass bookkeeping.
AIR_DENSITY_P0_KG_M3 = 1.204

# Classical Beverloo constants for a circular orifice (Beverloo, Leniger & van de Velde 1961;
# Nedderman, "Statics and kinematics of granular materials", §10): C = 0.58, k = 1.5.
BEVERLOO_COEFFICIENT = 0.58
BEVERLOO_K = 1.5

# A cell counts as jammed when its deficit below c_max is under this (dimensionless). The
# limiter fills cells to c_max exactly, so the tolerance only absorbs round-off.
JAM_TOLERANCE = 1e-12

# Outlet laws (TubeParams.outlet_law) and their kernel codes.
OUTLET_LAWS = ("air", "beverloo")


def beverloo_flux_m_s(aperture_m: float, c_max: float = rel.C_MAX_ASSUMED,
                      tube_radius_m: float = rel.TUBE_RADIUS_M,
                      grain_diameter_m: float = rel.GRAIN_DIAMETER_M,
                      coefficient: float = BEVERLOO_COEFFICIENT, k: float = BEVERLOO_K,
                      gravity_m_s2: float = rel.GRAVITY_M_S2) -> float:
    """Superficial grain velocity through the constriction, m/s (Beverloo-type law).

    q_B = C c_max √g (δ − k d)^{5/2} / (π R²): the Beverloo mass flow W = C ρ c √g (δ − k d)^{5/2}
    divided by ρ π R². Returns 0 when δ ≤ k d (the aperture blocks).
    """
    free = aperture_m - k * grain_diameter_m
    if free <= 0.0:
        return 0.0
    return coefficient * c_max * math.sqrt(gravity_m_s2) * free ** 2.5 / (math.pi * tube_radius_m ** 2)


@dataclass(frozen=True)
class TubeParams:
    """Parameters of the full-tube model (SI units; defaults from SPEC §1, §3, §5).

    Attributes
    ----------
    tube_length_m, tube_radius_m : float
        L and R of the tube (SPEC §1).
    cell_size_m : float
        Finite-volume cell width dz, m (2 mm like the paper's mesh, SPEC §5).
    mobility_prefactor : float
        J of the closure (SPEC §4.10), dimensionless; the paper's default 450.
    c_max : float
        Static packing fraction (SPEC §1: 0.63 assumed).
    permeability_m2 : float or None
        Constant permeability K, m²; None uses Carman–Kozeny K(c) (SPEC §4.5).
    permeability_scale : float
        Multiplies K (either form); sweeps and the low-K sound-speed limit use it.
    gravity_m_s2, grain_density_kg_m3, grain_diameter_m, gamma, p0_pa, air_viscosity_pa_s
        SPEC §3 constants.
    outlet_aperture_m : float
        Constriction aperture δ, m (SPEC §1: 1–2 mm in the compact regime).
    outlet_flux_max_m_s : float or None
        q_B of the outlet law, m/s; None computes it from δ with Beverloo's law.
    beverloo_coefficient, beverloo_k : float
        C_B and k_B of that law.
    outlet_density_exponent : float
        α in q_out = q_B (c_bottom/c_max)^α (both outlet laws).
    outlet_law : {"air", "beverloo"}
        "air" (default): the "ticking hourglass" law q_out = q_B (c_b/c_max)^α √(max(0, g_eff/g)),
        g_eff = g + (p_o − p_out)/(ρ c_b ℓ_o), solved implicitly with the bottom cell, and the
        air through the orifice by Darcy flow with the orifice's conductance. "beverloo": the
        pressure-blind law q_B (c_b/c_max)^α with p₀ half a cell below the bottom cell.
    outlet_pressure_length_m : float or None
        ℓ_o, m: the length over which the pressure difference across the orifice acts on the
        grains in it, and the length of the orifice's Darcy resistance. None: the aperture δ
        (physical choice: the converging flow zone above an orifice is about one aperture deep).
    outlet_area_fraction : float or None
        Open area of the orifice over the tube section; None: (δ/2R)², capped at 1 (circular
        orifice of diameter δ, as in the Beverloo law used for q_B).
    outlet_restart_g_ratio : float
        Jamming hysteresis of the "air" law: once stopped (g_eff ≤ 0), the outlet restarts
        only when g_eff/g reaches this value (an arch over the orifice must be loaded beyond
        its strength to break; > 1 means an overpressure above p_out is needed). 0 (default):
        no hysteresis, as in Beverloo's law. Not from SPEC or DEM: runs that use it say so.
    hopper_flux_max_m_s : float or None
        Maximum superficial grain flux the hopper supplies, m/s (None: unlimited).
    hopper_pressure_pa : float or None
        Hopper pressure p_h, Pa (None: p₀).
    closed_ends : bool
        Shut both ends to grains and air.
    forcing_amplitude_m_s : float
        Amplitude of the periodic air injection (+)/suction (−) near the outlet, as a
        superficial air volume flux at p₀, m/s (0: no forcing).
    forcing_period_s : float
        Period of that forcing, s.
    forcing_height_m : float
        z of the injection cell, m below the top (default 10 mm above the outlet).
    mobility_length_m : float
        ℓ_m, m: if > 0 the deficit entering the mobility, J (c_max − c), is smoothed over ℓ_m
        ((1 − ℓ_m² ∂²/∂z²) ũ = c_max − c). 0 (default) is the paper's local closure. The
        local closure's decompaction front is a pulled front whose speed is set by the
        steepness of its leading edge, i.e. by the cell size; ℓ_m gives it a physical scale.
    cfl : float
        Courant number of the explicit part (≤ 0.9).
    dt_max_s : float
        Upper bound on the time step, s.
    """

    tube_length_m: float = rel.TUBE_LENGTH_M
    tube_radius_m: float = rel.TUBE_RADIUS_M
    cell_size_m: float = 2e-3
    mobility_prefactor: float = 450.0
    c_max: float = rel.C_MAX_ASSUMED
    permeability_m2: float | None = None
    permeability_scale: float = 1.0
    gravity_m_s2: float = rel.GRAVITY_M_S2
    grain_density_kg_m3: float = rel.GRAIN_DENSITY_KG_M3
    grain_diameter_m: float = rel.GRAIN_DIAMETER_M
    gamma: float = rel.GAMMA_AIR
    p0_pa: float = rel.P0_PA
    air_viscosity_pa_s: float = rel.AIR_VISCOSITY_PA_S
    outlet_aperture_m: float = 1.5e-3
    outlet_flux_max_m_s: float | None = None
    beverloo_coefficient: float = BEVERLOO_COEFFICIENT
    beverloo_k: float = BEVERLOO_K
    outlet_density_exponent: float = 1.0
    outlet_law: str = "air"
    outlet_pressure_length_m: float | None = None
    outlet_area_fraction: float | None = None
    outlet_restart_g_ratio: float = 0.0
    hopper_flux_max_m_s: float | None = None
    hopper_pressure_pa: float | None = None
    closed_ends: bool = False
    forcing_amplitude_m_s: float = 0.0
    forcing_period_s: float = 0.25
    forcing_height_m: float | None = None
    mobility_length_m: float = 0.0
    cfl: float = 0.5
    dt_max_s: float = 1e-4

    def __post_init__(self):
        require_range("tube_length_m", self.tube_length_m, 0.0, 100.0, lo_open=True)
        require_range("tube_radius_m", self.tube_radius_m, 0.0, 0.1, lo_open=True)
        require_range("cell_size_m", self.cell_size_m, 1e-5, self.tube_length_m / 8.0)
        require_range("mobility_prefactor", self.mobility_prefactor, 0.0, 1e5)
        require_range("c_max", self.c_max, 0.3, 0.74)
        if self.permeability_m2 is not None:
            require_range("permeability_m2", self.permeability_m2, 0.0, 1e-6, lo_open=True)
        require_range("permeability_scale", self.permeability_scale, 0.0, 1e6, lo_open=True)
        require_range("gravity_m_s2", self.gravity_m_s2, 0.0, 100.0)
        require_positive("grain_density_kg_m3", self.grain_density_kg_m3)
        require_range("grain_diameter_m", self.grain_diameter_m, 0.0, 0.01, lo_open=True)
        require_range("gamma", self.gamma, 1.0, 2.0)
        require_positive("p0_pa", self.p0_pa)
        require_positive("air_viscosity_pa_s", self.air_viscosity_pa_s)
        require_range("outlet_aperture_m", self.outlet_aperture_m, 0.0, 2.0 * self.tube_radius_m)
        if self.outlet_flux_max_m_s is not None:
            require_range("outlet_flux_max_m_s", self.outlet_flux_max_m_s, 0.0, 10.0)
        require_range("beverloo_coefficient", self.beverloo_coefficient, 0.0, 5.0)
        require_range("beverloo_k", self.beverloo_k, 0.0, 10.0)
        require_range("outlet_density_exponent", self.outlet_density_exponent, 0.0, 10.0)
        require_choice("outlet_law", self.outlet_law, OUTLET_LAWS)
        if self.outlet_pressure_length_m is not None:
            require_range("outlet_pressure_length_m", self.outlet_pressure_length_m, 1e-6, 0.1)
        if self.outlet_area_fraction is not None:
            require_range("outlet_area_fraction", self.outlet_area_fraction, 0.0, 1.0, lo_open=True)
        require_range("outlet_restart_g_ratio", self.outlet_restart_g_ratio, 0.0, 10.0)
        if self.hopper_flux_max_m_s is not None:
            require_range("hopper_flux_max_m_s", self.hopper_flux_max_m_s, 0.0, 10.0)
        if self.hopper_pressure_pa is not None:
            require_positive("hopper_pressure_pa", self.hopper_pressure_pa)
        require_choice("closed_ends", self.closed_ends, (True, False))
        require_range("forcing_amplitude_m_s", self.forcing_amplitude_m_s, -1.0, 1.0)
        require_positive("forcing_period_s", self.forcing_period_s)
        if self.forcing_height_m is not None:
            require_range("forcing_height_m", self.forcing_height_m, 0.0, self.tube_length_m)
        require_range("mobility_length_m", self.mobility_length_m, 0.0, 1.0)
        require_range("cfl", self.cfl, 0.0, 0.9, lo_open=True)
        require_positive("dt_max_s", self.dt_max_s)

    # Derived quantities -------------------------------------------------------------------
    @property
    def n_cells(self) -> int:
        """Number of cells, N = round(L/dz) (dz is adjusted so N dz = L exactly)."""
        return max(8, int(round(self.tube_length_m / self.cell_size_m)))

    @property
    def dz_m(self) -> float:
        return self.tube_length_m / self.n_cells

    @property
    def q_outlet_max_m_s(self) -> float:
        """q_B of the outlet law, m/s (0 if the ends are closed)."""
        if self.closed_ends:
            return 0.0
        if self.outlet_flux_max_m_s is not None:
            return float(self.outlet_flux_max_m_s)
        return beverloo_flux_m_s(self.outlet_aperture_m, self.c_max, self.tube_radius_m,
                                 self.grain_diameter_m, self.beverloo_coefficient,
                                 self.beverloo_k, self.gravity_m_s2)

    @property
    def orifice_length_m(self) -> float:
        """ℓ_o, m (the aperture δ unless given)."""
        if self.outlet_pressure_length_m is not None:
            return float(self.outlet_pressure_length_m)
        return float(self.outlet_aperture_m)

    @property
    def orifice_area_fraction(self) -> float:
        """Open area of the orifice / tube section (δ/2R)², capped at 1, unless given."""
        if self.outlet_area_fraction is not None:
            return float(self.outlet_area_fraction)
        return min(1.0, (self.outlet_aperture_m / (2.0 * self.tube_radius_m)) ** 2)

    @property
    def p_hopper_pa(self) -> float:
        return self.p0_pa if self.hopper_pressure_pa is None else float(self.hopper_pressure_pa)

    def permeability_at(self, c):
        """K(c), m² (constant or Carman–Kozeny, times ``permeability_scale``)."""
        c = np.asarray(c, dtype=float)
        if self.permeability_m2 is not None:
            return np.full_like(c, self.permeability_m2 * self.permeability_scale)
        return self.permeability_scale * rel.carman_kozeny_permeability(c, self.grain_diameter_m)

    def replace(self, **changes) -> "TubeParams":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["q_outlet_max_m_s"] = self.q_outlet_max_m_s
        d["n_cells"] = self.n_cells
        return d


@dataclass
class TubeState:
    """Instantaneous state: cells (c, m, p) and faces (v). Arrays are modified in place.

    c : (N,) particle fraction; m : (N,) air mass per tube volume, kg/m³;
    p : (N,) absolute pressure, Pa; v : (N+1,) grain velocity at faces, m/s (down +).
    """

    c: np.ndarray
    m: np.ndarray
    p: np.ndarray
    v: np.ndarray
    time_s: float = 0.0


def air_density_at(p_pa, params: TubeParams):
    """Isentropic air density ρ_a0 (p/p₀)^{1/γ}, kg/m³."""
    return AIR_DENSITY_P0_KG_M3 * (np.asarray(p_pa, dtype=float) / params.p0_pa) ** (1.0 / params.gamma)


def pressure_from_state(c, m, params: TubeParams):
    """p = p₀ (m/((1 − c) ρ_a0))^γ, Pa."""
    rho_a = np.asarray(m, dtype=float) / (1.0 - np.asarray(c, dtype=float))
    return params.p0_pa * (rho_a / AIR_DENSITY_P0_KG_M3) ** params.gamma


def state_from_profiles(c, p, v_faces, params: TubeParams, time_s: float = 0.0) -> TubeState:
    """Build a state from c (N,), p (N,) Pa and face velocities (N+1,) m/s."""
    c = np.array(c, dtype=float)
    p = np.array(p, dtype=float)
    v = np.array(v_faces, dtype=float)
    n = params.n_cells
    if c.shape != (n,) or p.shape != (n,) or v.shape != (n + 1,):
        raise ParameterError("state shapes", (c.shape, p.shape, v.shape),
                             f"c, p of shape ({n},) and v of shape ({n + 1},)")
    if np.any(c <= 0.0) or np.any(c > params.c_max + 1e-12):
        raise ParameterError("particle_fraction", f"[{c.min()}, {c.max()}]",
                             f"(0, c_max = {params.c_max}]")
    if np.any(p <= 0.0):
        raise ParameterError("pressure_pa", float(p.min()), "> 0")
    m = air_density_at(p, params) * (1.0 - c)
    return TubeState(c=c, m=m, p=pressure_from_state(c, m, params), v=v, time_s=time_s)


def initial_static_column(params: TubeParams) -> TubeState:
    """The column at rest: c = c_max everywhere, v = 0, p = p₀ (the outlet opens at t = 0)."""
    n = params.n_cells
    return state_from_profiles(np.full(n, params.c_max), np.full(n, params.p0_pa),
                               np.zeros(n + 1), params)


# ------------------------------------------------------------------------------------------
# Kernels (pure: arrays and scalars in, arrays modified in place / returned)
# ------------------------------------------------------------------------------------------
@njit(cache=True)
def _eos_pressure(m, c, p0, rho_a0, gamma):
    return p0 * ((m / (1.0 - c)) / rho_a0) ** gamma


@njit(cache=True)
def _permeability(c, k_const, k_scale, d):
    """K at particle fraction c, m²: constant if k_const > 0, else Carman–Kozeny."""
    if k_const > 0.0:
        return k_const * k_scale
    one_c = 1.0 - c
    return k_scale * one_c * one_c * one_c * d * d / (180.0 * c * c)


@njit(cache=True)
def _air_per_grain_face(m, c, f, downward, mu_hopper):
    """Air mass per grain volume m/c on inner face f (between cells f−1 and f), kg/m³.

    Upwind cell with a Koren-limited slope (κ = 1/3 where smooth, TVD: bounded by its
    neighbours, so m stays positive), as the bubble model's second-order scheme does
    (continuum/bubble.py); first-order upwind next to the bottom end or an empty cell. The
    hopper above face 0 holds ``mu_hopper``. First-order upwind here added a numerical
    diffusion v dz/2 to the air carried with the grains (issue 14).
    """
    n = c.shape[0]
    if downward:
        up, far, down = f - 1, f - 2, f
    else:
        up, far, down = f, f + 1, f - 1
    if c[up] <= 0.0:
        return 0.0
    mu_up = m[up] / c[up]
    if far >= n or c[down] <= 0.0 or (far >= 0 and c[far] <= 0.0):
        return mu_up
    mu_far = mu_hopper if far < 0 else m[far] / c[far]
    d_up = mu_up - mu_far
    d_down = m[down] / c[down] - mu_up
    a = 2.0 * d_up
    b = (d_up + 2.0 * d_down) * (1.0 / 3.0)
    e = 2.0 * d_down
    return mu_up + 0.5 * (max(0.0, min(min(a, b), e)) + min(0.0, max(max(a, b), e)))


@njit(cache=True)
def outlet_air_flux(q_b, c_max, alpha, rho, g, p0, rho_a0, gamma, ell_o, phi,
                    c_b, m_b, g_in, a_in, r):
    """Superficial grain flux through the orifice with the air ("ticking hourglass") law, m/s.

    Solves q = Q(c', p'(q)) by bisection, backward Euler in the bottom cell: c', m' are the
    bottom cell's particle fraction and air mass after the step if the outlet discharges q
    (grains leave carrying their pore air m_b/c_b; the inflow from above is g_in, carrying
    a_in, capped so the cell fills to c_max at most), p' = EOS(c', m'), and
        Q = q_B (c'/c_max)^α √(max(0, g_eff/g)),  g_eff = g + φ (p' − p₀)/(ρ c' ℓ_o),
    φ (p' − p₀) being the pressure drop across the orifice itself (the rest of p' − p₀ is lost
    over the half cell above it, in series). Q decreases with q (more outflow → lower c', p'),
    so q − Q(q) is increasing and the root in [0, Q(0)] is unique. Implicit because with
    ℓ_o ~ δ a depression of only ρ c g ℓ_o ≈ 23 Pa stops the outlet: explicitly the loop gain
    (∂Q/∂p)(∂p/∂c) dt/dz would exceed 1 at the acoustic time step.

    Parameters are SI scalars; ``r`` = dt/dz. Returns q ≥ 0.
    """
    # Q(q) evaluated at a trial q; inline to keep numba happy with closures
    lo = 0.0
    hi = -1.0
    for it in range(64):
        if it == 0:
            q = 0.0
        elif hi < 0.0:
            break
        else:
            q = 0.5 * (lo + hi)
        gin = g_in
        ain = a_in
        if gin > 0.0:
            cap = q + (c_max - c_b) / r
            if gin > cap:
                scale = cap / gin if cap > 0.0 else 0.0
                gin = gin * scale
                ain = ain * scale
        c_new = c_b + r * (gin - q)
        m_new = m_b + r * (ain - q * m_b / c_b)
        if c_new <= 1e-6 or m_new <= 0.0:
            Q = 0.0
        else:
            pn = p0 * ((m_new / (1.0 - c_new)) / rho_a0) ** gamma
            ratio = 1.0 + phi * (pn - p0) / (rho * c_new * g * ell_o)
            Q = q_b * (c_new / c_max) ** alpha * math.sqrt(ratio) if ratio > 0.0 else 0.0
        if it == 0:
            if Q <= 0.0:
                return 0.0
            hi = Q
            # the cell cannot give more than it holds
            cmax_out = (c_b + r * max(g_in, 0.0)) / r
            if hi > cmax_out:
                hi = cmax_out
            continue
        if q - Q > 0.0:
            hi = q
        else:
            lo = q
        if hi - lo <= 1e-13 * hi:
            break
    return 0.5 * (lo + hi)


@njit(cache=True)
def outlet_g_ratio(p_bottom, c_bottom, p_out, rho, g, ell_o, phi):
    """g_eff/g = 1 + φ (p_bottom − p_out)/(ρ c g ℓ_o) of the air outlet law (not clipped)."""
    return 1.0 + phi * (p_bottom - p_out) / (rho * c_bottom * g * ell_o)


@njit(cache=True, fastmath=True)
def advance_tube(c, m, p, v, t, t_end,
                 dz, J, c_max, g, rho, gamma, p0, rho_a0, eta, k_const, k_scale, d,
                 q_out_max, out_alpha, q_hopper_max, p_hopper, closed,
                 forcing_amp, forcing_period, forcing_cell, mob_len, cfl, dt_max,
                 out_law, ell_o, area_o, restart_ratio,
                 work, accum, darcy_face_accum, outlet_state):
    """Advance the tube state from t to t_end in place; return (t, n_steps).

    Compiled with fastmath (≈ 25 % faster): re-association only changes round-off, and
    conservation does not depend on it, because every face flux is computed once and then
    added to one cell and subtracted from its neighbour.

    Parameters
    ----------
    c, m, p : (N,) float arrays
        Particle fraction, air mass per tube volume (kg/m³), pressure (Pa); updated in place.
    v : (N+1,) float array
        Grain velocity on faces, m/s, downward positive; updated in place.
    t, t_end : float
        Current and target time, s.
    dz .. dt_max : float
        Cell size (m), J, c_max, g (m/s²), ρ (kg/m³), γ, p₀ (Pa), ρ_a0 (kg/m³), η_a (Pa s),
        constant K (m², ≤ 0 → Carman–Kozeny), K scale, d (m), q_B (m/s), α, hopper max flux
        (m/s, < 0 → unlimited), p_h (Pa), closed (0/1), forcing amplitude (m/s), period (s),
        forcing cell index (< 0 → none), mobility smoothing length (m), Courant number,
        dt cap (s).
    out_law, ell_o, area_o, restart_ratio : int, float
        Outlet law (0: pressure-blind Beverloo, 1: air law, see :func:`outlet_air_flux`),
        ℓ_o (m), open area fraction of the orifice, restart threshold of g_eff/g.
    work : (14, N+1) float array
        Scratch space.
    accum : (8,) float array
        Running time integrals, added to: [0] ∫G_out dt (m), [1] ∫G_top dt (m),
        [2] ∫ air mass flux in at the top dt (kg/m²), [3] ∫ air mass flux out at the bottom dt,
        [4] ∫ injected air mass dt (kg/m²), [5] ∫ Darcy mass flux at the top dt (kg/m²,
        downward positive), [6] ∫ top air volume flux at hopper conditions dt (m),
        [7] elapsed time (s).
    darcy_face_accum : (N+1,) float array
        ∫ (Darcy mass flux / ρ_a) dt per face (m), downward positive.
    outlet_state : (5,) float array
        [0] 1 while the outlet is blocked (q_out = 0), else 0 (kept across calls for the
        restart threshold); [1] number of blockages (added to); [2] ∫ outlet-blocked dt (s);
        [3] longest single blockage so far (s); [4] duration of the current/last blockage (s).
    """
    n = c.shape[0]
    vn = work[0]
    G = work[1]
    A = work[2]
    T = work[3]
    pst = work[4]
    beta = work[5]
    sub = work[6]
    dia = work[7]
    sup = work[8]
    rhs = work[9]
    F = work[10]
    rho_air_cell = work[11]
    deficit = work[12]
    dia2 = work[13]
    a_s = (mob_len / dz) ** 2
    # air law: the orifice's Darcy resistance per unit K/η, in tube-section units, is
    # ℓ_o/area_o, in series with the half cell above it; φ is the orifice's share of the
    # pressure drop between the bottom cell and the outside.
    r_orifice = ell_o / area_o if out_law == 1 else 0.0
    phi = r_orifice / (0.5 * dz + r_orifice) if out_law == 1 else 1.0
    rho_h = rho_a0 * (p_hopper / p0) ** (1.0 / gamma)
    n_steps = 0
    r_half = 0.5 * dz
    while t < t_end - 1e-14:
        # ---- deficit entering the mobility (cells, deficit[n] = hopper's 0) ----------------
        for i in range(n):
            deficit[i] = c_max - c[i] if c[i] < c_max else 0.0
        if a_s > 0.0:
            # (1 − ℓ² ∂zz) ũ = u, zero-gradient ends (Thomas, constant coefficients)
            for i in range(n):
                dia2[i] = 1.0 + a_s * (2.0 if 0 < i < n - 1 else 1.0)
            for i in range(1, n):
                w = -a_s / dia2[i - 1]
                dia2[i] -= w * (-a_s)
                deficit[i] -= w * deficit[i - 1]
            deficit[n - 1] /= dia2[n - 1]
            for i in range(n - 2, -1, -1):
                deficit[i] = (deficit[i] + a_s * deficit[i + 1]) / dia2[i]
        # ---- time step from the J-closure acoustic speed and the grain speed --------------
        wmax = 1e-12
        for f in range(0, n + 1):
            if f == 0:
                cf = 0.5 * (c_max + c[0])
                pf = 0.5 * (p_hopper + p[0])
                mob = 0.5 * J * deficit[0]
            elif f == n:
                cf = c[n - 1]
                pf = p[n - 1]
                mob = J * deficit[n - 1]
            else:
                cf = 0.5 * (c[f - 1] + c[f])
                pf = 0.5 * (p[f - 1] + p[f])
                mob = 0.5 * J * (deficit[f - 1] + deficit[f])
            w2 = mob * gamma * pf / (rho * cf * (1.0 - cf))
            w = abs(v[f]) + math.sqrt(w2)
            if w > wmax:
                wmax = w
        dt = cfl * dz / wmax
        if dt > dt_max:
            dt = dt_max
        if t + dt > t_end:
            dt = t_end - t
        r = dt / dz

        # ---- 1. face velocities: J closure + jamming rule ---------------------------------
        for f in range(0, n):
            if f == 0:
                if closed:
                    vn[0] = 0.0
                    continue
                cf = 0.5 * (c_max + c[0])
                dpdz = (p[0] - p_hopper) / r_half
                v_up = v[0]
                mob = 0.5 * J * deficit[0]
            else:
                cf = 0.5 * (c[f - 1] + c[f])
                dpdz = (p[f] - p[f - 1]) / dz
                v_up = v[f - 1]
                mob = 0.5 * J * (deficit[f - 1] + deficit[f])
            vf = v[f]
            acc = mob * (g - dpdz / (rho * cf))
            if vf > 0.0:
                adv = vf * (vf - v_up) / dz
            else:
                adv = vf * (v[f + 1] - vf) / dz
            vnew = vf + dt * (acc - adv)
            # jamming: grains cannot enter a static packing (cell at c_max); the hopper
            # (upstream of face 0) is a static packing too, so face 0 never runs upward.
            if vnew > 0.0 and c[f] >= c_max - JAM_TOLERANCE:
                vnew = 0.0
            elif vnew < 0.0 and (f == 0 or c[f - 1] >= c_max - JAM_TOLERANCE):
                vnew = 0.0
            vn[f] = vnew

        # ---- 2. grain fluxes with the jamming limiter (sweep from the bottom up) --------
        if closed:
            G[n] = 0.0
        elif out_law == 0:
            cb = c[n - 1]
            qo = q_out_max * (cb / c_max) ** out_alpha if cb > 0.0 else 0.0
            if qo > cb / r:
                qo = cb / r
            G[n] = qo
        else:
            cb = c[n - 1]
            # provisional inflow into the bottom cell (upwind, before the limiter's cap)
            vf = vn[n - 1]
            if vf >= 0.0:
                g_in = c[n - 2] * vf
                a_in = g_in * m[n - 2] / c[n - 2]
            else:
                g_in = c[n - 1] * vf
                a_in = g_in * m[n - 1] / c[n - 1]
            if outlet_state[0] > 0.0 and restart_ratio > 0.0 and \
                    outlet_g_ratio(p[n - 1], cb, p0, rho, g, ell_o, phi) < restart_ratio:
                qo = 0.0
            else:
                qo = outlet_air_flux(q_out_max, c_max, out_alpha, rho, g, p0, rho_a0, gamma,
                                     ell_o, phi, cb, m[n - 1], g_in, a_in, r)
            if qo <= 0.0:
                if outlet_state[0] == 0.0:
                    outlet_state[1] += 1.0
                    outlet_state[4] = 0.0
                outlet_state[0] = 1.0
                outlet_state[2] += dt
                outlet_state[4] += dt
                if outlet_state[4] > outlet_state[3]:
                    outlet_state[3] = outlet_state[4]
            else:
                outlet_state[0] = 0.0
            G[n] = qo
        vn[n] = G[n] / c[n - 1] if c[n - 1] > 0.0 else 0.0
        for f in range(n - 1, -1, -1):
            vf = vn[f]
            if f == 0:
                gf = c_max * vf if vf > 0.0 else 0.0
                if q_hopper_max >= 0.0 and gf > q_hopper_max:
                    gf = q_hopper_max
            elif vf >= 0.0:
                gf = c[f - 1] * vf
            else:
                gf = c[f] * vf
            if gf > 0.0:
                cap = G[f + 1] + (c_max - c[f]) / r   # fills cell f to c_max, not beyond
                if gf > cap:
                    gf = cap if cap > 0.0 else 0.0
                    if f == 0:
                        vn[0] = gf / c_max
                    else:
                        vn[f] = gf / c[f - 1] if c[f - 1] > 0.0 else 0.0
            elif gf < 0.0:
                # upward flux into cell f-1; its upper face flux is estimated from vn
                if f - 1 == 0:
                    g_above = c_max * vn[0] if vn[0] > 0.0 else 0.0
                else:
                    g_above = vn[f - 1] * (c[f - 2] if vn[f - 1] >= 0.0 else c[f - 1])
                cap = g_above - (c_max - c[f - 1]) / r
                if gf < cap:
                    gf = cap if cap < 0.0 else 0.0
                    vn[f] = gf / c[f] if c[f] > 0.0 else 0.0
            G[f] = gf
        # ---- air carried with the grains: A = (m/c)_face G --------------------------------
        mu_h = rho_h * (1.0 - c_max) / c_max
        A[0] = G[0] * mu_h
        for f in range(1, n):
            A[f] = G[f] * _air_per_grain_face(m, c, f, G[f] >= 0.0, mu_h)
        A[n] = G[n] * m[n - 1] / c[n - 1] if c[n - 1] > 0.0 else 0.0
        for i in range(n):
            c[i] += r * (G[i] - G[i + 1])
            m[i] += r * (A[i] - A[i + 1])
        # ---- forcing: periodic air injection/suction in one cell near the outlet -------
        inj = 0.0
        if forcing_cell >= 0 and forcing_amp != 0.0:
            inj = rho_a0 * forcing_amp * math.sin(2.0 * math.pi * (t + 0.5 * dt) / forcing_period)
            m_new = m[forcing_cell] + r * inj
            if m_new < 0.1 * m[forcing_cell]:        # suction cannot empty the cell
                inj = (0.1 * m[forcing_cell] - m[forcing_cell]) / r
                m_new = 0.1 * m[forcing_cell]
            m[forcing_cell] = m_new

        # ---- 3. Darcy permeation, linearly implicit ------------------------------------
        for i in range(n):
            rho_air_cell[i] = m[i] / (1.0 - c[i])
            pst[i] = p0 * (rho_air_cell[i] / rho_a0) ** gamma
            beta[i] = gamma * pst[i] / m[i]
        # face transmissibilities T = ρ_a K / (η h), h the distance between pressure nodes
        if closed:
            T[0] = 0.0
            T[n] = 0.0
        else:
            T[0] = 0.5 * (rho_h + rho_air_cell[0]) * _permeability(c[0], k_const, k_scale, d) / (eta * r_half)
            # bottom: p_out outside, across half a cell (+ the orifice, air law)
            T[n] = 0.5 * (rho_a0 + rho_air_cell[n - 1]) * _permeability(c[n - 1], k_const, k_scale, d) / (eta * (r_half + r_orifice))
        for f in range(1, n):
            cf = 0.5 * (c[f - 1] + c[f])
            T[f] = 0.5 * (rho_air_cell[f - 1] + rho_air_cell[f]) * _permeability(cf, k_const, k_scale, d) / (eta * dz)
        # δm_i (1 + r (T_i + T_{i+1}) β_i) − r T_i β_{i−1} δm_{i−1} − r T_{i+1} β_{i+1} δm_{i+1}
        #   = r [T_{i+1} (p*_{i+1} − p*_i) − T_i (p*_i − p*_{i−1})], ghosts p_h (top), p₀ (bottom)
        for i in range(n):
            p_above = pst[i - 1] if i > 0 else p_hopper
            p_below = pst[i + 1] if i < n - 1 else p0
            dia[i] = 1.0 + r * (T[i] + T[i + 1]) * beta[i]
            sub[i] = -r * T[i] * beta[i - 1] if i > 0 else 0.0
            sup[i] = -r * T[i + 1] * beta[i + 1] if i < n - 1 else 0.0
            rhs[i] = r * (T[i + 1] * (p_below - pst[i]) - T[i] * (pst[i] - p_above))
        # Thomas algorithm (diagonally dominant: dia ≥ 1 + |sub| + |sup| in β-weighted norm)
        for i in range(1, n):
            w = sub[i] / dia[i - 1]
            dia[i] -= w * sup[i - 1]
            rhs[i] -= w * rhs[i - 1]
        rhs[n - 1] /= dia[n - 1]
        for i in range(n - 2, -1, -1):
            rhs[i] = (rhs[i] - sup[i] * rhs[i + 1]) / dia[i]
        # rhs now holds δm; the implicit pressures p = p* + β δm give the face fluxes
        for i in range(n):
            pst[i] += beta[i] * rhs[i]
        F[0] = -T[0] * (pst[0] - p_hopper)
        F[n] = -T[n] * (p0 - pst[n - 1])
        for f in range(1, n):
            F[f] = -T[f] * (pst[f] - pst[f - 1])
        for i in range(n):
            m[i] += r * (F[i] - F[i + 1])
            # p = p* + β δm is the Newton-linearised pressure (error O(δm²)); the exact EOS
            # is re-evaluated from m at the start of the next Darcy stage, so no drift builds.
            p[i] = pst[i]
        # ---- bookkeeping --------------------------------------------------------------
        for f in range(n + 1):
            v[f] = vn[f]
            if f == 0:
                rf = 0.5 * (rho_h + rho_air_cell[0])
            elif f == n:
                rf = 0.5 * (rho_a0 + rho_air_cell[n - 1])
            else:
                rf = 0.5 * (rho_air_cell[f - 1] + rho_air_cell[f])
            darcy_face_accum[f] += dt * F[f] / rf
        accum[0] += dt * G[n]
        accum[1] += dt * G[0]
        accum[2] += dt * (A[0] + F[0])
        accum[3] += dt * (A[n] + F[n])
        accum[4] += dt * inj
        accum[5] += dt * F[0]
        accum[6] += dt * (A[0] + F[0]) / rho_h
        accum[7] += dt
        t += dt
        n_steps += 1
    return t, n_steps


def kernel_arguments(params: TubeParams) -> tuple:
    """The scalar arguments of :func:`advance_tube` in order (dz .. restart_ratio)."""
    n = params.n_cells
    if params.forcing_amplitude_m_s != 0.0 and not params.closed_ends:
        z_f = params.forcing_height_m if params.forcing_height_m is not None else params.tube_length_m - 0.01
        forcing_cell = min(n - 1, max(0, int(z_f / params.dz_m)))
    else:
        forcing_cell = -1
    return (params.dz_m, float(params.mobility_prefactor), params.c_max, params.gravity_m_s2,
            params.grain_density_kg_m3, params.gamma, params.p0_pa, AIR_DENSITY_P0_KG_M3,
            params.air_viscosity_pa_s,
            -1.0 if params.permeability_m2 is None else float(params.permeability_m2),
            float(params.permeability_scale), params.grain_diameter_m,
            params.q_outlet_max_m_s, float(params.outlet_density_exponent),
            -1.0 if params.hopper_flux_max_m_s is None else float(params.hopper_flux_max_m_s),
            params.p_hopper_pa, 1 if params.closed_ends else 0,
            float(params.forcing_amplitude_m_s), float(params.forcing_period_s), forcing_cell,
            float(params.mobility_length_m), float(params.cfl), float(params.dt_max_s),
            1 if params.outlet_law == "air" else 0,
            params.orifice_length_m, params.orifice_area_fraction,
            float(params.outlet_restart_g_ratio))


class TubeStepper:
    """Thin driver around :func:`advance_tube` holding the scratch arrays and integrals."""

    def __init__(self, params: TubeParams, state: TubeState | None = None):
        self.params = params
        self.state = initial_static_column(params) if state is None else state
        n = params.n_cells
        self._args = kernel_arguments(params)
        self.work = np.zeros((14, n + 1))
        self.accum = np.zeros(8)
        self.darcy_face = np.zeros(n + 1)
        self.outlet_state = np.zeros(5)
        self.n_steps = 0

    def advance_to(self, t_end: float) -> None:
        s = self.state
        t, steps = advance_tube(s.c, s.m, s.p, s.v, s.time_s, float(t_end), *self._args,
                                self.work, self.accum, self.darcy_face, self.outlet_state)
        s.time_s = t
        self.n_steps += steps


@dataclass
class TubeResult:
    """Recorded run: frames every ``frame_interval_s`` and interval-averaged fluxes.

    Arrays: ``time_s`` (nt,); ``z_m`` (N,) cell centres below the top; ``z_faces_m`` (N+1,);
    ``particle_fraction``, ``pressure_pa`` (nt, N); ``grain_velocity_m_s`` (nt, N) cell
    averages of the face velocities; ``q_outlet_m_s`` (nt,) grain superficial velocity through
    the constriction averaged over the preceding interval; ``q_top_m_s`` (nt,) grain flux out
    of the hopper; ``q_air_top_m_s`` (nt,) superficial air flux entering the tube top at hopper
    conditions; ``hopper_inlet_flux_m_s`` (nt,) = Q_a/(πR²) = q_air_top + q_top;
    ``darcy_top_m_s`` (nt,) Darcy part of the air flux at the top; ``mean_darcy_flux_m_s``
    (N+1,) time-averaged Darcy flux (relative to the grains) per face over the whole run.
    Scalars: grain and air inventories at start and end, wall time, step count.
    """

    params: TubeParams
    time_s: np.ndarray
    z_m: np.ndarray
    z_faces_m: np.ndarray
    particle_fraction: np.ndarray
    grain_velocity_m_s: np.ndarray
    face_velocity_m_s: np.ndarray
    pressure_pa: np.ndarray
    q_outlet_m_s: np.ndarray
    q_top_m_s: np.ndarray
    q_air_top_m_s: np.ndarray
    hopper_inlet_flux_m_s: np.ndarray
    darcy_top_m_s: np.ndarray
    mean_darcy_flux_m_s: np.ndarray
    grain_volume_initial_m: float
    grain_volume_final_m: float
    air_mass_initial_kg_m2: float
    air_mass_final_kg_m2: float
    air_mass_in_kg_m2: float
    air_mass_out_kg_m2: float
    air_mass_injected_kg_m2: float
    grain_volume_in_m: float
    grain_volume_out_m: float
    n_steps: int
    wall_time_s: float
    info: dict = field(default_factory=dict)

    def to_dict(self, arrays: bool = False) -> dict:
        """JSON-ready summary (scalars; the arrays too if ``arrays``)."""
        out = {"params": self.params.to_dict()}
        for f in dataclasses.fields(self):
            if f.name in ("params",):
                continue
            val = getattr(self, f.name)
            if isinstance(val, np.ndarray):
                if arrays:
                    out[f.name] = val.tolist()
            else:
                out[f.name] = val
        out["duration_s"] = float(self.time_s[-1]) if len(self.time_s) else 0.0
        return out

    def save_npz(self, path) -> None:
        """Write the arrays to ``path`` atomically (compressed npz)."""
        from continuum.files import atomic_save_npz
        arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                  if isinstance(getattr(self, f.name), np.ndarray)}
        atomic_save_npz(path, compressed=True, **arrays, p0_pa=self.params.p0_pa,
                        tube_radius_m=self.params.tube_radius_m,
                        grain_density_kg_m3=self.params.grain_density_kg_m3,
                        section_length_m=self.params.tube_length_m)


def run_tube(params: TubeParams, duration_s: float, frame_interval_s: float = 1e-3,
             state: TubeState | None = None, progress=None) -> TubeResult:
    """Run the full-tube model for ``duration_s`` and record frames.

    Parameters
    ----------
    params : TubeParams
    duration_s : float
        Simulated time, s.
    frame_interval_s : float
        Interval between recorded frames, s (the line camera ran at 500 lines/s: 2 ms).
    state : TubeState, optional
        Initial state (default: static column at c_max, p₀, outlet opening at t = 0).
    progress : callable(t_s, duration_s), optional
        Called after each frame (the CLI draws its progress bar with it).
    """
    import time as _time
    require_range("duration_s", duration_s, 0.0, 1e4, lo_open=True)
    require_range("frame_interval_s", frame_interval_s, 1e-6, duration_s)
    stepper = TubeStepper(params, state)
    s = stepper.state
    t0 = s.time_s
    dz = params.dz_m
    n = params.n_cells
    nt = int(math.floor(duration_s / frame_interval_s + 1e-9)) + 1
    times = t0 + frame_interval_s * np.arange(nt)
    cs = np.empty((nt, n))
    ps = np.empty((nt, n))
    vs = np.empty((nt, n + 1))
    q_out = np.zeros(nt)
    q_top = np.zeros(nt)
    q_air = np.zeros(nt)
    q_darcy = np.zeros(nt)
    grains0 = float(s.c.sum() * dz)
    air0 = float(s.m.sum() * dz)
    cs[0], ps[0], vs[0] = s.c, s.p, s.v
    wall0 = _time.perf_counter()
    prev = stepper.accum.copy()
    for k in range(1, nt):
        stepper.advance_to(times[k])
        acc = stepper.accum
        span = acc[7] - prev[7]
        if span > 0:
            q_out[k] = (acc[0] - prev[0]) / span
            q_top[k] = (acc[1] - prev[1]) / span
            q_air[k] = (acc[6] - prev[6]) / span
            rho_h = float(air_density_at(params.p_hopper_pa, params))
            q_darcy[k] = (acc[5] - prev[5]) / span / rho_h
        prev = acc.copy()
        cs[k], ps[k], vs[k] = s.c, s.p, s.v
        if progress is not None:
            progress(times[k] - t0, duration_s)
    wall = _time.perf_counter() - wall0
    q_out[0], q_top[0], q_air[0], q_darcy[0] = q_out[1 % nt], q_top[1 % nt], q_air[1 % nt], q_darcy[1 % nt]
    acc = stepper.accum
    elapsed = max(acc[7], 1e-300)
    return TubeResult(
        params=params, time_s=times, z_m=(np.arange(n) + 0.5) * dz, z_faces_m=np.arange(n + 1) * dz,
        particle_fraction=cs, grain_velocity_m_s=0.5 * (vs[:, :-1] + vs[:, 1:]),
        face_velocity_m_s=vs, pressure_pa=ps, q_outlet_m_s=q_out, q_top_m_s=q_top,
        q_air_top_m_s=q_air, hopper_inlet_flux_m_s=q_air + q_top, darcy_top_m_s=q_darcy,
        mean_darcy_flux_m_s=stepper.darcy_face / elapsed,
        grain_volume_initial_m=grains0, grain_volume_final_m=float(s.c.sum() * dz),
        air_mass_initial_kg_m2=air0, air_mass_final_kg_m2=float(s.m.sum() * dz),
        air_mass_in_kg_m2=float(acc[2]), air_mass_out_kg_m2=float(acc[3]),
        air_mass_injected_kg_m2=float(acc[4]), grain_volume_in_m=float(acc[1]),
        grain_volume_out_m=float(acc[0]), n_steps=stepper.n_steps, wall_time_s=wall,
        info={"outlet_blockages": int(stepper.outlet_state[1]),
              "outlet_blocked_time_s": float(stepper.outlet_state[2]),
              "outlet_longest_blockage_s": float(stepper.outlet_state[3]),
              "outlet_blocked_at_end": bool(stepper.outlet_state[0] > 0.0)})


# ------------------------------------------------------------------------------------------
# Analysis: the quantities the experiment measured (SPEC §2), from a recorded run
# ------------------------------------------------------------------------------------------
PROBE_HEIGHTS_M = (0.200, 0.450, 0.700, 0.950)   # pressure sensors below the hopper (SPEC §1)
C_PROBE_HEIGHT_M = 0.450                          # capacitance probe height (our choice)


def _episodes(flowing: np.ndarray, time_s: np.ndarray):
    """Onset and stop times of the True runs of a boolean series (interior runs only)."""
    f = flowing.astype(np.int8)
    d = np.diff(f)
    onsets = time_s[1:][d == 1]
    stops = time_s[1:][d == -1]
    return onsets, stops


def _matched_lag(events_low, events_high, max_lag_s):
    """Lags from each event at the lower height to the first event at the upper one."""
    lags = []
    for t in events_low:
        j = np.searchsorted(events_high, t)
        if j < events_high.size and events_high[j] - t <= max_lag_s:
            lags.append(events_high[j] - t)
    return np.asarray(lags)


def _spectral_period(time_s: np.ndarray, signal: np.ndarray) -> float:
    """Period (s) of the strongest peak of the power spectrum of a uniformly sampled signal.

    Frequencies below 2/span (fewer than two periods in the window) are excluded; the peak is
    refined by a parabola through the log power of its neighbours. NaN for a flat signal.
    """
    x = np.asarray(signal, dtype=float) - np.mean(signal)
    if x.size < 16 or not np.any(x):
        return float("nan")
    dt = float(time_s[1] - time_s[0])
    power = np.abs(np.fft.rfft(x * np.hanning(x.size))) ** 2
    freq = np.fft.rfftfreq(x.size, dt)
    ok = freq >= 2.0 / (x.size * dt)
    if ok.sum() < 3:
        return float("nan")
    idx = np.nonzero(ok)[0]
    k = int(idx[np.argmax(power[idx])])
    f = freq[k]
    if 0 < k < power.size - 1 and np.all(power[k - 1:k + 2] > 0):
        a, b, c3 = np.log(power[k - 1:k + 2])
        den = a - 2.0 * b + c3
        if den < 0:
            f = freq[k] + 0.5 * (a - c3) / den * (freq[1] - freq[0])
    return float(1.0 / f) if f > 0 else float("nan")


def analyse_tube(result: TubeResult, transient_s: float | None = None,
                 flow_velocity_m_s: float = 1e-3, probe_heights_m=PROBE_HEIGHTS_M,
                 c_probe_height_m: float = C_PROBE_HEIGHT_M) -> dict:
    """Experiment-like measurements of a run (SPEC §2), as a JSON-ready dict.

    A height counts as flowing while its grain velocity exceeds ``flow_velocity_m_s``.
    Statistics of the cycle use t ≥ ``transient_s`` (default: a third of the run, at most
    1 s), which excludes the first decompaction wave from the opening of the outlet; that
    wave is measured separately ("first_front").

    Keys (SI): ``oscillates`` (bool: stop-and-go at mid heights, coherent lags between the
    outer probes, and a swing > 0.5 of the flowing fraction of the tube) and its evidence
    (``phase_locked_probes`` without the swing test, ``tube_flowing_swing``); ``q_mean_m_s`` (q̄ at the outlet),
    ``c_mean``; ``first_front`` (speed of the first decompaction front, m/s, negative =
    upward, from a fit of the highest flowing height against time between 0.1 L and 0.9 L,
    and the pressure minimum at each probe during it); ``decompaction_front_speed_m_s`` and
    ``blockage_front_speed_m_s`` (median speeds of cycle fronts between the 950 and 200 mm
    probes, NaN if < 3 matched events); ``period_s`` and ``flowing_time_s`` per height;
    ``pressure_drop_pa`` (1st percentile of δp per probe after the transient),
    ``pressure_overshoot_pa`` (99th percentile), ``pressure_mean_pa`` (time-averaged δp);
    ``darcy_flux_top_mean_m_s`` and ``darcy_flux_mean_over_tube_m_s`` (time-averaged Darcy
    flux relative to the grains), ``air_inlet_ratio`` = ⟨Q_a/(πR²)⟩ / (q̄/c̄) (SPEC §2: 1);
    ``diffusion_length_m`` √(D T) against ``half_length_m`` L/2.
    """
    prm = result.params
    t = result.time_s
    dur = t[-1] - t[0]
    if transient_s is None:
        transient_s = min(1.0, dur / 3.0)
    late = t >= t[0] + transient_s
    z = result.z_m
    L = prm.tube_length_m
    c = result.particle_fraction
    v = result.grain_velocity_m_s
    dp = result.pressure_pa - prm.p0_pa
    flowing = v > flow_velocity_m_s
    out: dict = {"transient_s": float(transient_s), "flow_velocity_m_s": flow_velocity_m_s}

    # first decompaction front (from the opening of the outlet)
    any_flow = flowing.any(axis=1)
    ztop = np.where(any_flow, np.where(flowing, z[None, :], np.inf).min(axis=1), np.nan)
    ok = np.isfinite(ztop) & (ztop > 0.1 * L) & (ztop < 0.9 * L)
    # only the first upward sweep: until the front first reaches 0.1 L
    reached = np.nonzero(np.isfinite(ztop) & (ztop <= 0.1 * L))[0]
    if reached.size:
        ok &= np.arange(t.size) <= reached[0]
    first_speed = float(np.polyfit(t[ok], ztop[ok], 1)[0]) if ok.sum() >= 3 else float("nan")
    t_first_end = t[reached[0]] if reached.size else t[-1]
    first_mask = t <= t_first_end + 0.05
    probe_idx = [int(np.clip(np.searchsorted(z, h), 0, z.size - 1)) for h in probe_heights_m]
    out["first_front"] = {
        "speed_m_s": first_speed,
        "arrival_at_top_s": float(t_first_end) if reached.size else float("nan"),
        "pressure_min_pa": {f"{h * 1e3:.0f}mm": float(dp[first_mask, k].min())
                            for h, k in zip(probe_heights_m, probe_idx)},
    }

    # outlet, mean state
    q_mean = float(result.q_outlet_m_s[late].mean()) if late.any() else float("nan")
    c_mean = float(c[late].mean()) if late.any() else float("nan")
    out["q_mean_m_s"] = q_mean
    # the outlet: blockages (q_out = 0) and the pressure drop across the orifice
    qo_late = result.q_outlet_m_s[late]
    out["outlet_blocked_fraction"] = float((qo_late <= 0.0).mean()) if late.any() else float("nan")
    out["outlet_blockages"] = int(result.info.get("outlet_blockages", 0))
    out["outlet_blocked_time_s"] = float(result.info.get("outlet_blocked_time_s", 0.0))
    out["outlet_throttle"] = q_mean / prm.q_outlet_max_m_s if prm.q_outlet_max_m_s > 0 else float("nan")
    out["outlet_stop_depression_pa"] = (prm.grain_density_kg_m3 * prm.c_max * prm.gravity_m_s2
                                        * prm.orifice_length_m)
    # relaxation time of the bottom cell's pressure through the orifice (Darcy leak to p_out):
    # τ = dz ℓ_eff (1 − c) η_a / (γ p₀ K), ℓ_eff = dz/2 + ℓ_o πR²/A_o (air law) or dz/2
    K_b = float(prm.permeability_at(np.array([prm.c_max]))[0])
    l_eff = 0.5 * prm.dz_m + (prm.orifice_length_m / prm.orifice_area_fraction
                              if prm.outlet_law == "air" else 0.0)
    out["orifice_relaxation_time_s"] = (prm.dz_m * l_eff * (1.0 - prm.c_max) * prm.air_viscosity_pa_s
                                        / (prm.gamma * prm.p0_pa * K_b))
    out["outlet_longest_blockage_s"] = float(result.info.get("outlet_longest_blockage_s", 0.0))
    out["outlet_blocked_at_end"] = bool(result.info.get("outlet_blocked_at_end", False))
    # g_eff/g at the orifice from the recorded frames (air law): the arch-hysteresis option
    # can only restart a blocked outlet if this reaches outlet_restart_g_ratio
    if prm.outlet_law == "air":
        r_or = prm.orifice_length_m / prm.orifice_area_fraction
        phi = r_or / (0.5 * prm.dz_m + r_or)
        g_ratio = 1.0 + phi * dp[:, -1] / (prm.grain_density_kg_m3 * c[:, -1] * prm.gravity_m_s2
                                           * prm.orifice_length_m)
        gl = g_ratio[late] if late.any() else g_ratio
        out["outlet_g_ratio_min"] = float(gl.min())
        out["outlet_g_ratio_max"] = float(gl.max())
    else:
        out["outlet_g_ratio_min"] = out["outlet_g_ratio_max"] = float("nan")
    # the air force against the weight in the column, (∂p/∂z)/(ρ c g) on interior faces: the
    # J closure decelerates grains only where it exceeds 1 (SPEC §4.10), so a blockage front
    # driven by air needs it
    cf = 0.5 * (c[:, 1:] + c[:, :-1])
    grad_ratio = np.diff(result.pressure_pa, axis=1) / prm.dz_m / (prm.grain_density_kg_m3 * cf
                                                                  * prm.gravity_m_s2)
    gr = grad_ratio[late] if late.any() else grad_ratio
    out["air_gradient_over_weight_max"] = float(gr.max())
    out["air_gradient_over_weight_p99"] = float(np.percentile(gr, 99))
    out["air_gradient_over_weight_exceeded_fraction"] = float((gr > 1.0).mean())
    dp_bottom = dp[late, -1] if late.any() else dp[:, -1]
    out["bottom_pressure_mean_pa"] = float(dp_bottom.mean())
    out["bottom_pressure_std_pa"] = float(dp_bottom.std())
    out["c_mean"] = c_mean
    out["q_outlet_max_m_s"] = prm.q_outlet_max_m_s
    out["deficit_max_late"] = float((prm.c_max - c[late]).max()) if late.any() else float("nan")
    # the same at the capacitance-probe slice (what the experiment measured, SPEC §1)
    k_probe = int(np.clip(np.searchsorted(z, c_probe_height_m), 0, z.size - 1))
    out["deficit_max_at_c_probe"] = (float((prm.c_max - c[late, k_probe]).max()) if late.any()
                                     else float("nan"))

    # per-height cycle statistics
    tl = t[late]
    span = tl[-1] - tl[0] if tl.size > 1 else float("nan")
    per_height = {}
    events = {}
    for h, k in zip(probe_heights_m, probe_idx):
        fl = flowing[late, k]
        on, off = _episodes(fl, tl)
        events[h] = (on, off)
        n_ep = max(on.size, off.size)
        frac = float(fl.mean()) if fl.size else float("nan")
        per_height[f"{h * 1e3:.0f}mm"] = {
            "z_m": float(z[k]),
            "flowing_fraction": frac,
            "n_flow_episodes": int(n_ep),
            "period_s": float(span / n_ep) if n_ep else float("nan"),
            "flowing_time_s": float(frac * span / n_ep) if n_ep else float("nan"),
            "pressure_drop_pa": float(np.percentile(dp[late, k], 1)),
            "pressure_overshoot_pa": float(np.percentile(dp[late, k], 99)),
            "pressure_mean_pa": float(dp[late, k].mean()),
            "pressure_std_pa": float(dp[late, k].std()),
        }
    out["per_height"] = per_height
    # flowing time against height along the whole tube (every 10th cell)
    kk = np.arange(0, z.size, max(1, z.size // 60))
    tf_z = []
    for k in kk:
        on, off = _episodes(flowing[late, k], tl)
        n_ep = max(on.size, off.size)
        tf_z.append(float(flowing[late, k].mean() * span / n_ep) if n_ep else float("nan"))
    out["flowing_time_profile"] = {"z_m": z[kk].tolist(), "flowing_time_s": tf_z}

    # fronts of the cycles: lag of events from the lowest to the highest probe
    h_lo, h_hi = max(probe_heights_m), min(probe_heights_m)
    dz_probe = h_lo - h_hi
    lag_on = _matched_lag(events[h_lo][0], events[h_hi][0], 0.3)
    lag_off = _matched_lag(events[h_lo][1], events[h_hi][1], 0.3)

    def _front(lags):
        # a front that spans the tube gives the same lag cycle after cycle; random stops
        # at the two heights give scattered lags (relative spread > 30 %)
        if lags.size < 3:
            return float("nan"), False
        med = float(np.median(lags))
        spread = float(np.median(np.abs(lags - med)))
        return (float(-dz_probe / med) if med > 0 else float("nan")), bool(med > 0 and spread < 0.3 * med)

    lag_speed_on, on_coherent = _front(lag_on)
    lag_speed_off, off_coherent = _front(lag_off)
    # a front speed is reported only for events that form whole-tube fronts; the raw lag
    # speeds (events matched between the probes whatever their coherence) are kept apart
    out["decompaction_front_speed_m_s"] = lag_speed_on if on_coherent else float("nan")
    out["blockage_front_speed_m_s"] = lag_speed_off if off_coherent else float("nan")
    out["onset_event_lag_speed_m_s"] = lag_speed_on
    out["stop_event_lag_speed_m_s"] = lag_speed_off
    out["n_matched_onsets"] = int(lag_on.size)
    out["n_matched_stops"] = int(lag_off.size)

    # does it oscillate? The flow must stop and restart at mid-tube heights, repeatedly,
    # with whole-tube fronts linking the lowest and highest probes, AND the tube as a whole
    # must go from mostly static to mostly flowing: the fraction of the column between the
    # outer probes that flows must swing (10th to 90th percentile over time) by more than a
    # half. Cell-scale stop-and-go can phase-lock between the probes (equal periods give a
    # constant lag that passes the coherence test) while that fraction stays constant.
    lo_k, hi_k = min(probe_idx), max(probe_idx)
    tube_flowing = flowing[late, lo_k:hi_k + 1].mean(axis=1) if late.any() else np.zeros(1)
    swing = float(np.percentile(tube_flowing, 90) - np.percentile(tube_flowing, 10))
    out["tube_flowing_fraction_p10"] = float(np.percentile(tube_flowing, 10))
    out["tube_flowing_fraction_p90"] = float(np.percentile(tube_flowing, 90))
    out["tube_flowing_swing"] = swing
    mid = [per_height[f"{h * 1e3:.0f}mm"] for h in probe_heights_m[1:3]]
    stop_go = all(m["n_flow_episodes"] >= 3 and 0.02 < m["flowing_fraction"] < 0.95 for m in mid)
    coherent = on_coherent and off_coherent
    out["phase_locked_probes"] = bool(stop_go and coherent)
    out["oscillates"] = bool(stop_go and coherent and swing > 0.5)
    out["stop_and_go_at_mid_heights"] = bool(stop_go)
    out["fronts_span_tube"] = bool(coherent)
    kc = int(np.clip(np.searchsorted(z, c_probe_height_m), 0, z.size - 1))
    T = per_height[f"{probe_heights_m[1] * 1e3:.0f}mm"]["period_s"]
    out["period_s"] = T
    # the period from the pressure signal (insensitive to cell-scale flicker of the flowing
    # test): the strongest peak of the δp power spectrum at the c-probe height, at least two
    # periods inside the analysed window
    out["pressure_period_s"] = _spectral_period(tl, dp[late, kc]) if late.sum() > 16 else float("nan")
    # speeds of flowing bands between ADJACENT probes (250 mm apart), events matched within
    # half a pressure period: when several bands are in the tube at once (T shorter than the
    # transit time) the 950 → 200 mm matching above pairs different bands
    Tp = out["pressure_period_s"]
    heights = sorted(probe_heights_m, reverse=True)                 # bottom first
    band = {"onset": [], "stop": []}
    if np.isfinite(Tp):
        for lo_h, hi_h in zip(heights[:-1], heights[1:]):
            for key, idx in (("onset", 0), ("stop", 1)):
                lags = _matched_lag(events[lo_h][idx], events[hi_h][idx], 0.5 * Tp)
                if lags.size >= 3 and np.median(lags) > 0:
                    band[key].append(-(lo_h - hi_h) / float(np.median(lags)))
    out["band_onset_speed_m_s"] = float(np.median(band["onset"])) if band["onset"] else float("nan")
    out["band_stop_speed_m_s"] = float(np.median(band["stop"])) if band["stop"] else float("nan")
    K_mean = float(prm.permeability_at(np.array([c_mean if np.isfinite(c_mean) else prm.c_max]))[0])
    D = float(rel.pressure_diffusivity(K_mean, c_mean, prm.p0_pa, prm.gamma, prm.air_viscosity_pa_s))
    out["pressure_diffusivity_m2_s"] = D
    out["diffusion_length_m"] = float(rel.diffusion_length(D, T)) if np.isfinite(T) else float("nan")
    out["half_length_m"] = 0.5 * L
    v_flow = v[late, kc][flowing[late, kc]]
    out["mean_speed_while_flowing_m_s"] = float(v_flow.mean()) if v_flow.size else float("nan")
    # air: Darcy flux relative to the grains, and the hopper inlet
    out["darcy_flux_top_mean_m_s"] = float(result.darcy_top_m_s[late].mean()) if late.any() else float("nan")
    out["darcy_flux_mean_over_tube_m_s"] = float(result.mean_darcy_flux_m_s.mean())
    vbar = q_mean / c_mean if c_mean > 0 else float("nan")
    out["mean_grain_speed_m_s"] = vbar
    qa = float(result.hopper_inlet_flux_m_s[late].mean()) if late.any() else float("nan")
    out["air_inlet_flux_mean_m_s"] = qa
    out["air_inlet_ratio"] = qa / vbar if vbar > 0 else float("nan")
    # δp–δc at the c-probe height (SPEC §2, §4.6): least-squares slope after the transient
    dc = c[late, kc] - c[late, kc].mean()
    dpp = dp[late, kc] - dp[late, kc].mean()
    out["c_probe_z_m"] = float(z[kc])
    out["dp_dc_slope_pa"] = float(np.polyfit(dc, dpp, 1)[0]) if dc.std() > 0 else float("nan")
    # the same during the first decompaction wave (from rest, so δ is relative to c_max, p₀)
    first = t <= t_first_end
    dc1 = c[first, kc] - prm.c_max
    out["dp_dc_slope_first_wave_pa"] = (float(np.polyfit(dc1, dp[first, kc], 1)[0])
                                        if dc1.std() > 0 else float("nan"))
    out["isentropic_slope_consistent_pa"] = float(rel.isentropic_slope_consistent(c_mean, prm.p0_pa, prm.gamma))
    out["isentropic_slope_paper_pa"] = float(rel.isentropic_slope_paper(c_mean, prm.p0_pa, prm.gamma))
    return out


# ------------------------------------------------------------------------------------------
# Comparison with the experiment (SPEC §2): a fixed set of runs, one row each
# ------------------------------------------------------------------------------------------
# (name, sweep, changes to the base TubeParams). Nothing here is fitted: the base is SPEC's
# defaults (J = 450, Carman–Kozeny K, c_max = 0.63) with a 1.5 mm aperture and the air outlet
# law (ℓ_o = δ, orifice area (δ/2R)², no restart threshold); each sweep moves one parameter.
# ℓ_m (mobility_length_m), ℓ_o, the orifice area and the restart threshold are not from SPEC
# or DEM; their runs are labelled. The "beverloo" cases are the pressure-blind outlet.
COMPARISON_CASES = (
    ("base", "aperture", {}),
    ("aperture_1.25mm", "aperture", {"outlet_aperture_m": 1.25e-3}),
    ("aperture_2.0mm", "aperture", {"outlet_aperture_m": 2.0e-3}),
    ("aperture_2.5mm", "aperture", {"outlet_aperture_m": 2.5e-3}),
    ("J_100", "J", {"mobility_prefactor": 100.0}),
    ("J_1000", "J", {"mobility_prefactor": 1000.0}),
    ("K_x0.1", "K", {"permeability_scale": 0.1}),
    ("K_x10", "K", {"permeability_scale": 10.0}),
    ("ell_o_0.5delta", "outlet_length", {"outlet_pressure_length_m": 0.75e-3}),
    ("ell_o_2delta", "outlet_length", {"outlet_pressure_length_m": 3.0e-3}),
    ("orifice_area_0.05", "orifice_area", {"outlet_area_fraction": 0.05}),
    ("orifice_area_0.01", "orifice_area", {"outlet_area_fraction": 0.01}),
    ("J_100_K_x10_aperture_1.25mm", "phase_locked",
     {"mobility_prefactor": 100.0, "permeability_scale": 10.0, "outlet_aperture_m": 1.25e-3}),
    ("restart_0.5", "hysteresis", {"outlet_restart_g_ratio": 0.5}),
    ("restart_1.1", "hysteresis", {"outlet_restart_g_ratio": 1.1}),
    ("restart_1.15", "hysteresis", {"outlet_restart_g_ratio": 1.15}),
    ("restart_2.0", "hysteresis", {"outlet_restart_g_ratio": 2.0}),
    ("lm_20mm", "mobility_length", {"mobility_length_m": 20e-3}),
    ("forced_0.25s", "forcing", {"forcing_amplitude_m_s": 0.01, "forcing_period_s": 0.25}),
    ("beverloo", "outlet_law", {"outlet_law": "beverloo"}),
    ("beverloo_lm_20mm", "outlet_law", {"outlet_law": "beverloo", "mobility_length_m": 20e-3}),
    ("dz_4mm", "grid", {"cell_size_m": 4e-3}),
    ("dz_1mm", "grid", {"cell_size_m": 1e-3}),
    # the self-excited wave train (measured in the scan of issue 7): a wide aperture, so the
    # outlet does not cap the flux, and K scaled ×0.1 (NAMED: not Carman–Kozeny's value),
    # so the air cannot drain across a flowing band. Real K at the same aperture for contrast.
    ("aperture_3.0mm", "aperture_wide", {"outlet_aperture_m": 3.0e-3}),
    ("waves_K_x0.1_aperture_3mm", "wave_train",
     {"permeability_scale": 0.1, "outlet_aperture_m": 3.0e-3}),
    ("waves_K_x0.3_aperture_3mm", "wave_train",
     {"permeability_scale": 0.3, "outlet_aperture_m": 3.0e-3}),
    ("waves_K_x0.1_aperture_2mm", "wave_train",
     {"permeability_scale": 0.1, "outlet_aperture_m": 2.0e-3}),
    ("waves_K_x0.1_aperture_3mm_lm_20mm", "wave_train",
     {"permeability_scale": 0.1, "outlet_aperture_m": 3.0e-3, "mobility_length_m": 20e-3}),
    ("waves_K_x0.1_aperture_3mm_dz_4mm", "wave_train_grid",
     {"permeability_scale": 0.1, "outlet_aperture_m": 3.0e-3, "cell_size_m": 4e-3}),
    ("waves_K_x0.1_aperture_3mm_dz_1mm", "wave_train_grid",
     {"permeability_scale": 0.1, "outlet_aperture_m": 3.0e-3, "cell_size_m": 1e-3}),
    # the whole-tube cycle (found in the J × K × δ × ℓ_m scans of issue 7): a lower J than the
    # paper's 450 (J is SPEC's adjustable parameter, to come from DEM), K ×0.1 (NAMED
    # scaling), ℓ_m = 20 mm (NAMED), a wide aperture. One band per period, tube static between.
    ("cycle_J60_K_x0.1_lm20_3mm", "cycle",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 3.0e-3}),
    ("cycle_J60_K_x0.1_lm20_2.75mm", "cycle",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 2.75e-3}),
    ("cycle_J30_K_x0.2_lm20_3mm", "cycle",
     {"mobility_prefactor": 30.0, "permeability_scale": 0.2, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 3.0e-3}),
    ("cycle_J60_K_x0.1_lm0_3mm", "cycle_variant",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "outlet_aperture_m": 3.0e-3}),
    ("cycle_J60_K_x1_lm20_3mm", "cycle_variant",
     {"mobility_prefactor": 60.0, "mobility_length_m": 20e-3, "outlet_aperture_m": 3.0e-3}),
    # persistence: the same case run 10× longer (30 s at the default 3 s) and analysed over
    # its last tenth (after ≈ 3 (L/2)²/D at K ×0.1); keys starting with "_" are run options
    ("cycle_J60_K_x0.1_lm20_3mm_late", "cycle_late",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 3.0e-3, "_duration_factor": 10.0, "_analyse_last_fraction": 0.1}),
    ("cycle_J60_K_x0.1_lm20_3mm_dz_4mm", "cycle_grid",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 3.0e-3, "cell_size_m": 4e-3}),
    ("cycle_J60_K_x0.1_lm20_3mm_dz_1mm", "cycle_grid",
     {"mobility_prefactor": 60.0, "permeability_scale": 0.1, "mobility_length_m": 20e-3,
      "outlet_aperture_m": 3.0e-3, "cell_size_m": 1e-3}),
)


def _tf_at(analysis: dict, z_m: float) -> float:
    prof = analysis["flowing_time_profile"]
    z = np.asarray(prof["z_m"])
    tf = np.asarray(prof["flowing_time_s"], dtype=float)
    ok = np.isfinite(tf)
    return float(np.interp(z_m, z[ok], tf[ok])) if ok.sum() >= 2 else float("nan")


def comparison_row(name: str, sweep: str, result: TubeResult, analysis: dict) -> dict:
    """One flat row of the comparison table (SI units)."""
    prm = result.params
    ph = analysis["per_height"]
    return {
        "case": name, "sweep": sweep,
        "J": prm.mobility_prefactor, "K_scale": prm.permeability_scale,
        "mobility_length_m": prm.mobility_length_m, "aperture_m": prm.outlet_aperture_m,
        "cell_size_m": prm.dz_m, "forcing_amplitude_m_s": prm.forcing_amplitude_m_s,
        "outlet_law": prm.outlet_law, "orifice_length_m": prm.orifice_length_m,
        "orifice_area_fraction": prm.orifice_area_fraction,
        "outlet_restart_g_ratio": prm.outlet_restart_g_ratio,
        "outlet_throttle": analysis["outlet_throttle"],
        "outlet_blockages": analysis["outlet_blockages"],
        "outlet_blocked_time_s": analysis["outlet_blocked_time_s"],
        "outlet_mean_blockage_s": (analysis["outlet_blocked_time_s"] / analysis["outlet_blockages"]
                                   if analysis["outlet_blockages"] else 0.0),
        "outlet_longest_blockage_s": analysis["outlet_longest_blockage_s"],
        "outlet_blocked_at_end": analysis["outlet_blocked_at_end"],
        "outlet_g_ratio_min": analysis["outlet_g_ratio_min"],
        "outlet_g_ratio_max": analysis["outlet_g_ratio_max"],
        "air_gradient_over_weight_max": analysis["air_gradient_over_weight_max"],
        "air_gradient_over_weight_p99": analysis["air_gradient_over_weight_p99"],
        "air_gradient_over_weight_exceeded_fraction": analysis["air_gradient_over_weight_exceeded_fraction"],
        "outlet_stop_depression_pa": analysis["outlet_stop_depression_pa"],
        "orifice_relaxation_time_s": analysis["orifice_relaxation_time_s"],
        "bottom_pressure_mean_pa": analysis["bottom_pressure_mean_pa"],
        "bottom_pressure_std_pa": analysis["bottom_pressure_std_pa"],
        "pressure_diffusivity_m2_s": analysis["pressure_diffusivity_m2_s"],
        "q_outlet_max_m_s": prm.q_outlet_max_m_s, "q_mean_m_s": analysis["q_mean_m_s"],
        "c_mean": analysis["c_mean"], "deficit_max": analysis["deficit_max_late"],
        "deficit_max_at_c_probe": analysis["deficit_max_at_c_probe"],
        "oscillates": analysis["oscillates"],
        "phase_locked_probes": analysis["phase_locked_probes"],
        "tube_flowing_swing": analysis["tube_flowing_swing"],
        "stop_and_go": analysis["stop_and_go_at_mid_heights"],
        "fronts_span_tube": analysis["fronts_span_tube"],
        "flowing_fraction_450mm": ph["450mm"]["flowing_fraction"],
        "first_front_speed_m_s": analysis["first_front"]["speed_m_s"],
        "decompaction_front_speed_m_s": analysis["decompaction_front_speed_m_s"],
        "blockage_front_speed_m_s": analysis["blockage_front_speed_m_s"],
        "period_s": analysis["period_s"],
        "pressure_period_s": analysis["pressure_period_s"],
        "band_onset_speed_m_s": analysis["band_onset_speed_m_s"],
        "band_stop_speed_m_s": analysis["band_stop_speed_m_s"],
        "Tf_250mm_s": _tf_at(analysis, 0.25), "Tf_600mm_s": _tf_at(analysis, 0.60),
        "Tf_over_T_200mm": (ph["200mm"]["flowing_time_s"] / ph["200mm"]["period_s"]
                            if ph["200mm"]["n_flow_episodes"] else float("nan")),
        "dp_first_wave_200mm_pa": analysis["first_front"]["pressure_min_pa"]["200mm"],
        "dp_first_wave_950mm_pa": analysis["first_front"]["pressure_min_pa"]["950mm"],
        "dp_drop_200mm_pa": ph["200mm"]["pressure_drop_pa"],
        "dp_drop_950mm_pa": ph["950mm"]["pressure_drop_pa"],
        "dp_overshoot_200mm_pa": ph["200mm"]["pressure_overshoot_pa"],
        "dp_mean_max_abs_pa": max(abs(ph[k]["pressure_mean_pa"]) for k in ph),
        "air_inlet_ratio": analysis["air_inlet_ratio"],
        "darcy_flux_top_mean_m_s": analysis["darcy_flux_top_mean_m_s"],
        "mean_grain_speed_m_s": analysis["mean_grain_speed_m_s"],
        "mean_speed_while_flowing_m_s": analysis["mean_speed_while_flowing_m_s"],
        "Tf_200mm_s": ph["200mm"]["flowing_time_s"], "Tf_700mm_s": ph["700mm"]["flowing_time_s"],
        "diffusion_length_m": analysis["diffusion_length_m"],
        "half_length_m": analysis["half_length_m"],
        "dp_dc_slope_pa": analysis["dp_dc_slope_pa"],
        "dp_dc_slope_first_wave_pa": analysis["dp_dc_slope_first_wave_pa"],
        "onset_event_lag_speed_m_s": analysis["onset_event_lag_speed_m_s"],
        "stop_event_lag_speed_m_s": analysis["stop_event_lag_speed_m_s"],
        "isentropic_slope_consistent_pa": analysis["isentropic_slope_consistent_pa"],
        "isentropic_slope_paper_pa": analysis["isentropic_slope_paper_pa"],
        "wall_time_s": result.wall_time_s, "sim_time_s": float(result.time_s[-1]),
        "analysed_from_s": float(result.time_s[0] + analysis["transient_s"]),
    }


def _fmt(x, spec=".3g"):
    if isinstance(x, bool):
        return "yes" if x else "no"
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return format(x, spec)


def _linear_slope(x, y):
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2:
        return float("nan"), float("nan")
    k, b = np.polyfit(x[ok], y[ok], 1)
    return float(k), float(b)


def _wave_verdict(waves: list, wide) -> str:
    """The verdict of the wave-train row, from the measured rows (nothing hard-coded)."""
    periods = [r["pressure_period_s"] for r in waves if math.isfinite(r["pressure_period_s"])]
    speeds = [abs(r["band_stop_speed_m_s"]) for r in waves if math.isfinite(r["band_stop_speed_m_s"])]
    grows = sum(1 for r in waves if r["dp_drop_200mm_pa"] < r["dp_drop_950mm_pa"])
    whole = sum(1 for r in waves if r["oscillates"])
    k_scales = sorted({r["K_scale"] for r in waves})
    parts = [f"δp grows toward the top in {grows}/{len(waves)} runs"]
    if periods:
        parts.append(f"T = {_fmt(min(periods))}–{_fmt(max(periods))} s "
                     f"(experiment 0.25 s: {_fmt(0.25 / max(periods))}–{_fmt(0.25 / min(periods))}× longer)")
    parts.append("band stop fronts between adjacent probes "
                 + (f"{_fmt(min(speeds))}–{_fmt(max(speeds))} m/s" if speeds else "not resolved (—)"))
    parts.append(f"whole tube static between bands in {whole}/{len(waves)} runs (swing test)")
    parts.append("only with K scaled ×" + ", ×".join(_fmt(k) for k in k_scales)
                 + " (named: not Carman–Kozeny)")
    if wide is not None:
        parts.append(f"at Carman–Kozeny K the same aperture flows {_fmt(wide['flowing_fraction_450mm'])} "
                     "of the time at 450 mm")
    return ("partly: " if grows and periods else "no: ") + "; ".join(parts)


def observations_table(rows: list) -> str:
    """The Markdown table beside SPEC §2's observations, computed from the case rows."""
    by = {r["case"]: r for r in rows}
    base = by.get("base", rows[0])
    osc = [r["case"] for r in rows if r["oscillates"]]
    stopgo = [r["case"] for r in rows if r["stop_and_go"]]
    ap = [r for r in rows if r["sweep"] == "aperture"]
    ap20 = [r for r in rows if r["sweep"] == "aperture_lm20" or r["case"] == "lm_20mm"]
    outlet_rows = [r for r in rows if r["sweep"] in ("aperture", "outlet_length", "orifice_area",
                                                     "hysteresis") and r["outlet_law"] == "air"]
    def _spread(sel):
        speeds = [abs(r["first_front_speed_m_s"]) for r in sel if math.isfinite(r["first_front_speed_m_s"])]
        return (max(speeds) - min(speeds)) / min(speeds) if len(speeds) >= 2 else float("nan")

    lines = ["| SPEC §2 observation | experiment | model (this run set) | reproduced? |",
             "|---|---|---|---|"]

    def add(obs, exp, model, verdict):
        cells = [str(x).replace("|", "\\|") for x in (obs, exp, model, verdict)]
        lines.append("| " + " | ".join(cells) + " |")

    locked = [r["case"] for r in rows if r["phase_locked_probes"] and not r["oscillates"]]
    add("intermittent compact flow arises by itself", "yes, q̄ = 0.01–0.08 m/s",
        f"whole-tube stop-and-go in: {', '.join(osc) or 'no case'}; cell-scale stop-and-go "
        f"phase-locked between the probes (flowing fraction of the tube constant) in: "
        f"{', '.join(locked) or 'no case'}; stop-and-go at 450/700 mm "
        f"in: {', '.join(stopgo) or 'no case'}; base flowing fraction at 450 mm "
        f"{_fmt(base['flowing_fraction_450mm'])}",
        ("no" if not osc else
         "yes, transiently (first seconds; see the cycle table's persistence row)"
         if any(r["sweep"] == "cycle_late" and not r["oscillates"] for r in rows) else "yes"))
    add("outlet blocks and restarts by itself (ticking hourglass: air depression at the orifice)",
        "blockage starts at the outlet",
        "air law, outlet stops / time blocked / q̄/q_B: " + "; ".join(
            f"{r['case']} {r['outlet_blockages']} / {_fmt(r['outlet_blocked_time_s'])} s / "
            f"{_fmt(r['outlet_throttle'], '.3f')}" for r in outlet_rows)
        + f"; bottom-cell ⟨δp⟩ {_fmt(base['bottom_pressure_mean_pa'])} ± "
        f"{_fmt(base['bottom_pressure_std_pa'])} Pa vs stopping depression "
        f"{_fmt(base['outlet_stop_depression_pa'])} Pa (base)",
        "no: the outlet throttles (q̄ < q_B) but its stops are flickers of mean length "
        + ", ".join(f"{_fmt(1e3 * r['outlet_mean_blockage_s'])}" for r in outlet_rows
                    if r["outlet_mean_blockage_s"] < 0.01)
        + f" ms (whole-tube blockage needs ≳ L/|v_bf| ≈ 30 ms; the bottom cell refills through "
        f"the orifice in τ = {_fmt(1e3 * base['orifice_relaxation_time_s'])} ms, base)"
        + ("; blocked for good (never restarts) in " + ", ".join(
            r["case"] for r in outlet_rows if r["outlet_mean_blockage_s"] >= 0.01)
           if any(r["outlet_mean_blockage_s"] >= 0.01 for r in outlet_rows) else ""))
    add("deficit below c_max", "≤ 0.02–0.03",
        f"max c_max − c after the transient {_fmt(base['deficit_max'])} (base)",
        "yes" if base["deficit_max"] <= 0.03 else "no")
    add("decompaction front |v_df| ≈ 11 m/s, independent of q̄", "11 m/s",
        "first front: " + ", ".join(f"{r['case']} {_fmt(abs(r['first_front_speed_m_s']))}" for r in ap)
        + "; ℓ_m = 20 mm: " + ", ".join(f"{_fmt(abs(r['first_front_speed_m_s']))}" for r in ap20)
        + " m/s", f"speed: only with ℓ_m = 20 mm (named, not from SPEC); q̄-independence: no, "
        f"{_fmt(_spread(ap))} relative change (ℓ_m = 0) over q̄ "
        f"{_fmt(min(r['q_mean_m_s'] for r in ap))}–{_fmt(max(r['q_mean_m_s'] for r in ap))} m/s")
    add("blockage front |v_bf| = 20–60 m/s, linear in q̄", "20–60 m/s",
        "whole-tube blockage fronts (coherent stops 950→200 mm): " + ", ".join(
            f"{r['case']} {_fmt(abs(r['blockage_front_speed_m_s']))}" for r in ap + ap20)
        + " m/s (— = none); wave train (stop events between adjacent probes): " + ", ".join(
            f"{r['case']} {_fmt(abs(r['band_stop_speed_m_s']))} (q̄ {_fmt(r['q_mean_m_s'])})"
            for r in rows if r["sweep"] == "wave_train") + " m/s",
        "no: no whole-tube blockage front in the aperture sweeps"
        if not any(math.isfinite(r["blockage_front_speed_m_s"]) for r in ap + ap20)
        else ("in range" if all(20.0 <= abs(r["blockage_front_speed_m_s"]) <= 60.0 for r in ap + ap20
                                if math.isfinite(r["blockage_front_speed_m_s"])) else "no (out of range)"))
    add("pressure drop up to ≈ 3000 Pa, growing toward the top", "≈ 3000 Pa at top",
        f"first wave {_fmt(base['dp_first_wave_950mm_pa'])} Pa at 950 mm → "
        f"{_fmt(base['dp_first_wave_200mm_pa'])} Pa at 200 mm; cycles (1st pct) "
        f"{_fmt(base['dp_drop_950mm_pa'])} → {_fmt(base['dp_drop_200mm_pa'])} Pa (base)",
        "growth toward top: " + ("yes" if base["dp_first_wave_200mm_pa"] < base["dp_first_wave_950mm_pa"] else "no")
        + "; size: " + ("yes" if base["dp_first_wave_200mm_pa"] < -1500 else "no (smaller)"))
    add("overshoot above p₀ after blockage", "yes, slow relaxation",
        f"99th pct of δp at 200 mm {_fmt(base['dp_overshoot_200mm_pa'])} Pa (base)",
        "partly" if base["dp_overshoot_200mm_pa"] > 20 else "no")
    add("time-averaged pressure within 25 Pa of p₀", "≤ 25 Pa",
        "max |⟨δp⟩| over probes: " + ", ".join(f"{r['case']} {_fmt(r['dp_mean_max_abs_pa'])}" for r in rows[:4]) + " Pa",
        "yes" if base["dp_mean_max_abs_pa"] <= 25 else "no")
    tf_ratio = (base["Tf_250mm_s"] / base["Tf_600mm_s"]
                if base["Tf_600mm_s"] and math.isfinite(base["Tf_600mm_s"]) else float("nan"))
    add("T_f ≈ 40 % shorter at 250 mm than at 600 mm", "ratio ≈ 0.6",
        f"T_f(250)/T_f(600) = {_fmt(tf_ratio)} (base)",
        "yes" if 0.5 <= tf_ratio <= 0.7 else "no")
    add("T_f grows with q̄, T falls with q̄ (T ≈ 0.25 s)", "T ≈ 0.25 s",
        "T at 450 mm: " + ", ".join(f"q̄={_fmt(r['q_mean_m_s'])}: {_fmt(r['period_s'])} s" for r in ap)
        + "; wave train T from the δp spectrum: " + ", ".join(
            f"q̄={_fmt(r['q_mean_m_s'])}: {_fmt(r['pressure_period_s'])} s"
            for r in rows if r["sweep"] == "wave_train"),
        "no intrinsic period" if not osc else "see values")
    add("near the top T_f ≈ 10 % of T", "0.1", f"T_f/T at 200 mm {_fmt(base['Tf_over_T_200mm'])} (base)",
        "yes" if 0.05 <= base["Tf_over_T_200mm"] <= 0.2 else "no")
    k, _ = _linear_slope([r["mean_grain_speed_m_s"] for r in rows],
                         [r["air_inlet_ratio"] * r["mean_grain_speed_m_s"] for r in rows])
    add("⟨Q_a/(πR²)⟩ against q̄/c̄ has slope 1 ± 0.02 (mean Darcy flux nil)", "1 ± 0.02",
        f"slope over all cases {_fmt(k, '.4f')}; per-case ratio "
        f"{_fmt(min(r['air_inlet_ratio'] for r in rows), '.3f')}–{_fmt(max(r['air_inlet_ratio'] for r in rows), '.3f')}",
        "yes" if abs(k - 1) <= 0.02 else "no")
    add("period against air diffusion over L/2", "√(D T) vs L/2",
        f"√(D T) = {_fmt(base['diffusion_length_m'])} m vs L/2 = {_fmt(base['half_length_m'])} m "
        f"(base, T at 450 mm = {_fmt(base['period_s'])} s); (L/2)²/D = "
        f"{_fmt(base['half_length_m'] ** 2 / base['pressure_diffusivity_m2_s'])} s with D = "
        f"{_fmt(base['pressure_diffusivity_m2_s'])} m²/s; experiment T ≈ 0.25 s gives √(D T) = "
        f"{_fmt(math.sqrt(base['pressure_diffusivity_m2_s'] * 0.25))} m",
        "— (no whole-tube period)" if not osc else "see values")
    for r in (r for r in rows if r["sweep"] == "wave_train" and math.isfinite(r["pressure_period_s"])):
        add(f"period against air diffusion over L/2, wave train {r['case']}", "√(D T) vs L/2",
            f"√(D T) = {_fmt(math.sqrt(r['pressure_diffusivity_m2_s'] * r['pressure_period_s']))} m "
            f"(D = {_fmt(r['pressure_diffusivity_m2_s'])} m²/s, T = {_fmt(r['pressure_period_s'])} s) "
            f"vs L/2 = {_fmt(r['half_length_m'])} m",
            "no (≪ L/2)" if math.sqrt(r["pressure_diffusivity_m2_s"] * r["pressure_period_s"])
            < 0.5 * r["half_length_m"] else "comparable")
    add("δp–δc loop around an isentropic line", "loop, slope γp₀/(1−c̄) drawn",
        f"fitted slope at 450 mm: developed flow {_fmt(base['dp_dc_slope_pa'])} Pa, first wave "
        f"{_fmt(base['dp_dc_slope_first_wave_pa'])} Pa; consistent γp₀/(c(1−c)) "
        f"{_fmt(base['isentropic_slope_consistent_pa'])} Pa, paper γp₀/(1−c̄) "
        f"{_fmt(base['isentropic_slope_paper_pa'])} Pa (base)",
        "first wave: " + ("yes" if 0.3 < base["dp_dc_slope_first_wave_pa"] / base["isentropic_slope_consistent_pa"] < 3 else "no")
        + "; developed flow: " + ("yes" if 0.3 < base["dp_dc_slope_pa"] / base["isentropic_slope_consistent_pa"] < 3 else "no"))
    # the three candidate mechanisms of a whole-tube cycle (issue 7), each with its evidence
    hyst = sorted([r for r in rows if r["sweep"] == "hysteresis"], key=lambda r: r["outlet_restart_g_ratio"])
    if hyst:
        restarting = [r for r in hyst if not r["outlet_blocked_at_end"]]
        stuck = [r for r in hyst if r["outlet_blocked_at_end"]]
        add("(a) arch at the constriction as a hysteretic outlet: stops at g_eff ≤ 0, "
            "restarts at g_eff/g ≥ r (r = outlet_restart_g_ratio, not from SPEC)",
            "outlet blocked ≈ T − T_f ≈ 0.1–0.2 s, then restarts",
            "r → longest single stop / blocked at the end: " + "; ".join(
                f"{_fmt(r['outlet_restart_g_ratio'], '.3g')} → {_fmt(1e3 * r['outlet_longest_blockage_s'])} ms"
                f" / {_fmt(r['outlet_blocked_at_end'])}" for r in hyst)
            + f"; g_eff/g at the orifice while flowing {_fmt(base['outlet_g_ratio_min'])}–"
            f"{_fmt(base['outlet_g_ratio_max'])} (base)",
            "no: bimodal — the outlet either restarts within "
            + _fmt(1e3 * max([r["outlet_longest_blockage_s"] for r in restarting] or [float("nan")]))
            + " ms or never (" + (", ".join(f"r = {_fmt(r['outlet_restart_g_ratio'])}" for r in stuck) or "none")
            + "): once blocked, the static column's pressure relaxes monotonically to p₀, so "
            "g_eff/g → 1 and no slow restart clock exists")
    lm = by.get("lm_20mm")
    if lm is not None:
        add("(b) a closure with a flowing state (ℓ_m = 20 mm, not from SPEC): the whole "
            "column flows, then jams by the air (J closure decelerates where ∂p/∂z > ρcg)",
            "whole column flows, then a blockage front",
            f"flowing fraction at 450 mm {_fmt(lm['flowing_fraction_450mm'])}; swing "
            f"{_fmt(lm['tube_flowing_swing'])}; face-frames with ∂p/∂z > ρcg "
            f"{_fmt(100 * lm['air_gradient_over_weight_exceeded_fraction'])} % (99th pct of "
            f"(∂p/∂z)/(ρcg) {_fmt(lm['air_gradient_over_weight_p99'])}); q̄/q_B "
            f"{_fmt(lm['outlet_throttle'], '.3f')}",
            ("yes" if lm["oscillates"] else
             "no at J = " + _fmt(lm["J"]) + ", Carman–Kozeny K: the column flows continuously at "
             "the outlet's rate; the depression it builds (δp 1st pct "
             + _fmt(lm["dp_drop_200mm_pa"]) + " Pa at 200 mm) stays below the gradient that "
             "would stop it (see the cycle table for lower J and K)"))
    waves = [r for r in rows if r["sweep"] in ("wave_train", "wave_train_grid")]
    wide = by.get("aperture_3.0mm")
    if waves:
        add("(c) self-excited train of flowing bands from the outlet up (wide aperture, low K)",
            "one band per cycle, T ≈ 0.25 s, tube static between",
            "case: T (δp spectrum) / |v_bf| between adjacent probes / T_f/T at 200 mm / δp 1st pct 950→200 mm / "
            "swing: " + "; ".join(
                f"{r['case']}: {_fmt(r['pressure_period_s'])} s / "
                f"{_fmt(abs(r['band_stop_speed_m_s']))} m/s / {_fmt(r['Tf_over_T_200mm'])} / "
                f"{_fmt(r['dp_drop_950mm_pa'], '.0f')}→{_fmt(r['dp_drop_200mm_pa'], '.0f')} Pa / "
                f"{_fmt(r['tube_flowing_swing'])}" for r in waves)
            + (f"; real K at δ = 3 mm: flowing fraction at 450 mm {_fmt(wide['flowing_fraction_450mm'])}, "
               f"T {_fmt(wide['pressure_period_s'])} s" if wide is not None else ""),
            _wave_verdict(waves, wide))
    forced = by.get("forced_0.25s")
    if forced is not None:
        add("intermittency forced by periodic air injection/suction near the outlet", "yes",
            f"forced at 0.25 s: oscillates {_fmt(forced['oscillates'])}, T at 450 mm {_fmt(forced['period_s'])} s",
            "yes" if forced["oscillates"] else "no")
    return "\n".join(lines)


def cycle_table(rows: list) -> str:
    """The Markdown table of the self-sustained whole-tube cycle (the "cycle" rows) beside
    SPEC §2's observations; empty string if the run set has no cycle rows.

    Every number is computed from the rows; the parameters that are not from SPEC (K scale,
    ℓ_m) and the J used are named in the first row.
    """
    cyc = [r for r in rows if r["sweep"] == "cycle"]
    if not cyc:
        return ""
    grid = sorted([r for r in rows if r["sweep"] in ("cycle", "cycle_grid")
                   and r["J"] == cyc[0]["J"] and r["K_scale"] == cyc[0]["K_scale"]
                   and r["mobility_length_m"] == cyc[0]["mobility_length_m"]
                   and r["aperture_m"] == cyc[0]["aperture_m"]], key=lambda r: -r["cell_size_m"])
    variants = [r for r in rows if r["sweep"] == "cycle_variant"]
    main = cyc[0]
    # the aperture series of the main (J, K, ℓ_m): q̄ dependence of the fronts and the period
    series = sorted([r for r in cyc if r["J"] == main["J"] and r["K_scale"] == main["K_scale"]
                     and r["mobility_length_m"] == main["mobility_length_m"]],
                    key=lambda r: r["q_mean_m_s"])
    lines = ["| SPEC §2 observation | experiment | model: whole-tube cycle | reproduced? |",
             "|---|---|---|---|"]

    def add(obs, exp, model, verdict):
        cells = [str(x).replace("|", "\\|") for x in (obs, exp, model, verdict)]
        lines.append("| " + " | ".join(cells) + " |")

    def name(r):
        return (f"J = {_fmt(r['J'])}, K ×{_fmt(r['K_scale'])}, ℓ_m = {_fmt(1e3 * r['mobility_length_m'])} mm, "
                f"δ = {_fmt(1e3 * r['aperture_m'])} mm, dz = {_fmt(1e3 * r['cell_size_m'])} mm")

    every = list({r["case"]: r for r in cyc + variants + grid}.values())
    osc = [r for r in every if r["oscillates"]]
    add("intermittent flow arises by itself (parameters)", "yes",
        "whole-tube cycle (swing test) in: " + "; ".join(
            f"{name(r)} (swing {_fmt(r['tube_flowing_swing'])})" for r in osc)
        + "; not in: " + ("; ".join(f"{name(r)} (swing {_fmt(r['tube_flowing_swing'])})"
                                   for r in every if not r["oscillates"]) or "—")
        + f". Outlet stops in {name(main)}: {main['outlet_blockages']} (the outlet keeps running; "
        f"the grains above it stop), face-frames with ∂p/∂z > ρcg "
        f"{_fmt(100 * main['air_gradient_over_weight_exceeded_fraction'])} %",
        "yes, with named parameters: K scaled ×" + _fmt(main["K_scale"]) + " (not Carman–Kozeny), ℓ_m = "
        + _fmt(1e3 * main["mobility_length_m"]) + " mm (not from SPEC), J = " + _fmt(main["J"])
        + " (SPEC's adjustable J; paper 450), δ = " + _fmt(1e3 * main["aperture_m"])
        + " mm circular-orifice equivalent (q_B = " + _fmt(main["q_outlet_max_m_s"]) + " m/s)")
    add("deficit below c_max", "≤ 0.02–0.03 (capacitance probe)",
        f"max c_max − c at the 450 mm probe slice {_fmt(main['deficit_max_at_c_probe'])}; anywhere "
        f"in the tube {_fmt(main['deficit_max'])}",
        "at the probe: " + ("yes" if main["deficit_max_at_c_probe"] <= 0.03 else "no")
        + "; anywhere: " + ("yes" if main["deficit_max"] <= 0.03 else "no"))
    vdf = [(r["q_mean_m_s"], abs(r["band_onset_speed_m_s"])) for r in series
           if math.isfinite(r["band_onset_speed_m_s"])]
    spread = ((max(v for _, v in vdf) - min(v for _, v in vdf)) / min(v for _, v in vdf)
              if len(vdf) >= 2 else float("nan"))
    add("decompaction front from the bottom up, |v_df| ≈ 11 m/s, independent of q̄", "11 m/s",
        "band onsets between adjacent probes: " + ", ".join(f"q̄ {_fmt(q)}: {_fmt(v)} m/s" for q, v in vdf)
        + f"; coherent 950→200 mm: {_fmt(abs(main['decompaction_front_speed_m_s']))} m/s",
        ("independent of q̄ (spread " + _fmt(spread, ".2g") + "; lags resolved to ≈ 3 % by the "
         "1 ms frames)" if math.isfinite(spread) and spread < 0.1 else "q̄ dependence " + _fmt(spread))
        + "; speed " + (_fmt(vdf[-1][1] / 11.0) + "× the experiment's" if vdf else "—"))
    vbf = [(r["q_mean_m_s"], abs(r["band_stop_speed_m_s"])) for r in series
           if math.isfinite(r["band_stop_speed_m_s"])]
    k, _ = _linear_slope([q for q, _ in vbf], [v for _, v in vbf])
    add("blockage front from the bottom up, |v_bf| = 20–60 m/s, growing linearly with q̄", "20–60 m/s",
        "band stops between adjacent probes: " + ", ".join(f"q̄ {_fmt(q)}: {_fmt(v)} m/s" for q, v in vbf)
        + f"; slope d|v_bf|/dq̄ = {_fmt(k)} s⁻¹·m/m",
        ("grows with q̄" if math.isfinite(k) and k > 0 else "does not grow with q̄")
        + "; " + ("in range" if vbf and all(20 <= v <= 60 for _, v in vbf) else "partly below 20 m/s"
                  if vbf and any(v < 20 for _, v in vbf) else "—"))
    add("grains move at a few 0.1 m/s", "few 0.1 m/s",
        f"mean speed while flowing at 450 mm {_fmt(main['mean_speed_while_flowing_m_s'])} m/s; "
        f"v̄ = q̄/c̄ = {_fmt(main['mean_grain_speed_m_s'])} m/s",
        "yes" if 0.05 <= main["mean_speed_while_flowing_m_s"] <= 1.0 else "no")
    add("pressure drops while grains flow, up to ≈ 3000 Pa near the top, growing upward", "≈ 3000 Pa",
        f"1st percentile of δp: {_fmt(main['dp_drop_950mm_pa'], '.0f')} Pa at 950 mm → "
        f"{_fmt(main['dp_drop_200mm_pa'], '.0f')} Pa at 200 mm",
        "growth: " + ("yes" if main["dp_drop_200mm_pa"] < main["dp_drop_950mm_pa"] else "no")
        + f"; size: {_fmt(main['dp_drop_200mm_pa'] / -3000.0)}× the experiment's")
    add("after blockage the pressure overshoots above p₀ and relaxes slowly", "yes",
        f"99th percentile of δp at 200 mm {_fmt(main['dp_overshoot_200mm_pa'], '.0f')} Pa",
        "yes" if main["dp_overshoot_200mm_pa"] > 100 else "no")
    add("time-averaged pressure within 25 Pa of p₀", "≤ 25 Pa",
        f"max |⟨δp⟩| over the probes {_fmt(main['dp_mean_max_abs_pa'], '.0f')} Pa",
        "yes" if main["dp_mean_max_abs_pa"] <= 25 else "no (mean depression)")
    ratio = main["Tf_250mm_s"] / main["Tf_600mm_s"] if main["Tf_600mm_s"] else float("nan")
    add("T_f ≈ 40 % shorter at 250 mm than at 600 mm", "T_f(250)/T_f(600) ≈ 0.6",
        f"T_f(250)/T_f(600) = {_fmt(ratio)}; T_f at 200/700 mm {_fmt(main['Tf_200mm_s'])}/"
        f"{_fmt(main['Tf_700mm_s'])} s",
        "shorter near the top: " + ("yes" if ratio < 1 else "no")
        + ("; size yes" if 0.5 <= ratio <= 0.7 else "; size no"))
    add("near the top T_f ≈ 10 % of T", "0.1", f"T_f/T at 200 mm {_fmt(main['Tf_over_T_200mm'])}",
        "yes" if 0.05 <= main["Tf_over_T_200mm"] <= 0.2 else "no (longer)")
    add("period T ≈ 0.25 s, falling with q̄", "T ≈ 0.25 s",
        "T (flow episodes at 450 mm / δp spectrum): " + ", ".join(
            f"q̄ {_fmt(r['q_mean_m_s'])}: {_fmt(r['period_s'])} / {_fmt(r['pressure_period_s'])} s"
            for r in series),
        f"T (δp spectrum) = {_fmt(main['pressure_period_s'] / 0.25)}× the experiment's; with q̄: "
        + ("falls" if len(series) >= 2 and series[-1]["pressure_period_s"] < series[0]["pressure_period_s"]
           else "grows (experiment: falls)"))
    T_main = main["pressure_period_s"]
    dl = math.sqrt(main["pressure_diffusivity_m2_s"] * T_main) if math.isfinite(T_main) else float("nan")
    add("period against air diffusion over L/2", "√(D T) vs L/2",
        f"√(D T) = {_fmt(dl)} m (D = {_fmt(main['pressure_diffusivity_m2_s'])} m²/s with K ×"
        f"{_fmt(main['K_scale'])}, T = {_fmt(T_main)} s) vs L/2 = {_fmt(main['half_length_m'])} m; "
        f"with Carman–Kozeny D ({_fmt(main['pressure_diffusivity_m2_s'] / main['K_scale'])} m²/s) "
        f"√(D T) would be {_fmt(math.sqrt(main['pressure_diffusivity_m2_s'] / main['K_scale'] * T_main))} m",
        "no (≪ L/2)" if dl < 0.3 * main["half_length_m"] else "comparable")
    add("mean Darcy flux nil: ⟨Q_a/(πR²)⟩ = q̄/c̄", "ratio 1 ± 0.02",
        f"⟨Q_a/(πR²)⟩/(q̄/c̄) = {_fmt(main['air_inlet_ratio'], '.4f')}",
        "yes" if abs(main["air_inlet_ratio"] - 1) <= 0.02 else "no")
    add("δp–δc loop around an isentropic line", "loop",
        f"fitted slope at 450 mm {_fmt(main['dp_dc_slope_pa'])} Pa; γp₀/(c(1−c)) "
        f"{_fmt(main['isentropic_slope_consistent_pa'])} Pa",
        "near the line" if 0.3 < main["dp_dc_slope_pa"] / main["isentropic_slope_consistent_pa"] < 3 else "off the line")
    for late in (r for r in rows if r["sweep"] == "cycle_late"):
        add("the cycle persists (statistically steady state)", "yes",
            f"{late['case']} (t = {_fmt(late['analysed_from_s'])}–{_fmt(late['sim_time_s'])} s) against "
            f"{main['case']} (first seconds): swing {_fmt(late['tube_flowing_swing'])} vs "
            f"{_fmt(main['tube_flowing_swing'])}, T (δp spectrum) {_fmt(late['pressure_period_s'])} vs "
            f"{_fmt(main['pressure_period_s'])} s, q̄ {_fmt(late['q_mean_m_s'])} vs {_fmt(main['q_mean_m_s'])} m/s, "
            f"max |⟨δp⟩| {_fmt(late['dp_mean_max_abs_pa'], '.0f')} vs {_fmt(main['dp_mean_max_abs_pa'], '.0f')} Pa, "
            f"c̄ {_fmt(late['c_mean'], '.4f')} vs {_fmt(main['c_mean'], '.4f')}; (L/2)²/D = "
            f"{_fmt(late['half_length_m'] ** 2 / late['pressure_diffusivity_m2_s'])} s",
            "yes" if late["oscillates"] else
            "no: a transient of the first seconds — as the mean depression relaxes (over ≈ (L/2)²/D) "
            "and the column decompacts, it becomes a train of several bands at once")
    if len(grid) >= 2:
        add("mesh: the cycle under dz refinement", "—",
            "; ".join(f"dz {_fmt(1e3 * r['cell_size_m'])} mm: T (δp spectrum) {_fmt(r['pressure_period_s'])} s, v_df "
                      f"{_fmt(abs(r['band_onset_speed_m_s']))}, v_bf {_fmt(abs(r['band_stop_speed_m_s']))} m/s, "
                      f"T_f/T(200) {_fmt(r['Tf_over_T_200mm'])}, oscillates {_fmt(r['oscillates'])}" for r in grid),
            "period change " + ", ".join(
                f"{_fmt(1e3 * a['cell_size_m'])}→{_fmt(1e3 * b['cell_size_m'])} mm "
                f"{_fmt(100 * (b['pressure_period_s'] / a['pressure_period_s'] - 1), '.2g')} %"
                for a, b in zip(grid[:-1], grid[1:])))
    return "\n".join(lines)


def cases_table(rows: list) -> str:
    """Markdown table of the case rows (the main numbers of each run)."""
    cols = [("case", "case", None), ("outlet", "outlet_law", None), ("J", "J", ".4g"),
            ("K×", "K_scale", ".3g"),
            ("ℓ_m mm", "mobility_length_m", None), ("δ mm", "aperture_m", None),
            ("ℓ_o mm", "orifice_length_m", None), ("A_o/πR²", "orifice_area_fraction", ".3g"),
            ("restart g/g", "outlet_restart_g_ratio", ".2g"),
            ("dz mm", "cell_size_m", None),
            ("q_B m/s", "q_outlet_max_m_s", ".3g"), ("q̄ m/s", "q_mean_m_s", ".3g"),
            ("q̄/q_B", "outlet_throttle", ".3f"), ("outlet stops", "outlet_blockages", None),
            ("outlet blocked s", "outlet_blocked_time_s", ".3g"),
            ("mean stop s", "outlet_mean_blockage_s", ".2g"),
            ("⟨δp⟩ bottom", "bottom_pressure_mean_pa", ".3g"),
            ("σ(δp) bottom", "bottom_pressure_std_pa", ".3g"),
            ("osc", "oscillates", None), ("phase-locked", "phase_locked_probes", None),
            ("swing", "tube_flowing_swing", ".2f"),
            ("flow frac 450", "flowing_fraction_450mm", ".2f"),
            ("v_df first", "first_front_speed_m_s", ".3g"),
            ("v_df cyc", "decompaction_front_speed_m_s", ".3g"),
            ("v_bf cyc", "blockage_front_speed_m_s", ".3g"), ("T s", "period_s", ".3g"),
            ("T(δp) s", "pressure_period_s", ".3g"),
            ("band v_df", "band_onset_speed_m_s", ".3g"), ("band v_bf", "band_stop_speed_m_s", ".3g"),
            ("longest stop s", "outlet_longest_blockage_s", ".3g"),
            ("blocked at end", "outlet_blocked_at_end", None),
            ("∂p/∂z>ρcg", "air_gradient_over_weight_exceeded_fraction", ".2%"),
            ("δp₁ 200", "dp_first_wave_200mm_pa", ".4g"), ("δp₁ 950", "dp_first_wave_950mm_pa", ".4g"),
            ("max abs ⟨δp⟩", "dp_mean_max_abs_pa", ".3g"), ("Q_a ratio", "air_inlet_ratio", ".4f"),
            ("wall s", "wall_time_s", ".3g")]
    head = "| " + " | ".join(c[0] for c in cols) + " |"
    sep = "|" + "---|" * len(cols)
    out = [head, sep]
    for r in rows:
        cells = []
        for _, key, spec in cols:
            val = r[key]
            if key in ("mobility_length_m", "aperture_m", "orifice_length_m", "cell_size_m"):
                cells.append(_fmt(val * 1e3, ".3g"))
            elif spec is None:
                cells.append(_fmt(val) if not isinstance(val, (str, int)) or isinstance(val, bool)
                             else str(val))
            else:
                cells.append(_fmt(val, spec))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)
