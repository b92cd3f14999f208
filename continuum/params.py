"""Parameters of the paper's front-frame bubble model (shared/SPEC.md §3, §5).

One frozen dataclass, :class:`BubbleParams`, holds every number a bubble run uses: the
paper's stated values (J = 450, K = 20e-12 m², c_max = 0.63, a 1.4 m domain meshed at 2 mm,
27 ms, initial amplitudes δc = 0.001, δp ≈ 600 Pa, δv = 3e-3 m/s, SPEC §3 constants) and, as
named fields with documented defaults, every detail the paper leaves open (SPEC §5, last
bullet). Validation happens on construction and raises
:class:`continuum.validate.ParameterError` naming the field, its value and the allowed range.

Open choices and why their defaults were chosen
-----------------------------------------------
``profile_width_m`` = 0.05 m
    e-folding width W of the 1/cosh initial profiles of c and v (above the front). Its
    full width at half maximum, 2·acosh(2)·W ≈ 0.13 m, is a fraction of the ≈ 0.3 m flowing
    region the experiment's front speeds imply (11 m/s decompaction front × T_f ≈ 25 ms).
    The outputs are sensitive to it (the model is convectively unstable: the bubble seen at
    27 ms grew out of the initial tail, see bubble.py), so it is the first open choice to
    quote with any result.
``velocity_width_m`` = 0.05 m
    the same width for v: the paper gives one shape for both.
``profile_centre_m`` = 0.0
    distance of the 1/cosh centre above the front. At 0 the cut at the front removes exactly
    the lower half, so c⁺ and v⁺ at the front are the stated amplitudes and the initial front
    speed |v_bf| = δv c⁺/δc follows from the paper's numbers alone.
``pressure_below_width_m`` = 0.025 m
    e-folding width of the 1/cosh decay of δp below the front ("faster decay below"); half the
    width above. Pressure diffusion (D ≈ 0.41 m²/s) erases this shape within
    W²/D ≈ 1.5 ms, inside the transient that ``transient_s`` cuts; it still moves the K at
    which ΔA_p/Δz vanishes by ±15 % between W/4 and W (README, sensitivity of the fit).
``pressure_amplitude_rule`` = "consistent"
    how δp is tied to δc above the front, pointwise: ``"consistent"`` δp = −γp₀/(c(1−c))·δc
    (the slope SPEC §4.6 derives from conserving the air carried by the grains; at
    c = 0.629, δc = 0.001 it gives 1.4e5/(0.629·0.371)·0.001 = 599.9 Pa — the paper's
    "≈ 600 Pa"); ``"paper"`` δp = −γp₀/(1−c)·δc (the line the paper draws: only 377 Pa, so it
    cannot be the reading behind 0.001 ↔ 600 Pa); ``"given"`` δp ∝ δc with peak
    ``pressure_amplitude_pa``.
``diffusivity_mode`` = "constant"
    D = γp₀K/((1−c_max)η_a) everywhere (the paper gives K as one constant and the local
    (p, c) variation of D is < 1 %), or ``"local"`` D = γpK/((1−c)η_a) at every node.
``diffusion_in_flowing_region`` = True
    eq. 4 keeps D ∂²p/∂z² everywhere, because Darcy permeation (eq. 3) acts in the flowing
    bubble as well (the bubble's diffusion time W²/D ≈ 6 ms is comparable to its transit
    time W/|v_bf| ≈ 4 ms, so permeation there is not negligible), and the air jump condition
    itself uses the Darcy flux on the flowing side. SPEC §5's "in static regions only the
    pressure diffuses" is read as "in static regions only p evolves". ``False`` drops the
    term wherever a node touches a cell with c < c_max or v ≠ 0 (the other reading; note
    that "static" then ends where the initial tails are cut, ``tail_cutoff``); it changes the
    outputs by an order of magnitude, so it is kept to measure that.
``transient_s`` = 9e-3 s
    ΔA_p/Δz ignores the first 9 ms (the paper's first profile time after 0). The paper's
    initial amplitudes are not a state of the model: within ≈ 5 ms the J closure
    accelerates the grains from 3e-3 to ≈ 0.02 m/s while diffusion drains the initial
    600 Pa to ≈ 370 Pa, after which |A_p| relaxes towards ≈ 400 Pa (J = 450). Over the
    default sweeps the minimum of |A_p| (the end of the transient) falls between 3 and
    15 ms; at 9 ms the 1 mm and 2 mm meshes agree on ΔA_p/Δz to 0.2 % (second-order
    scheme). The ``paper`` preset cuts at 13.5 ms (the fit; the J zero moves 79 → 42 as the
    cut goes 3 → 13.5 ms).
``amplification_definition`` = "fit"
    ``"fit"``: least-squares slope of |A_p| against distance travelled after the transient
    (robust; one number per run); ``"max_slope"``: the signed local slope of largest
    magnitude after the transient on a ``slope_window_m`` moving window (the paper's
    "max |dA_p/dz_f|", sign kept so that damping is negative; it picks up what is left of
    the transient and comes out ≈ 2× the fit); ``"max_abs_slope"``: its magnitude, the
    paper's words taken literally (never negative, so it cannot show damping); ``"secant"``:
    (|A_p|(end) − |A_p|(transient))/Δs. Positive values: the depression grows as it rises.
``slope_window_m`` = 0.01 m
    travel window of the local slopes of ``"max_slope"`` (five meshes: smooths the
    grid-scale jitter of a minimum taken over nodes).
``tail_cutoff`` = 1e-7
    the 1/cosh tails are tapered smoothly (C∞) from 100× this fraction of the peak down to
    exactly zero at it, so the top of the domain carries c = c_max, v = 0 and p = p₀
    exactly and the data have no step for the J closure's short-wave growth to amplify
    (bubble.py); at W = 0.05 m the taper lies 0.61–0.84 m above the front. The front eats
    ≈ 0.32 m of the initial tail in 27 ms (down to the 1e-3 level), so any cutoff ≤ 1e-6
    gives the same result; a hard cut at 1e-2 breaks the run (the known trap).
``domain_above_front_m`` = 0.9 m
    part of the 1.4 m domain above the initial front: it must hold the tail down to
    ``tail_cutoff`` (checked on construction). The 0.5 m below is ≈ 5 diffusion lengths
    √(D·27 ms) ≈ 0.1 m, so p = p₀ holds there.
``safety_factor`` = 0.8
    fraction of the explicit stability limit used as time step (see bubble.py); halving it
    changes the outputs by < 1e-3 relative.
``advection_scheme`` = "second_order"
    numerics, not an open choice of the paper: the default is second order in space (its
    ΔA_p/Δz at 2 mm equals the mesh-converged value within 0.1 %); ``"upwind_cv"`` and
    ``"first_order"`` are kept for the convergence study (bubble.py says why only upwind
    c and v run at meshes below 1 mm).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from continuum import relations
from continuum.validate import (ParameterError, require_choice, require_positive,
                                require_range)

__all__ = ["BubbleParams", "PRESETS", "DEFAULT_PRESET", "PRESSURE_AMPLITUDE_RULES", "DIFFUSIVITY_MODES",
           "AMPLIFICATION_DEFINITIONS", "ADVECTION_SCHEMES", "DEFAULT_SNAPSHOT_TIMES_S"]

PRESSURE_AMPLITUDE_RULES = ("consistent", "paper", "given")
DIFFUSIVITY_MODES = ("constant", "local")
AMPLIFICATION_DEFINITIONS = ("fit", "max_slope", "max_abs_slope", "secant")
ADVECTION_SCHEMES = ("second_order", "upwind_cv", "first_order")
DEFAULT_SNAPSHOT_TIMES_S = (0.0, 9e-3, 15e-3, 21e-3, 27e-3)


@dataclass(frozen=True)
class BubbleParams:
    """Every parameter of one front-frame bubble run (SI units; SPEC §3, §5).

    Attributes
    ----------
    J : float
        Dimensionless prefactor of the J closure (SPEC §4.10), [0, 1e4].
    permeability_m2 : float
        Packing permeability K, m², constant (the paper's 20e-12), (0, 1e-8].
    c_max : float
        Static packing fraction, (0, 1).
    domain_length_m, domain_above_front_m : float
        Domain length and the part of it above the initial front, m.
    mesh_m : float
        Mesh spacing dξ, m; both parts of the domain must be whole numbers of ≥ 10 cells.
    duration_s : float
        Simulated time, s.
    snapshot_times_s : tuple of float
        Times at which p, c, v profiles are stored, s, increasing, within [0, duration_s].
    deficit_amplitude : float
        δc, the initial peak of c_max − c, (0, c_max).
    velocity_amplitude_m_s : float
        δv, initial peak grain velocity, m/s (downward positive), (0, 100].
    pressure_amplitude_rule, pressure_amplitude_pa
        How δp follows from δc (see module docstring); the Pa value is used by ``"given"``.
    profile_width_m, velocity_width_m, profile_centre_m, pressure_below_width_m : float
        Shape of the initial 1/cosh profiles, m (module docstring).
    tail_cutoff : float
        Relative level under which the initial profiles are set to zero.
    diffusivity_mode : str
        ``"constant"`` or ``"local"`` pressure diffusivity D.
    diffusion_in_flowing_region : bool
        Keep D ∂²p/∂ξ² inside the bubble (eq. 4 everywhere).
    transient_s, amplification_definition, slope_window_m
        Definition of ΔA_p/Δz (module docstring).
    safety_factor : float
        Fraction of the explicit stability limit used as time step, (0, 1].
    advection_scheme : str
        ``"second_order"`` or ``"first_order"`` (the spatial discretisation; bubble.py).
    gamma, p0_pa, air_viscosity_pa_s, gravity_m_s2, grain_density_kg_m3 : float
        SPEC §3 constants.
    max_steps : int
        Hard cap on time steps (a run hitting it raises instead of running away).
    """

    J: float = 450.0
    permeability_m2: float = 20e-12
    c_max: float = relations.C_MAX_ASSUMED
    domain_length_m: float = 1.4
    domain_above_front_m: float = 0.9
    mesh_m: float = 2e-3
    duration_s: float = 27e-3
    snapshot_times_s: tuple = DEFAULT_SNAPSHOT_TIMES_S
    deficit_amplitude: float = 1e-3
    velocity_amplitude_m_s: float = 3e-3
    pressure_amplitude_rule: str = "consistent"
    pressure_amplitude_pa: float = 600.0
    profile_width_m: float = 0.05
    velocity_width_m: float = 0.05
    profile_centre_m: float = 0.0
    pressure_below_width_m: float = 0.025
    tail_cutoff: float = 1e-7
    diffusivity_mode: str = "constant"
    diffusion_in_flowing_region: bool = True
    transient_s: float = 9e-3
    amplification_definition: str = "fit"
    slope_window_m: float = 0.01
    safety_factor: float = 0.8
    advection_scheme: str = "second_order"
    gamma: float = relations.GAMMA_AIR
    p0_pa: float = relations.P0_PA
    air_viscosity_pa_s: float = relations.AIR_VISCOSITY_PA_S
    gravity_m_s2: float = relations.GRAVITY_M_S2
    grain_density_kg_m3: float = relations.GRAIN_DENSITY_KG_M3
    max_steps: int = 2_000_000

    def __post_init__(self):
        require_range("J", self.J, 0.0, 1e4)
        require_range("permeability_m2", self.permeability_m2, 0.0, 1e-8, lo_open=True)
        require_range("c_max", self.c_max, 0.0, 1.0, lo_open=True, hi_open=True)
        require_range("domain_length_m", self.domain_length_m, 0.0, 100.0, lo_open=True)
        require_range("domain_above_front_m", self.domain_above_front_m, 0.0,
                      self.domain_length_m, lo_open=True, hi_open=True)
        below = self.domain_length_m - self.domain_above_front_m
        require_range("mesh_m", self.mesh_m, 0.0, min(self.domain_above_front_m, below) / 10.0,
                      lo_open=True)
        for name, part in (("domain_above_front_m", self.domain_above_front_m),
                           ("domain_length_m", self.domain_length_m)):
            cells = part / self.mesh_m
            if abs(cells - round(cells)) > 1e-6 * max(1.0, cells):
                raise ParameterError(name, part,
                                     f"an integer multiple of mesh_m = {self.mesh_m!r}")
        require_range("duration_s", self.duration_s, 0.0, 10.0, lo_open=True)
        try:
            times = tuple(self.snapshot_times_s)
        except TypeError:
            raise ParameterError("snapshot_times_s", self.snapshot_times_s,
                                 "a sequence of times in [0, duration_s]") from None
        if len(times) == 0:
            raise ParameterError("snapshot_times_s", self.snapshot_times_s,
                                 "a non-empty increasing sequence of times in [0, duration_s]")
        for t in times:
            require_range("snapshot_times_s", t, 0.0, self.duration_s)
        times = tuple(float(t) for t in times)
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ParameterError("snapshot_times_s", self.snapshot_times_s,
                                 "strictly increasing times")
        object.__setattr__(self, "snapshot_times_s", times)
        require_range("deficit_amplitude", self.deficit_amplitude, 0.0, self.c_max,
                      lo_open=True, hi_open=True)
        require_range("velocity_amplitude_m_s", self.velocity_amplitude_m_s, 0.0, 100.0,
                      lo_open=True)
        require_choice("pressure_amplitude_rule", self.pressure_amplitude_rule,
                       PRESSURE_AMPLITUDE_RULES)
        require_range("pressure_amplitude_pa", self.pressure_amplitude_pa, 0.0, 0.5 * self.p0_pa)
        require_range("profile_width_m", self.profile_width_m, 2.0 * self.mesh_m,
                      self.domain_above_front_m)
        require_range("velocity_width_m", self.velocity_width_m, 2.0 * self.mesh_m,
                      self.domain_above_front_m)
        require_range("profile_centre_m", self.profile_centre_m, 0.0,
                      0.5 * self.domain_above_front_m)
        require_range("pressure_below_width_m", self.pressure_below_width_m, self.mesh_m,
                      below)
        require_range("tail_cutoff", self.tail_cutoff, 0.0, 0.1, lo_open=True)
        require_choice("diffusivity_mode", self.diffusivity_mode, DIFFUSIVITY_MODES)
        require_choice("diffusion_in_flowing_region", self.diffusion_in_flowing_region,
                       (True, False))
        require_range("transient_s", self.transient_s, 0.0, self.duration_s, hi_open=True)
        require_choice("amplification_definition", self.amplification_definition,
                       AMPLIFICATION_DEFINITIONS)
        require_range("slope_window_m", self.slope_window_m, 0.0, 1.0, lo_open=True)
        require_range("safety_factor", self.safety_factor, 0.0, 1.0, lo_open=True)
        require_choice("advection_scheme", self.advection_scheme, ADVECTION_SCHEMES)
        require_range("gamma", self.gamma, 1.0, 2.0)
        require_range("p0_pa", self.p0_pa, 0.0, 1e8, lo_open=True)
        require_positive("air_viscosity_pa_s", self.air_viscosity_pa_s)
        require_range("gravity_m_s2", self.gravity_m_s2, 0.0, 100.0)
        require_positive("grain_density_kg_m3", self.grain_density_kg_m3)
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) \
                or not 1 <= self.max_steps <= 100_000_000:
            raise ParameterError("max_steps", self.max_steps, "an integer in [1, 100000000]")
        # The 1/cosh tail must fall below the cutoff inside the domain, otherwise the top
        # boundary truncates a live tail (the spurious-second-bubble trap of bubble.py).
        width = max(self.profile_width_m, self.velocity_width_m)
        tail_extent = self.profile_centre_m + width * math.acosh(1.0 / self.tail_cutoff)
        if tail_extent > self.domain_above_front_m:
            raise ParameterError(
                "domain_above_front_m", self.domain_above_front_m,
                f">= {tail_extent:.4g} m, where the 1/cosh tail (width {width!r} m) falls "
                f"below tail_cutoff = {self.tail_cutoff!r}")

    # -- derived quantities ------------------------------------------------------------
    @property
    def n_cells(self) -> int:
        """Number of cells of the domain."""
        return int(round(self.domain_length_m / self.mesh_m))

    @property
    def n_cells_above(self) -> int:
        """Number of cells above the front (the front sits on node ``n_cells_above``)."""
        return int(round(self.domain_above_front_m / self.mesh_m))

    @property
    def diffusivity_m2_s(self) -> float:
        """Constant pressure diffusivity D = γ p₀ K / ((1 − c_max) η_a), m²/s (SPEC §4.4)."""
        return float(relations.pressure_diffusivity(self.permeability_m2, self.c_max,
                                                    self.p0_pa, self.gamma,
                                                    self.air_viscosity_pa_s))

    @property
    def initial_pressure_amplitude_pa(self) -> float:
        """Peak initial depression |δp|, Pa, under ``pressure_amplitude_rule``."""
        c = self.c_max - self.deficit_amplitude
        if self.pressure_amplitude_rule == "consistent":
            slope = relations.isentropic_slope_consistent(c, self.p0_pa, self.gamma)
        elif self.pressure_amplitude_rule == "paper":
            slope = relations.isentropic_slope_paper(c, self.p0_pa, self.gamma)
        else:
            return float(self.pressure_amplitude_pa)
        return float(slope) * self.deficit_amplitude

    def replace(self, **changes) -> "BubbleParams":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Every field, plus the derived D and initial |δp|, as JSON-ready values."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["snapshot_times_s"] = list(self.snapshot_times_s)
        out["diffusivity_m2_s"] = self.diffusivity_m2_s
        out["initial_pressure_amplitude_pa"] = self.initial_pressure_amplitude_pa
        return out

    @classmethod
    def field_names(cls) -> tuple:
        """Names of all fields, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))


# Named sets of the open choices (BubbleParams fields; the rest stay at their defaults).
# "physical": the defaults above, each chosen a priori from the physics (module docstring).
# "paper": the best fit of the open choices to the paper's reported numbers
# (``granpipe continuum calibrate``; continuum/calibrate.py documents the procedure and
# README the fit). Presets change only choices the paper leaves open.
PRESETS = {
    "physical": {},
    "paper": {
        "profile_width_m": 0.08,           # W: FWHM 0.21 m
        "velocity_width_m": 0.08,          # the same shape for v (the paper gives one)
        "profile_centre_m": 0.04,          # W/2 above the front: c⁺, v⁺ below the peaks
        "pressure_below_width_m": 0.04,    # W/2 ("faster decay below")
        "pressure_amplitude_rule": "consistent",
        "diffusivity_mode": "constant",
        "transient_s": 13.5e-3,            # "short transient": half the run (sensitivity
        "amplification_definition": "fit",  # in README: the J zero moves 78 → 42 for 3 → 13.5 ms)
    },
}
# BubbleParams() is the "physical" set: each choice argued a priori, the paper's 1.4 m
# domain (W = 0.08 m needs 2.0 m: +43 % cells per run) and every regression value of the tests.
# The "paper" set is a fit to a reading of the paper's text that no set meets in full;
# `granpipe continuum reproduce` and `calibrate` use it, `run` / `sweep` take --preset.
DEFAULT_PRESET = "physical"
