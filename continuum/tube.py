"""Lab-frame 1D model of the whole tube: hopper, compact column, constriction.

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
- optional arch (``outlet_held_s``): in the given windows no grain leaves, whatever the law
  says, and air still crosses the orifice (the twin of a DEM run's arch-blocked stages).
- optional forcing: a periodic air mass source in one cell near the outlet (injection and
  suction, SPEC §2 last item).
- optional outlet pressure forcing (``outlet_forcing``): the outside pressure below the
  constriction becomes p_out(t) = p₀ + δp(t), t counted from the opening, with the DEM's
  waveforms (``[air]`` ``outlet_forcing`` of a run config: square, sine or a piecewise-linear
  table, amplitude/offset/period/duty/phase; continuum/forcing.py). Both outlet laws
  and the Darcy stage see p_out where they saw p₀; so does the air law's g_eff, so that an
  injection (δp > 0) pushes against the grains in the orifice. This is what makes the model
  a DEM section's continuum twin (validation/twin.py).

What the air outlet does (in this model): it throttles — the bottom
cell's pressure settles within the ≈ 23 Pa stopping depression and q̄ falls below q_B (by
≈ 10 % at the base parameters, to 0.16 q_B with a 1 %-area orifice) — with sub-millisecond
outlet stops, but no whole-tube cycle: the Darcy leak through the orifice refills the bottom
within ≈ 30 µs (the bottom cell's relaxation time dz ℓ_eff (1 − c) η_a/(γ p K)), far faster
than a column-scale depression can build there. A further structural reason: the J closure
has no steady flowing state with ũ > 0 (it accelerates unless ∂p/∂z = ρ c g), so flow in the
tube is always cell-scale stop-and-go.
- ``closed_ends=True`` shuts both ends for grains and air (conservation tests).

Candidate mechanisms of a whole-tube cycle (``--compare``, ``--scan``)
----------------------------------------------------------------------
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
from continuum.forcing import (FORCING_KEYS, OUTLET_FORCINGS, forcing_arguments,
                               validate_outlet_forcing)
from continuum.forcing import outlet_pressure_offset as _outlet_pressure_offset_py
from continuum.validate import ParameterError, require_choice, require_positive, require_range

__all__ = ["TubeParams", "TubeState", "TubeResult", "TubeStepper", "advance_tube",
           "beverloo_flux_m_s", "initial_static_column", "state_from_profiles", "run_tube",
           "air_density_at", "pressure_from_state"]

# the forcing's δp(t), compiled from continuum/forcing.py's one source
outlet_pressure_offset = njit(cache=True)(_outlet_pressure_offset_py)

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
    outlet_held_s : tuple of (float, float)
        Windows (start, end), s since the opening, in which an arch holds the grains at the
        constriction: no grain leaves, whatever the outlet law says, while air still crosses
        the orifice by Darcy flow through the arch's packing. The twin of a DEM run with
        ``protocol.blocked_s`` stages, whose arch beads are frozen in the cone. Sorted, not
        overlapping; an end may be ``math.inf``. Empty (default): never held.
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
    outlet_forcing : {"none", "square", "sine", "table"}
        Outlet pressure forcing p_out(t) = p₀ + δp(t) (module docstring); "none": p_out = p₀.
    outlet_amplitude_pa, outlet_offset_pa : float
        A and the offset of δp, Pa (square and sine; the offset also shifts a table).
    outlet_period_s : float or None
        T, s: required by square and sine; a table repeats every T when it is set.
    outlet_duty : float
        Fraction of a square period at offset + A (injection: the grains are held).
    outlet_phase : float
        Shift of square and sine waves, a fraction of the period in [0, 1).
    outlet_table_time_s, outlet_table_pressure_pa : tuple of float or None
        The table's points: times since opening (s, strictly increasing from 0) and δp (Pa).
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
    outlet_held_s: tuple = ()
    hopper_flux_max_m_s: float | None = None
    hopper_pressure_pa: float | None = None
    closed_ends: bool = False
    forcing_amplitude_m_s: float = 0.0
    forcing_period_s: float = 0.25
    forcing_height_m: float | None = None
    outlet_forcing: str = "none"
    outlet_amplitude_pa: float = 0.0
    outlet_offset_pa: float = 0.0
    outlet_period_s: float | None = None
    outlet_duty: float = 0.5
    outlet_phase: float = 0.0
    outlet_table_time_s: tuple | None = None
    outlet_table_pressure_pa: tuple | None = None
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
        # at least one grain diameter: a smaller aperture passes no grain, and its length
        # ℓ_o = δ divides the outlet's pressure term (δ = 0 divided by zero)
        require_range("outlet_aperture_m", self.outlet_aperture_m, self.grain_diameter_m,
                      2.0 * self.tube_radius_m)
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
        self._validate_outlet_held()
        if self.hopper_flux_max_m_s is not None:
            require_range("hopper_flux_max_m_s", self.hopper_flux_max_m_s, 0.0, 10.0)
        if self.hopper_pressure_pa is not None:
            require_positive("hopper_pressure_pa", self.hopper_pressure_pa)
        require_choice("closed_ends", self.closed_ends, (True, False))
        require_range("forcing_amplitude_m_s", self.forcing_amplitude_m_s, -1.0, 1.0)
        require_positive("forcing_period_s", self.forcing_period_s)
        if self.forcing_height_m is not None:
            require_range("forcing_height_m", self.forcing_height_m, 0.0, self.tube_length_m)
        self._validate_outlet_forcing()
        require_range("mobility_length_m", self.mobility_length_m, 0.0, 1.0)
        require_range("cfl", self.cfl, 0.0, 0.9, lo_open=True)
        require_positive("dt_max_s", self.dt_max_s)

    def _validate_outlet_held(self) -> None:
        allowed = "(start, end) pairs of times since the opening, s, 0 ≤ start < end, sorted " \
                  "and not overlapping (an end may be inf)"
        try:
            windows = tuple((float(a), float(b)) for a, b in self.outlet_held_s)
        except (TypeError, ValueError):
            raise ParameterError("outlet_held_s", self.outlet_held_s, allowed) from None
        last = 0.0
        for a, b in windows:
            if not (math.isfinite(a) and a >= last and b > a) or math.isnan(b):
                raise ParameterError("outlet_held_s", self.outlet_held_s, allowed)
            last = b
        object.__setattr__(self, "outlet_held_s", windows)

    def outlet_held_arguments(self) -> tuple:
        """The held windows as :func:`advance_tube`'s (held_t0, held_t1) arrays, s."""
        w = np.asarray(self.outlet_held_s, dtype=float).reshape(-1, 2)
        return np.ascontiguousarray(w[:, 0]), np.ascontiguousarray(w[:, 1])

    def _validate_outlet_forcing(self) -> None:
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        values = {k: getattr(self, k) for k in ("outlet_forcing", "outlet_offset_pa",
                                                *FORCING_KEYS)}
        table = validate_outlet_forcing(values, defaults, self.p0_pa)
        if self.outlet_forcing != "none" and self.closed_ends:
            raise ParameterError("outlet_forcing", self.outlet_forcing,
                                 "'none' when closed_ends is set (the outlet is shut)")
        if table is not None:
            object.__setattr__(self, "outlet_table_time_s", table[0])
            object.__setattr__(self, "outlet_table_pressure_pa", table[1])

    # Derived quantities -------------------------------------------------------------------
    def outlet_forcing_arguments(self) -> tuple:
        """The forcing arguments of :func:`advance_tube` (out_kind .. out_table_dp)."""
        return forcing_arguments({k: getattr(self, k) for k in ("outlet_forcing",
                                                              "outlet_offset_pa",
                                                              *FORCING_KEYS)})

    def outlet_pressure_pa(self, time_s):
        """p_out(t) = p₀ + δp(t), Pa, at times since the opening (s; scalar or array)."""
        args = self.outlet_forcing_arguments()
        t = np.asarray(time_s, dtype=float)
        flat = np.array([outlet_pressure_offset(float(x), *args) for x in t.ravel()])
        return self.p0_pa + flat.reshape(t.shape)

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
        return rel.permeability_m2(c, self.permeability_m2, self.permeability_scale,
                                   self.grain_diameter_m)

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


_carman_kozeny = njit(cache=True)(rel.carman_kozeny)


@njit(cache=True)
def _permeability(c, k_const, k_scale, d):
    """K at particle fraction c, m²: constant if k_const > 0, else Carman–Kozeny."""
    if k_const > 0.0:
        return k_const * k_scale
    return _carman_kozeny(c, d, k_scale)


@njit(cache=True)
def _air_per_grain_face(m, c, f, downward, mu_hopper):
    """Air mass per grain volume m/c on inner face f (between cells f−1 and f), kg/m³.

    Upwind cell with a Koren-limited slope (κ = 1/3 where smooth, TVD: bounded by its
    neighbours, so m stays positive), as the bubble model's second-order scheme does
    (continuum/bubble.py); first-order upwind next to the bottom end or an empty cell. The
    hopper above face 0 holds ``mu_hopper``. First-order upwind here added a numerical
    diffusion v dz/2 to the air carried with the grains.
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
                    c_b, m_b, g_in, a_in, r, p_out):
    """Superficial grain flux through the orifice with the air ("ticking hourglass") law, m/s.

    Solves q = Q(c', p'(q)) by bisection, backward Euler in the bottom cell: c', m' are the
    bottom cell's particle fraction and air mass after the step if the outlet discharges q
    (grains leave carrying their pore air m_b/c_b; the inflow from above is g_in, carrying
    a_in, capped so the cell fills to c_max at most), p' = EOS(c', m'), and
        Q = q_B (c'/c_max)^α √(max(0, g_eff/g)),  g_eff = g + φ (p' − p_out)/(ρ c' ℓ_o),
    φ (p' − p_out) being the pressure drop across the orifice itself (the rest of p' − p_out
    is lost over the half cell above it, in series); p_out is the outside pressure (p₀, or
    p₀ + δp(t) under the outlet pressure forcing), p₀ only the EOS reference. Q decreases with q (more outflow → lower c', p'),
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
            ratio = 1.0 + phi * (pn - p_out) / (rho * c_new * g * ell_o)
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


# Long by design: a numba kernel; one time step's stages share a dozen local arrays (STYLE: kernels pure).
@njit(cache=True, fastmath=True)
def advance_tube(c, m, p, v, t, t_end,
                 dz, J, c_max, g, rho, gamma, p0, rho_a0, eta, k_const, k_scale, d,
                 q_out_max, out_alpha, q_hopper_max, p_hopper, closed,
                 forcing_amp, forcing_period, forcing_cell, mob_len, cfl, dt_max,
                 out_law, ell_o, area_o, restart_ratio,
                 out_kind, out_amp, out_offset, out_period, out_duty, out_phase,
                 out_table_t, out_table_dp, held_t0, held_t1,
                 work, accum, darcy_face_accum, outlet_state):
    """Advance the tube state from t to t_end in place; return (t, n_steps).

    Compiled with fastmath (faster; README): re-association only changes round-off, and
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
    out_kind .. out_table_dp : int, float, (k,) float arrays
        The outlet pressure forcing (:func:`outlet_pressure_offset`): waveform code,
        amplitude (Pa), offset (Pa), period (s, ≤ 0: a table is not repeated), duty, phase,
        table times (s) and δp (Pa). The outside pressure at the end of each step,
        p_out = p₀ + δp(t + dt), is what the implicit outlet law and the implicit Darcy stage
        see below the bottom cell.
    held_t0, held_t1 : (w,) float arrays
        Windows (s) in which an arch holds the grains at the outlet (``outlet_held_s``): a
        step whose midpoint lies in one passes no grain out; air still crosses the orifice.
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
        p_out = p0 + outlet_pressure_offset(t + dt, out_kind, out_amp, out_offset, out_period,
                                            out_duty, out_phase, out_table_t, out_table_dp)
        rho_out = rho_a0 * (p_out / p0) ** (1.0 / gamma)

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
        held = False
        t_mid = t + 0.5 * dt
        for w in range(held_t0.shape[0]):
            if held_t0[w] <= t_mid < held_t1[w]:
                held = True
        if closed or held:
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
                    outlet_g_ratio(p[n - 1], cb, p_out, rho, g, ell_o, phi) < restart_ratio:
                qo = 0.0
            else:
                qo = outlet_air_flux(q_out_max, c_max, out_alpha, rho, g, p0, rho_a0, gamma,
                                     ell_o, phi, cb, m[n - 1], g_in, a_in, r, p_out)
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
            T[n] = 0.5 * (rho_out + rho_air_cell[n - 1]) * _permeability(c[n - 1], k_const, k_scale, d) / (eta * (r_half + r_orifice))
        for f in range(1, n):
            cf = 0.5 * (c[f - 1] + c[f])
            T[f] = 0.5 * (rho_air_cell[f - 1] + rho_air_cell[f]) * _permeability(cf, k_const, k_scale, d) / (eta * dz)
        # δm_i (1 + r (T_i + T_{i+1}) β_i) − r T_i β_{i−1} δm_{i−1} − r T_{i+1} β_{i+1} δm_{i+1}
        #   = r [T_{i+1} (p*_{i+1} − p*_i) − T_i (p*_i − p*_{i−1})], ghosts p_h (top), p_out (bottom)
        for i in range(n):
            p_above = pst[i - 1] if i > 0 else p_hopper
            p_below = pst[i + 1] if i < n - 1 else p_out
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
        F[n] = -T[n] * (p_out - pst[n - 1])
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
                rf = 0.5 * (rho_out + rho_air_cell[n - 1])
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
    """The arguments of :func:`advance_tube` after t_end, in order (dz .. held_t1)."""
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
            float(params.outlet_restart_g_ratio)) + params.outlet_forcing_arguments() \
        + params.outlet_held_arguments()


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
