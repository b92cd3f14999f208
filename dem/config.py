"""Section configuration: TOML ↔ frozen dataclasses, validated before LIGGGHTS starts.

One commented home for every DEM default (SPEC §1, §6). Every value is checked in
``__post_init__``; unknown keys and unknown tables are refused by name (ParameterError from
continuum/validate.py), so a typo never silently falls back to a default.

Time step (Rayleigh criterion)
------------------------------
t_R = π r_min √(ρ/G) / (0.1631 ν + 0.8766), G = E / (2 (1 + ν)), for the smallest bead
radius r_min. The engine uses dt = rayleigh_fraction · t_R (default 0.2). LIGGGHTS-NOTES
measured that a dense bed is stable up to ≈ 1 t_R and blows up at 2 t_R; an explicit
``time.timestep_s`` above rayleigh_fraction · t_R is refused with the limit in the message.

Softened stiffness
------------------
Real glass has E ≈ 63 GPa; its Rayleigh time for 150 µm beads is ≈ 0.04 µs, far too small
for a 20 mm section over 0.1 s. The default E = 1e7 Pa keeps the overlap under ≈ 0.1 % of d at
the stresses of a short section (σ ≲ 100 Pa → δ/d ≈ (σ/E)^{2/3} ≈ 1e-3) while giving
dt ≈ 1.3 µs. Stiffness sensitivity: static quantities (packing fraction, Janssen K_J,
discharge rate, which is set by the free-fall arch) depend only weakly on E once δ/d ≪ 1;
**elastic wave speeds scale as √E** (SPEC §7: grain-skeleton front ≈ 5.4 m/s at 1e7, 9.8 m/s
at 5e7) — any front speed from these runs is a property of the softened skeleton.

Cohesion (humidity)
-------------------
``cohesion sjkr``: F = k A with A the overlap contact area and k the cohesion energy density,
J/m³. Chosen over capillary models because it works for pairs *and* walls (the
easo capillary wall model segfaults, washino is pair-only, LIGGGHTS-NOTES) and has one
strength parameter — the knob SPEC §6 asks for (≈ 1e5 J/m³ roughens discharge, 3e5 arrests it
at δ = 1.5 mm, both measured at E = 1e7 Pa). A strength of 0 omits the model from the deck
(same physics, faster: Hertz + sjkr-free combinations are in LIGGGHTS' precompiled whitelist).

sjkr against softened stiffness. LIGGGHTS' sjkr uses the geometric overlap area, A = π a² with
a² ≈ 2 R* δ (pairs: R* = r_i r_j/(r_i + r_j); walls: R* = r), so F_coh = 2π k R* δ is linear in
the overlap δ, while the Hertz repulsion F_n = (4/3) E* √R* δ^{3/2} is not. Attraction wins
at small δ and the pair settles where they balance,

    δ_eq / R* = χ²,   χ = 3π k / (2 E*),   1/E* = (1 − ν_1²)/E_1 + (1 − ν_2²)/E_2.

For χ ≳ 1 there is no equilibrium inside the model's small-overlap range: beads sink into
each other and through the tube wall and cone, and LIGGGHTS stops with "Lost atoms". That is
what the demo config (E = 1e6 Pa, k = 1.5e5 J/m³: χ = 1.33) hit. A config is refused unless
δ_eq/R* ≤ :data:`MAX_COHESIVE_OVERLAP` (χ ≤ 0.32, i.e. k ≤ 0.067 E*) for bead–bead and
bead–wall contacts. The pull-off force at equilibrium ∝ k χ² ∝ k³/E*², so the same Bond
number at a softer E needs k ∝ E*^{2/3} (1.5e5 J/m³ at E = 1e7 ≈ 3.2e4 J/m³ at E = 1e6).

Cohesion during packing: by default (``protocol.cohesion_during_settle = false``) the bed is
poured and settled with the sjkr model present but k = 0, and k is switched on right after
settling, before the plugged stage. Physically the beads are poured and pack as the dry
beads do, and liquid bridges at 55 % humidity form at the contacts of the packed bed (the
experiment fills the tube and then waits); numerically, a cohesive pour sticks beads where
they first land (φ ≈ 0.46 measured on a 1 mm section at k = 1.5e5, E = 1e7) and settles far
more slowly. The packing cache key then omits the cohesion strengths (every strength shares
the dry packing of the same material/geometry) but keeps whether the sjkr model is in the
pair style and the protocol flag.

Preparation (packing fraction)
------------------------------
``protocol.preparation = "poured"`` (default) fills and settles at the material's friction:
a μ = 0.4 pour jams loose, between random loose and random close packing, below the
experiment's c = 0.61 ± 0.02. ``"dense"`` fills and settles the same pour at the sliding
friction ``protocol.preparation_friction`` for every contact (bead–bead and bead–wall), with
no rolling friction and the restitution ``protocol.preparation_restitution``: the beads slide
past each other into a denser random packing (a frictionless pour approaches random close
packing; the packing fraction falls as this friction rises, which is the knob), and the
lower restitution damps the beads that a nearly frictionless bed sends bouncing up, which
would otherwise hold the ceiling criterion for tens of ms (lowering it also lowers the
packing fraction a little; the default pair is chosen for c ≈ 0.61). Then the material's
friction (sliding and rolling) and restitution are restored and the bed settles again under
the same criterion, from its first check: the bed the later stages see is at rest with the
material's contact law. The measured packing fractions are in the README. A poured config's
packing key omits the three keys (the poured deck reads none of them), so it is unchanged by
their existence; a dense one includes them.

Staged settling (speed)
-----------------------
Most of a settle is the pour falling through the loose fill region (about its own height)
and the bed's last relaxation; neither needs the run's small time step. With
``protocol.settle_rayleigh_fraction`` the fill and the settle loop run at that fraction of the
Rayleigh time (at most :data:`MAX_SETTLE_RAYLEIGH_FRACTION`: the dense-bed stability limit is
≈ 1 t_R, LIGGGHTS-NOTES), then the run's dt comes back and the bed meets the same criterion
again at it, from the first check (so the bed handed on is at rest at the run's dt, and a
dense preparation restores its friction at the same moment). ``protocol.fill_velocity_m_s``
is the downward speed the beads are inserted with. Both enter the packing key; at their
defaults (unstaged, 0.1 m/s) the deck and the key are those from before they existed. The
benchmark against today's protocol (``benchmarks/dem.py --settle-compare``) and the figures
are in the README.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from typing import Any, Mapping

from continuum.validate import (ParameterError, load_toml, require_choice, require_positive,
                                require_range)

__all__ = ["Material", "Geometry", "TimeStepping", "Protocol", "Output", "SectionConfig",
           "load_config", "config_from_mapping", "rayleigh_time_s", "to_toml",
           "without_legacy_defaults"]

ROLLING_MODELS = ("epsd2", "epsd", "cdt", "none")
PREPARATIONS = ("poured", "dense")
MAX_SETTLE_RAYLEIGH_FRACTION = 0.5   # largest settling dt, Rayleigh times (module docstring)
# protocol keys added after packings were cached and runs hashed: at these values (those that
# reproduce the earlier behaviour) they enter no packing key and no run identity, so the keys,
# caches and finished batch runs of configs that do not use them stay what they were
LEGACY_PROTOCOL = {"fill_velocity_m_s": 0.1, "releases": 1}
MAX_RELEASES = 1000
MAX_COHESIVE_OVERLAP = 0.1     # largest allowed sjkr equilibrium overlap δ_eq / R* (docstring)


def without_legacy_defaults(protocol: Mapping) -> dict:
    """A copy of a ``[protocol]`` mapping without the :data:`LEGACY_PROTOCOL` keys that hold
    their legacy value: what identifies a config (packing key, a batch run's hash)."""
    return {k: v for k, v in protocol.items()
            if not (k in LEGACY_PROTOCOL and v == LEGACY_PROTOCOL[k])}


def effective_modulus_pa(e1_pa: float, nu1: float, e2_pa: float, nu2: float) -> float:
    """Hertz effective modulus E*, Pa: 1/E* = (1 − ν_1²)/E_1 + (1 − ν_2²)/E_2."""
    return 1.0 / ((1.0 - nu1 ** 2) / e1_pa + (1.0 - nu2 ** 2) / e2_pa)


def sjkr_equilibrium_overlap(cohesion_j_m3: float, effective_modulus: float) -> float:
    """sjkr–Hertz balance overlap δ_eq / R* = (3π k / (2 E*))² (module docstring)."""
    return (3.0 * math.pi * cohesion_j_m3 / (2.0 * effective_modulus)) ** 2


def max_cohesion_j_m3(effective_modulus: float) -> float:
    """Largest sjkr energy density with δ_eq / R* ≤ MAX_COHESIVE_OVERLAP, J/m³."""
    return 2.0 * effective_modulus * math.sqrt(MAX_COHESIVE_OVERLAP) / (3.0 * math.pi)


def rayleigh_time_s(radius_m: float, density_kg_m3: float, youngs_modulus_pa: float,
                    poisson_ratio: float) -> float:
    """Rayleigh time of a sphere, s: π r √(ρ/G) / (0.1631 ν + 0.8766), G = E/(2(1+ν))."""
    shear_modulus = youngs_modulus_pa / (2.0 * (1.0 + poisson_ratio))
    return math.pi * radius_m * math.sqrt(density_kg_m3 / shear_modulus) / (0.1631 * poisson_ratio + 0.8766)


def _check_keys(table: str, mapping: Mapping, cls) -> None:
    known = {f.name for f in dataclasses.fields(cls)}
    for key in mapping:
        if key not in known:
            raise ParameterError(f"{table}.{key}", mapping[key],
                                 f"a known key of [{table}]: {', '.join(sorted(known))}",
                                 "is not a known key")


def _from_table(table: str, mapping: Mapping | None, cls):
    mapping = dict(mapping or {})
    _check_keys(table, mapping, cls)
    for f in dataclasses.fields(cls):
        if f.name in mapping and isinstance(mapping[f.name], list):
            mapping[f.name] = tuple(mapping[f.name])
    return cls(**mapping)


@dataclasses.dataclass(frozen=True)
class Material:
    """Beads and wall material (SPEC §1, §6). Type 1 = beads, type 2 = walls (tube, cone, plug).

    Polydispersity: ``particletemplate/sphere`` accepts only constant radii, so the
    175 ± 25 µm distribution is several constant-diameter templates with number-based weights
    (``particledistribution/discrete/numberbased``); default: 5 diameters uniform over
    150–200 µm, equal weights.
    """

    diameters_m: tuple = (150e-6, 162.5e-6, 175e-6, 187.5e-6, 200e-6)
    number_weights: tuple = (0.2, 0.2, 0.2, 0.2, 0.2)
    density_kg_m3: float = 2500.0               # glass, SPEC §1
    youngs_modulus_pa: float = 1.0e7            # softened (module docstring)
    wall_youngs_modulus_pa: float = 1.0e7
    poisson_ratio: float = 0.25                 # glass ≈ 0.22–0.25
    wall_poisson_ratio: float = 0.25
    restitution_bead: float = 0.9               # glass on glass
    restitution_wall: float = 0.9
    friction_bead: float = 0.4                  # sliding μ bead–bead
    friction_wall: float = 0.4                  # sliding μ bead–wall (glass tube)
    rolling_friction_bead: float = 0.05         # epsd2 μ_r, bead–bead
    rolling_friction_wall: float = 0.05
    rolling_model: str = "epsd2"
    cohesion_bead_j_m3: float = 0.0             # sjkr energy density bead–bead (humidity knob)
    cohesion_wall_j_m3: float = 0.0             # sjkr bead–wall

    def __post_init__(self):
        if len(self.diameters_m) == 0:
            raise ParameterError("material.diameters_m", self.diameters_m, "at least one diameter")
        if len(self.number_weights) != len(self.diameters_m):
            raise ParameterError("material.number_weights", self.number_weights,
                                 f"{len(self.diameters_m)} weights, one per diameter")
        for d in self.diameters_m:
            require_range("material.diameters_m", d, 10e-6, 5e-3, lo_open=False)
        for w in self.number_weights:
            require_range("material.number_weights", w, 0.0, None, lo_open=True)
        require_range("material.density_kg_m3", self.density_kg_m3, 100.0, 20000.0)
        require_range("material.youngs_modulus_pa", self.youngs_modulus_pa, 1e4, 1e12)
        require_range("material.wall_youngs_modulus_pa", self.wall_youngs_modulus_pa, 1e4, 1e12)
        require_range("material.poisson_ratio", self.poisson_ratio, 0.0, 0.5, hi_open=True)
        require_range("material.wall_poisson_ratio", self.wall_poisson_ratio, 0.0, 0.5, hi_open=True)
        for name in ("restitution_bead", "restitution_wall"):
            require_range(f"material.{name}", getattr(self, name), 0.05, 1.0)
        for name in ("friction_bead", "friction_wall", "rolling_friction_bead",
                     "rolling_friction_wall", "cohesion_bead_j_m3", "cohesion_wall_j_m3"):
            require_range(f"material.{name}", getattr(self, name), 0.0, None)
        require_choice("material.rolling_model", self.rolling_model, ROLLING_MODELS)
        for name, modulus in (("cohesion_bead_j_m3", self.bead_modulus_pa),
                              ("cohesion_wall_j_m3", self.wall_modulus_pa)):
            k = getattr(self, name)
            if sjkr_equilibrium_overlap(k, modulus) > MAX_COHESIVE_OVERLAP:
                raise ParameterError(
                    f"material.{name}", k,
                    f"<= {max_cohesion_j_m3(modulus):.3g} J/m³ at E* = {modulus:.3g} Pa (sjkr "
                    f"equilibrium overlap (3πk/2E*)² = {sjkr_equilibrium_overlap(k, modulus):.3g} R* "
                    f"> {MAX_COHESIVE_OVERLAP} R*: beads would sink through each other and the "
                    "walls; raise youngs_modulus_pa or lower the cohesion, see dem/config.py)")

    @property
    def min_radius_m(self) -> float:
        return 0.5 * min(self.diameters_m)

    @property
    def max_radius_m(self) -> float:
        return 0.5 * max(self.diameters_m)

    @property
    def mean_diameter_m(self) -> float:
        """Number-weighted mean diameter, m."""
        w = sum(self.number_weights)
        return sum(d * x for d, x in zip(self.diameters_m, self.number_weights)) / w

    @property
    def mean_volume_m3(self) -> float:
        """Number-weighted mean bead volume, m³."""
        w = sum(self.number_weights)
        return sum(math.pi / 6 * d ** 3 * x for d, x in zip(self.diameters_m, self.number_weights)) / w

    @property
    def cohesive(self) -> bool:
        return self.cohesion_bead_j_m3 > 0 or self.cohesion_wall_j_m3 > 0

    @property
    def bead_modulus_pa(self) -> float:
        """E* of a bead–bead contact, Pa."""
        return effective_modulus_pa(self.youngs_modulus_pa, self.poisson_ratio,
                                    self.youngs_modulus_pa, self.poisson_ratio)

    @property
    def wall_modulus_pa(self) -> float:
        """E* of a bead–wall contact, Pa."""
        return effective_modulus_pa(self.youngs_modulus_pa, self.poisson_ratio,
                                    self.wall_youngs_modulus_pa, self.wall_poisson_ratio)


@dataclasses.dataclass(frozen=True)
class Geometry:
    """Tube section with a conical outlet (axis convention: dem/geometry.py)."""

    tube_radius_m: float = 1.5e-3               # SPEC §1
    section_length_m: float = 20e-3             # settled column above the cone top
    aperture_m: float = 1.5e-3                  # δ, SPEC §1 compact regime 1–2 mm
    cone_half_angle_deg: float = 30.0           # θ; 90 = flat orifice plate
    allow_small_aperture: bool = False          # permit δ < 3 mean diameters (jamming studies)
    drop_gap_m: float = 2e-3                    # free fall below the aperture before recycling
    headroom_m: float = 3e-3                    # empty tube above the settled column
    mesh_segments: int = 48                     # triangles around the cone

    def __post_init__(self):
        require_range("geometry.tube_radius_m", self.tube_radius_m, 0.0, 0.1, lo_open=True)
        require_range("geometry.section_length_m", self.section_length_m, 0.0, 1.0, lo_open=True)
        require_range("geometry.aperture_m", self.aperture_m, 0.0, 2 * self.tube_radius_m,
                      lo_open=True, hi_open=True)
        require_range("geometry.cone_half_angle_deg", self.cone_half_angle_deg, 5.0, 90.0)
        if not isinstance(self.allow_small_aperture, bool):
            raise ParameterError("geometry.allow_small_aperture", self.allow_small_aperture, "true or false")
        require_range("geometry.drop_gap_m", self.drop_gap_m, 0.0, 0.1, lo_open=True)
        require_range("geometry.headroom_m", self.headroom_m, 0.0, 1.0, lo_open=True)
        if not isinstance(self.mesh_segments, int) or not 12 <= self.mesh_segments <= 512:
            raise ParameterError("geometry.mesh_segments", self.mesh_segments, "an integer in [12, 512]")


@dataclasses.dataclass(frozen=True)
class TimeStepping:
    """Time step: ``rayleigh_fraction`` × Rayleigh time of the smallest bead, or explicit."""

    rayleigh_fraction: float = 0.2
    timestep_s: float | None = None             # explicit dt; must not exceed the limit

    def __post_init__(self):
        require_range("time.rayleigh_fraction", self.rayleigh_fraction, 0.0, 0.5, lo_open=True)
        if self.timestep_s is not None:
            require_positive("time.timestep_s", self.timestep_s)


@dataclasses.dataclass(frozen=True)
class Protocol:
    """fill → settle (kinetic-energy criterion) → static (plugged) → open → flow."""

    seed: int = 12345
    fill_fraction: float = 0.3                  # volume fraction of the loose insertion region
    packing_estimate: float = 0.6               # to size N for the settled column length
    settle_check_s: float = 2e-3                # KE checked every this much simulated time
    settle_velocity_m_s: float = 2e-3           # settled when rms bead speed below this
    settle_min_s: float = 0.02                  # never settled before this
    settle_max_s: float = 0.5                   # give up (EngineError) after this
    static_s: float = 2e-3                      # plugged, settled stage: base load, hooks' static checks
    wall_shear_m_s: float = 0.0                 # static stage: tube wall slides up at this speed
                                                # (mobilises wall friction: Janssen, SPEC §4.9)
    flow_s: float = 0.1                         # simulated time after opening the outlet
    blocked_s: float = 0.0                      # then the outlet is plugged again for this long
                                                # (the blockage front experiment; 0: never)
    releases: int = 1                           # open → flow → close → blocked this many times:
                                                # the arch is released again after each blocked
                                                # stage but the last (> 1 needs blocked_s > 0)
    processors_z: int = 0                       # MPI ranks along z (0: all ranks along z)
    cohesion_during_settle: bool = False        # false: pour/settle at k = 0, switch sjkr on after
    preparation: str = "poured"                 # "poured": fill and settle at the material's
                                                # contact law; "dense": fill and settle at
                                                # preparation_friction/_restitution (rolling
                                                # friction 0), restore the material's, settle
                                                # again (module docstring)
    preparation_friction: float = 0.07          # dense: sliding μ of every contact while it packs
    preparation_restitution: float = 0.5        # dense: restitution of every contact while it packs
    fill_velocity_m_s: float = 0.1              # downward speed of the beads as they are inserted
    settle_rayleigh_fraction: float | None = None   # dt while filling and settling, in Rayleigh
                                                # times (None: the run's); then the criterion
                                                # is met again at the run's dt (docstring)

    def __post_init__(self):
        if not isinstance(self.seed, int) or not 1 <= self.seed < 2**31 - 1:
            raise ParameterError("protocol.seed", self.seed, "an integer in [1, 2147483646]")
        require_range("protocol.fill_fraction", self.fill_fraction, 0.05, 0.45)
        require_range("protocol.packing_estimate", self.packing_estimate, 0.3, 0.74)
        require_positive("protocol.settle_check_s", self.settle_check_s)
        require_positive("protocol.settle_velocity_m_s", self.settle_velocity_m_s)
        require_range("protocol.settle_min_s", self.settle_min_s, 0.0, None)
        require_range("protocol.settle_max_s", self.settle_max_s, self.settle_min_s, None, lo_open=True)
        require_range("protocol.static_s", self.static_s, 0.0, None)
        require_range("protocol.flow_s", self.flow_s, 0.0, None)
        require_range("protocol.blocked_s", self.blocked_s, 0.0, None)
        if (not isinstance(self.releases, int) or isinstance(self.releases, bool)
                or not 1 <= self.releases <= MAX_RELEASES):
            raise ParameterError("protocol.releases", self.releases,
                                 f"an integer in [1, {MAX_RELEASES}]")
        if self.releases > 1 and self.blocked_s <= 0.0:
            raise ParameterError("protocol.releases", self.releases,
                                 "1 unless protocol.blocked_s > 0 (every release after the "
                                 "first reopens an outlet that a blocked stage closed)")
        require_range("protocol.wall_shear_m_s", self.wall_shear_m_s, 0.0, 0.1)
        if not isinstance(self.cohesion_during_settle, bool):
            raise ParameterError("protocol.cohesion_during_settle", self.cohesion_during_settle,
                                 "true or false")
        if not isinstance(self.processors_z, int) or self.processors_z < 0:
            raise ParameterError("protocol.processors_z", self.processors_z, "an integer >= 0")
        require_choice("protocol.preparation", self.preparation, PREPARATIONS)
        require_range("protocol.preparation_friction", self.preparation_friction, 0.0, 1.0)
        require_range("protocol.preparation_restitution", self.preparation_restitution, 0.05, 1.0)
        require_range("protocol.fill_velocity_m_s", self.fill_velocity_m_s, 0.0, 2.0)
        if self.settle_rayleigh_fraction is not None:
            require_range("protocol.settle_rayleigh_fraction", self.settle_rayleigh_fraction,
                          0.0, MAX_SETTLE_RAYLEIGH_FRACTION, lo_open=True)

    @property
    def after_settle_s(self) -> float:
        """Simulated time of the run after settling, s: static + releases × (flow + blocked)."""
        return self.static_s + self.releases * (self.flow_s + self.blocked_s)


@dataclasses.dataclass(frozen=True)
class Output:
    """What a run writes besides deck, log, config and summary."""

    snapshot_interval_s: float = 0.01           # VTU snapshots (0: none)
    flow_sample_interval_s: float = 1e-3        # outlet mass-flow samples
    thermo_interval_s: float = 1e-3

    def __post_init__(self):
        require_range("output.snapshot_interval_s", self.snapshot_interval_s, 0.0, None)
        require_positive("output.flow_sample_interval_s", self.flow_sample_interval_s)
        require_positive("output.thermo_interval_s", self.thermo_interval_s)


@dataclasses.dataclass(frozen=True)
class SectionConfig:
    """Everything a DEM section run needs. ``extensions``: parsed tables of other packages."""

    material: Material = Material()
    geometry: Geometry = Geometry()
    time: TimeStepping = TimeStepping()
    protocol: Protocol = Protocol()
    output: Output = Output()
    extensions: tuple = ()                      # ((table name, parsed object), ...)

    def __post_init__(self):
        g, m = self.geometry, self.material
        d_mean = m.mean_diameter_m
        if not g.allow_small_aperture and g.aperture_m < 3.0 * d_mean:
            raise ParameterError("geometry.aperture_m", g.aperture_m,
                                 f">= 3 mean bead diameters ({3 * d_mean:.3g} m) unless "
                                 "geometry.allow_small_aperture = true")
        if 2 * m.max_radius_m >= g.tube_radius_m:
            raise ParameterError("material.diameters_m", m.diameters_m,
                                 f"diameters below the tube radius {g.tube_radius_m} m")
        limit = self.timestep_limit_s
        if self.time.timestep_s is not None and self.time.timestep_s > limit:
            raise ParameterError("time.timestep_s", self.time.timestep_s,
                                 f"<= {limit:.4g} s (= {self.time.rayleigh_fraction} × Rayleigh time "
                                 f"{self.rayleigh_time_s:.4g} s of the smallest bead)")

    # --------------------------------------------------------------- derived numbers
    @property
    def rayleigh_time_s(self) -> float:
        m = self.material
        return min(rayleigh_time_s(m.min_radius_m, m.density_kg_m3, m.youngs_modulus_pa, m.poisson_ratio),
                   rayleigh_time_s(m.min_radius_m, m.density_kg_m3, m.wall_youngs_modulus_pa,
                                   m.wall_poisson_ratio))

    @property
    def timestep_limit_s(self) -> float:
        return self.time.rayleigh_fraction * self.rayleigh_time_s

    @property
    def timestep_s(self) -> float:
        return self.time.timestep_s if self.time.timestep_s is not None else self.timestep_limit_s

    @property
    def settle_timestep_s(self) -> float:
        """dt while filling and settling, s: ``protocol.settle_rayleigh_fraction`` × Rayleigh
        time, or the run's dt."""
        fraction = self.protocol.settle_rayleigh_fraction
        return self.timestep_s if fraction is None else fraction * self.rayleigh_time_s

    def extension(self, name: str):
        for key, value in self.extensions:
            if key == name:
                return value
        return None

    # --------------------------------------------------------------- serialisation
    def to_mapping(self) -> dict:
        out = {}
        for f in ("material", "geometry", "time", "protocol", "output"):
            table = dataclasses.asdict(getattr(self, f))
            out[f] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in table.items() if v is not None}
        for name, obj in self.extensions:
            out[name] = _extension_mapping(obj)
        return out

    def packing_key(self, extra: Mapping | None = None) -> str:
        """Hash of everything that shapes the settled packing (not the flow stage)."""
        m = self.to_mapping()
        material = dict(m["material"])
        if not self.protocol.cohesion_during_settle:
            # settled at k = 0 (module docstring): only the presence of the sjkr model matters
            del material["cohesion_bead_j_m3"], material["cohesion_wall_j_m3"]
            material["sjkr_model"] = self.material.cohesive
        protocol = {k: v for k, v in m["protocol"].items()
                    if k not in ("static_s", "flow_s", "blocked_s", "releases", "wall_shear_m_s")}
        protocol = without_legacy_defaults(protocol)
        if self.protocol.preparation == "poured":
            # the poured deck never reads them: poured keys stay those of the configs (and the
            # cached packings) from before the dense preparation existed
            for key in ("preparation", "preparation_friction", "preparation_restitution"):
                del protocol[key]
        relevant = {
            "material": material, "geometry": m["geometry"],
            "timestep_s": self.timestep_s,
            "protocol": protocol,
            "extra": dict(extra or {}),
        }
        blob = json.dumps(relevant, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:20]


def _extension_mapping(obj) -> dict:
    if hasattr(obj, "to_mapping"):
        return dict(obj.to_mapping())
    if dataclasses.is_dataclass(obj):
        return dataclasses.asdict(obj)
    return dict(obj)


def config_from_mapping(data: Mapping[str, Any], load_extensions: bool = True,
                        extension_parsers: Mapping[str, Any] | None = None) -> SectionConfig:
    """Validate a config mapping (tables of TOML values) into a :class:`SectionConfig`.

    Parameters
    ----------
    data : mapping
        Table name → table. dem's own tables are ``material``, ``geometry``, ``time``,
        ``protocol`` and ``output``.
    load_extensions : bool
        Parse the extension tables with their parsers (else keep them as plain dicts, for
        callers that only need dem's part, e.g. writing the deck).
    extension_parsers : mapping, optional
        Tables that a higher layer owns: table name → parser with ``from_mapping(dict)``. dem
        names no such table itself; the application passes its registry in.

    Raises
    ------
    ParameterError
        A table that is neither dem's nor in ``extension_parsers``, named.
    """
    tables = {"material": Material, "geometry": Geometry, "time": TimeStepping,
              "protocol": Protocol, "output": Output}
    parsers = dict(extension_parsers or {})
    kwargs = {}
    extensions = []
    for key, value in data.items():
        if key in tables:
            if not isinstance(value, Mapping):
                raise ParameterError(key, value, "a table", "is not a table")
            kwargs[key] = _from_table(key, value, tables[key])
        elif key in parsers:
            if not isinstance(value, Mapping):
                raise ParameterError(key, value, "a table", "is not a table")
            if load_extensions:
                try:
                    extensions.append((key, parsers[key].from_mapping(dict(value))))
                except ParameterError as err:
                    raise _extension_error(key, err) from None
            else:
                extensions.append((key, dict(value)))
        else:
            raise ParameterError(key, "<table>", "one of the tables: " +
                                 ", ".join(list(tables) + list(parsers)), "is not a known table")
    return SectionConfig(**kwargs, extensions=tuple(extensions))


def _extension_error(table: str, err: ParameterError) -> ParameterError:
    """An extension parser's error under the key the user wrote (``TABLE.key``), an unknown
    key called unknown and a missing value missing, not "out of range"."""
    name = err.name if err.name.startswith(f"{table}.") or err.name == table else f"{table}.{err.name}"
    problem = err.problem
    if problem == "is out of range" and str(err.allowed).startswith("a known key"):
        problem = "is not a known key"
    elif problem == "is out of range" and err.value is None:
        problem = "is missing"
    return ParameterError(name, err.value, err.allowed, problem)



def load_config(path, load_extensions: bool = True,
                extension_parsers: Mapping[str, Any] | None = None) -> SectionConfig:
    """Read a TOML config file (see examples/) into a validated :class:`SectionConfig`
    (``extension_parsers`` as in :func:`config_from_mapping`)."""
    data = load_toml(path, "CONFIG", "TOML file")
    return config_from_mapping(data, load_extensions=load_extensions,
                               extension_parsers=extension_parsers)


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def to_toml(mapping: Mapping[str, Mapping[str, Any]]) -> str:
    """Write a two-level mapping (tables of scalars/lists) as TOML text."""
    lines = []
    for table, values in mapping.items():
        lines.append(f"[{table}]")
        for key, value in values.items():
            if value is None:
                continue
            lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)
