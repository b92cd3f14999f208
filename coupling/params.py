"""Parameters of the coupled air model (SPEC §4 eqs. 2–5, §6, §7), one commented home for defaults.

:class:`AirParams` is what the ``[air]`` table of a dem run config becomes
(``AirParams.from_mapping(table)``, looked up by dem/config.py as ``coupling.params:AirParams``).
Every field is validated in ``__post_init__``; unknown keys and bad values raise
:class:`continuum.validate.ParameterError` naming the key, the value and the allowed range,
before any run starts.

Conventions: SI units; depths ``*_depth_m`` are measured DOWNWARD from the top of the section
(SPEC §3), so ``probe_depths_m = [0.005]`` is a pressure probe 5 mm below the top.

Permeability (SPEC §4.5, §7): ``permeability = "carman_kozeny"`` uses
K = (1 − c)³ d² / (180 c²) at the local c; ``"fixed"`` uses ``permeability_m2`` everywhere.
Either is then multiplied by ``permeability_scale`` — SPEC §7's "K scaled down 100×" is
``permeability_scale = 0.01``; every result of such a run must be labelled with its regime
number L·v_sound/D (coupling reports it).

Where the column ends (``column_bottom``): ``"cone_top"`` ends the air at the top of the outlet
cone, so beads in the cone feel no air; ``"aperture"`` carries it through the cone down to the
aperture plane, in bins whose cross-section follows the cone (coupling/hook.py), so an outlet
pressure acts on the grains where the flow is controlled — the paper's "periodic injections
and suctions of air close to the constriction".

Forced intermittency (``outlet_forcing``, SPEC §2's last observation): the pressure of the open
bottom end becomes p_bottom + δp(t), with t counted from the outlet's opening (δp = 0 before):

- ``"square"``: δp = offset + A during the first ``outlet_duty`` of each period (injection:
  the grains are held), offset − A for the rest (suction: they are released);
- ``"sine"``: δp = offset + A sin(2π (t/T + phase));
- ``"table"``: δp linear between the points (``outlet_table_time_s``,
  ``outlet_table_pressure_pa``), held at the last value after the last point, or repeated
  every ``outlet_period_s`` when that is set.

``outlet_phase`` (a fraction of the period) shifts square and sine waves. Forcing needs an open
bottom that reaches the aperture (``column_bottom = "aperture"``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from continuum.forcing import (FORCING_KEYS, OUTLET_FORCINGS, forcing_arguments,
                               outlet_pressure_offset, validate_outlet_forcing)
from continuum.relations import (AIR_VISCOSITY_PA_S, GAMMA_AIR, GRAIN_DIAMETER_M, P0_PA)
from continuum.validate import (ParameterError, require_choice, require_numbers,
                                require_positive, require_range)

__all__ = ["AirParams", "BOUNDARY_KINDS", "THERMODYNAMICS", "PERMEABILITY_MODELS",
           "COLUMN_BOTTOMS", "OUTLET_FORCINGS"]

BOUNDARY_KINDS = ("open", "closed")
THERMODYNAMICS = ("isentropic", "isothermal")
PERMEABILITY_MODELS = ("carman_kozeny", "fixed")
COLUMN_BOTTOMS = ("cone_top", "aperture")
@dataclass(frozen=True)
class AirParams:
    """Air model, force coupling and virtual instruments of one coupled run.

    Attributes
    ----------
    bin_width_m : float
        Width h of the 1D air bins along the tube axis, m. Default 3 bead diameters
        (0.525 mm): wide enough that the exact volume split gives a smooth c, narrow enough to
        resolve a 20 mm section with ~40 bins.
    thermodynamics : {"isentropic", "isothermal"}
        Equation of state of the air: p ∝ ρ_a^γ (default, SPEC §4.2) or p ∝ ρ_a.
    gamma : float
        Adiabatic index γ used when isentropic (SPEC §3: 1.4).
    p0_pa : float
        Ambient pressure p₀, Pa; initial pressure everywhere and pressure of open ends.
    top_boundary, bottom_boundary : {"open", "closed"}
        Open: fixed pressure at that end of the air column; closed: zero air mass flux.
    top_pressure_pa, bottom_pressure_pa : float or None
        Pressure of an open end, Pa; ``None`` means p₀ (SPEC §6: top and outlet at p₀).
    permeability : {"carman_kozeny", "fixed"}
        Permeability model (module docstring).
    permeability_m2 : float or None
        K for ``permeability = "fixed"``, m².
    permeability_scale : float
        Multiplier on K (SPEC §7 permeability scaling); 1 = physical.
    grain_diameter_m : float
        Bead diameter d used in Carman–Kozeny, m (SPEC §3: 175 µm).
    viscosity_pa_s : float
        Air viscosity η_a, Pa·s.
    c_floor : float
        Smallest particle fraction used where a bin is (almost) empty: Carman–Kozeny and the
        per-bead force split divide by c, and above the free surface c → 0. Bins with
        c < c_floor are treated as c_floor in K and in the force split; the pressure there is
        ≈ uniform anyway (K is huge), so this affects nothing measurable in the bed.
    coupling_interval_steps : int
        N: Python re-bins and re-solves the air every N DEM steps; LIGGGHTS applies the
        velocity-dependent drag every step in between (SPEC §6: N = 1).
    newton_iterations : int
        Linearised backward-Euler (Newton, frozen face densities) iterations per air step.
    air_substeps : int
        Air steps per refresh (grain fields held fixed between them). 1 is enough for the
        coupled dynamics; more resolves pressure diffusion faster than the DEM step (used by
        ``granpipe verify`` at the physical permeability, where n p K/(φ η) (π/L)² Δt ≈ 0.2).
    probe_depths_m : tuple of float or None
        Pressure-probe depths below the top of the section, m. ``None``: at 1/4, 1/2, 3/4 of
        the air column.
    slice_depths_m : tuple of float or None
        Centres of the particle-fraction slice probes, m below the top (SPEC §1's capacitance
        probe). ``None``: mid-column.
    slice_thickness_m : float
        Thickness of the slice probe, m (SPEC §1: 2 mm).
    sample_interval_s : float
        Interval between recorded samples of the fields and probes, s (simulated time).
    column_bottom : {"cone_top", "aperture"}
        Where the air column ends (module docstring).
    outlet_forcing : {"none", "square", "sine", "table"}
        Time-dependent outlet pressure (module docstring).
    outlet_amplitude_pa, outlet_offset_pa : float
        A and the offset of the forcing, Pa (relative to the bottom end's pressure).
    outlet_period_s : float or None
        T, s; required by square and sine, optional for a table (then it repeats).
    outlet_duty : float
        Fraction of a square period spent at offset + A (injection).
    outlet_phase : float
        Shift of square and sine waves, as a fraction of the period in [0, 1).
    outlet_table_time_s, outlet_table_pressure_pa : tuple of float or None
        The table's points: times since opening (s, increasing from 0) and δp (Pa).
    slab_thickness_m : float or None
        Thickness of the Lagrangian slabs recorded in slabs.npz (the beads of the tube are
        tagged by depth when the hook starts; each slab keeps its beads), m. ``None``: the bin
        width.
    """

    bin_width_m: float = 3.0 * GRAIN_DIAMETER_M
    thermodynamics: str = "isentropic"
    gamma: float = GAMMA_AIR
    p0_pa: float = P0_PA
    top_boundary: str = "open"
    bottom_boundary: str = "open"
    top_pressure_pa: float | None = None
    bottom_pressure_pa: float | None = None
    permeability: str = "carman_kozeny"
    permeability_m2: float | None = None
    permeability_scale: float = 1.0
    grain_diameter_m: float = GRAIN_DIAMETER_M
    viscosity_pa_s: float = AIR_VISCOSITY_PA_S
    c_floor: float = 0.05
    coupling_interval_steps: int = 1
    newton_iterations: int = 2
    air_substeps: int = 1
    probe_depths_m: tuple[float, ...] | None = None
    slice_depths_m: tuple[float, ...] | None = None
    slice_thickness_m: float = 2.0e-3
    sample_interval_s: float = 1.0e-4
    column_bottom: str = "cone_top"
    outlet_forcing: str = "none"
    outlet_amplitude_pa: float = 0.0
    outlet_offset_pa: float = 0.0
    outlet_period_s: float | None = None
    outlet_duty: float = 0.5
    outlet_phase: float = 0.0
    outlet_table_time_s: tuple[float, ...] | None = None
    outlet_table_pressure_pa: tuple[float, ...] | None = None
    slab_thickness_m: float | None = None

    def __post_init__(self):
        require_range("bin_width_m", self.bin_width_m, 1e-6, 0.1)
        require_choice("thermodynamics", self.thermodynamics, THERMODYNAMICS)
        require_range("gamma", self.gamma, 1.0, 2.0, lo_open=True)
        require_range("p0_pa", self.p0_pa, 1.0, 1e8)
        require_choice("top_boundary", self.top_boundary, BOUNDARY_KINDS)
        require_choice("bottom_boundary", self.bottom_boundary, BOUNDARY_KINDS)
        for name in ("top_pressure_pa", "bottom_pressure_pa"):
            value = getattr(self, name)
            if value is not None:
                require_range(name, value, 1.0, 1e8)
        require_choice("permeability", self.permeability, PERMEABILITY_MODELS)
        if self.permeability == "fixed":
            if self.permeability_m2 is None:
                raise ParameterError("permeability_m2", None,
                                     "a positive number of m² when permeability = 'fixed'")
            require_range("permeability_m2", self.permeability_m2, 0.0, 1e-3, lo_open=True)
        elif self.permeability_m2 is not None:
            raise ParameterError("permeability_m2", self.permeability_m2,
                                 "unset unless permeability = 'fixed' "
                                 "(use permeability_scale to scale Carman–Kozeny)")
        require_range("permeability_scale", self.permeability_scale, 0.0, 1e6, lo_open=True)
        require_range("grain_diameter_m", self.grain_diameter_m, 1e-6, 1e-2)
        require_range("viscosity_pa_s", self.viscosity_pa_s, 0.0, 1.0, lo_open=True)
        require_range("c_floor", self.c_floor, 0.0, 0.5, lo_open=True)
        if isinstance(self.coupling_interval_steps, bool) or not isinstance(
                self.coupling_interval_steps, int):
            raise ParameterError("coupling_interval_steps", self.coupling_interval_steps,
                                 "an integer in [1, 10000]")
        require_range("coupling_interval_steps", self.coupling_interval_steps, 1, 10000)
        if isinstance(self.newton_iterations, bool) or not isinstance(self.newton_iterations, int):
            raise ParameterError("newton_iterations", self.newton_iterations,
                                 "an integer in [1, 20]")
        require_range("newton_iterations", self.newton_iterations, 1, 20)
        if isinstance(self.air_substeps, bool) or not isinstance(self.air_substeps, int):
            raise ParameterError("air_substeps", self.air_substeps, "an integer in [1, 1000]")
        require_range("air_substeps", self.air_substeps, 1, 1000)
        for name in ("probe_depths_m", "slice_depths_m"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, require_numbers(name, value, lo=0.0))
        require_range("slice_thickness_m", self.slice_thickness_m, 1e-5, 0.1)
        require_positive("sample_interval_s", self.sample_interval_s)
        require_choice("column_bottom", self.column_bottom, COLUMN_BOTTOMS)
        if self.slab_thickness_m is not None:
            require_range("slab_thickness_m", self.slab_thickness_m, 1e-5, 0.1)
        self._validate_forcing()

    def _validate_forcing(self) -> None:
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        values = {k: getattr(self, k) for k in ("outlet_forcing", "outlet_offset_pa",
                                                *FORCING_KEYS)}
        table = validate_outlet_forcing(values, defaults, self.p0_pa)
        if self.outlet_forcing != "none":
            if self.bottom_boundary != "open":
                raise ParameterError("outlet_forcing", self.outlet_forcing,
                                     "'none' unless bottom_boundary = 'open' (the forcing is "
                                     "the open outlet's pressure)")
            if self.column_bottom != "aperture":
                raise ParameterError("outlet_forcing", self.outlet_forcing,
                                     "'none' unless column_bottom = 'aperture' (the forcing "
                                     "must reach the constriction)")
        if table is not None:
            object.__setattr__(self, "outlet_table_time_s", table[0])
            object.__setattr__(self, "outlet_table_pressure_pa", table[1])
            values.update(outlet_table_time_s=table[0], outlet_table_pressure_pa=table[1])
        # the kernel's arguments, built once (not a field: equality and the mapping ignore it)
        object.__setattr__(self, "_forcing_args", forcing_arguments(values))

    # -- derived -----------------------------------------------------------------------------
    @property
    def polytropic_exponent(self) -> float:
        """n of p ∝ ρ_a^n: γ when isentropic, 1 when isothermal."""
        return self.gamma if self.thermodynamics == "isentropic" else 1.0

    @property
    def top_end_pressure_pa(self) -> float:
        """Pressure held at an open top, Pa."""
        return self.p0_pa if self.top_pressure_pa is None else float(self.top_pressure_pa)

    @property
    def bottom_end_pressure_pa(self) -> float:
        """Pressure held at an open bottom, Pa."""
        return self.p0_pa if self.bottom_pressure_pa is None else float(self.bottom_pressure_pa)

    def outlet_pressure_offset_pa(self, time_since_opening_s: float) -> float:
        """δp(t) of the outlet forcing, Pa (continuum/forcing.py); 0 before the opening."""
        return outlet_pressure_offset(float(time_since_opening_s), *self._forcing_args)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> "AirParams":
        """Build from a config table (the ``[air]`` table of a run config).

        Raises
        ------
        ParameterError
            On an unknown key (naming it and listing the known ones) or a bad value.
        """
        if not isinstance(mapping, Mapping):
            raise ParameterError("air", mapping, "a table of air parameters")
        known = {f.name for f in dataclasses.fields(cls)}
        for key in mapping:
            if key not in known:
                raise ParameterError(f"air.{key}", mapping[key],
                                     "a known key: " + ", ".join(sorted(known)))
        kwargs = dict(mapping)
        for key in ("probe_depths_m", "slice_depths_m"):
            if key in kwargs and kwargs[key] is not None:
                kwargs[key] = require_numbers(key, kwargs[key], lo=0.0)
        for key in ("outlet_table_time_s", "outlet_table_pressure_pa"):
            if key in kwargs and kwargs[key] is not None:
                kwargs[key] = require_numbers(key, kwargs[key])
        return cls(**kwargs)

    def to_mapping(self) -> dict[str, Any]:
        """Plain dict of every field (for summary.json); tuples become lists."""
        out = dataclasses.asdict(self)
        for key, value in out.items():
            if isinstance(value, tuple):
                out[key] = list(value)
        return out

    def replace(self, **changes) -> "AirParams":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
