"""The air coupling as a dem step hook (team contract dem ↔ coupling; SPEC §6).

Every ``coupling_interval_steps`` DEM steps :class:`AirCoupling`:

1. bins the beads' volumes and vertical velocities exactly on the air column, and the grain
   area and volume flux through every bin face from the beads' plane cuts
   (coupling/binning.py), summing over MPI ranks when ``engine.comm`` is set, so the same code
   runs with LIGGGHTS domain decomposition along z;
2. advances the implicit compressible-Darcy air over the elapsed time (coupling/air.py);
3. writes each bead's air force coefficients into two per-atom fields that LIGGGHTS applies
   EVERY DEM step with the bead's current velocity: F = a e_z − b v, with the explicit force
   a (N, z up) and the drag coefficient b (N·s/m) (coupling/forces.py);
4. feeds the instruments (coupling/instruments.py).

After the binning kernel, steps 2 and 3 are one compiled call (:data:`air_refresh`,
coupling/_kernels_refresh.py) working in place on the column's and the hook's per-bin arrays,
so a refresh costs the interpreter a handful of calls, not one per bin operation or substep.
On one rank, with every bead within two bins (the usual case), steps 1–3 are one call
(:data:`air_bin_and_refresh`): nothing is reduced between the binning and the air.

The air column runs from the top of the section (depth 0, z = z_section_top) down to the top
of the cone (``column_bottom = "cone_top"``) or through the cone to the aperture plane
(``"aperture"``, z = 0); its ``bin_width_m`` is adjusted to L / round(L/h) so the bins tile it
exactly. In the cone each bin's volume is the exact volume of the cone between its faces and
each face's area the cone's section there (:func:`column_areas`): the beads' volumes are split
between bins by the same plane cuts, and c is that volume over the bin's. Beads above the
section (the recycling rain), below the column's bottom, or in the cone of a ``"cone_top"``
column feel no air. An outlet forcing (coupling/params.py) sets the open bottom's pressure at
every refresh.

How LIGGGHTS applies the force, two ways to the same arithmetic:

- **compiled linear force** (default, when dem's callback shim builds: dem/callback.py)::

      fix air_force_a all property/atom air_force_a scalar no no no 0.
      fix air_drag_b all property/atom air_drag_b scalar no no no 0.
      unfix gravi
      fix air_force all external pf/callback 1 1000000000

  bound by ``Engine.bind_linear_force`` to a C++ loop adding (−b v_x, −b v_y, −b v_z + a)
  and the bead's weight −m g e_z to each bead's force in ``post_force``. Why gravity moves
  into it: a pass over 30k beads' forces costs ≈ 1 % of a dense section's step on our
  machine (dem/callback.py), and the air force must be applied every step; sharing the
  deck's gravity pass makes its cost ≈ 0.5 %. It reads 2 per-bead fields where the fix below
  reads 7, and the benchmark can switch the air part off and on inside one run;
- **LIGGGHTS' own CFD-coupling force fix** (without the shim, or ``GRANPIPE_NATIVE=0``)::

      fix air_coupling all couple/cfd couple_every 0 mpi
      fix air_force all couple/cfd/force/implicit

  ``couple/cfd`` with ``couple_every 0`` never exchanges anything (its only role is to host
  the force fix); ``couple/cfd/force/implicit`` registers the ``fix property/atom`` fields
  ``Ksl``, ``uf`` and ``dragforce`` and, in ``post_force``, adds ``Ksl (uf − v) + dragforce``
  to every bead: granpipe writes b into ``Ksl`` and a into ``dragforce``'s z, ``uf`` stays 0.

Why not ``fix addforce`` with an atom-style variable ``f_a − f_b·vz``: the variable is
re-parsed per atom every step, which cost ≈ 25 % of a dense section's step
(benchmarks/coupling.py). One physical consequence of either path: the drag −b v acts on all
three velocity components (the air has no horizontal velocity in 1D, so a bead moving
sideways is dragged too, as K_i (u − v_i) says for vectors); the vertical bin sums are
unchanged.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from continuum.relations import (GRAVITY_M_S2, carman_kozeny_permeability, mixture_sound_speed,
                                 pressure_diffusivity)
from coupling import _kernels_refresh
from coupling.air import AirColumn, permeability_per_bin
from coupling.binning import (bin_fields, bin_particles_and_faces, bin_particles_general,
                              max_two_bins)
from coupling.forces import check_coupling_interval
from coupling.instruments import Recorder
from coupling.native import kernel as _kernel
from coupling.params import AirParams
from coupling.slabs import SlabRecorder

__all__ = ["AirCoupling", "column_geometry", "column_areas", "regime_number_of",
           "air_force_commands", "bind_air_force", "native_force_available", "air_refresh",
           "air_bin_and_refresh"]

FORCE_FIX = "air_force"
# the compiled linear force's per-atom fields (fix ids = field names)
FIELD_FORCE_UP = "air_force_a"         # (N,) explicit force a, N, z up
FIELD_DRAG = "air_drag_b"              # (N,) drag coefficient b, N·s/m
# per-atom fields registered by `fix couple/cfd/force/implicit` (names fixed by LIGGGHTS)
FIELD_EXPLICIT_FORCE = "dragforce"     # (N, 3) explicit force, N
FIELD_DRAG_COEFFICIENT = "Ksl"         # (N,) drag coefficient, N·s/m

# the refresh after the binning, one compiled call (coupling/_kernels_refresh.py): the air
# substeps, the gradients, the force coefficients and their split to the beads
air_refresh = _kernel(_kernels_refresh, "refresh", __name__)
# the binning, the bins' fields and the refresh in one call (one rank: no reduction between)
air_bin_and_refresh = _kernel(_kernels_refresh, "bin_and_refresh", __name__)


def native_force_available() -> bool:
    """Whether the air force can go through the compiled linear force (dem/callback.py): the
    callback shim builds for the LIGGGHTS library loaded in this process, and GRANPIPE_NATIVE
    is not 0 (which also selects LIGGGHTS' implicit force fix, for comparisons)."""
    from coupling.native import native_enabled
    from dem.callback import load_shim

    return native_enabled() and load_shim(None) is not None


def air_force_commands(native: bool) -> list[str]:
    """The LIGGGHTS commands of the air force's fixes (module docstring); the compiled force
    also takes over the deck's gravity (:func:`bind_air_force` binds it)."""
    from dem.deck import GRAVITY_FIX

    if native:
        return [f"fix {FIELD_FORCE_UP} all property/atom {FIELD_FORCE_UP} scalar no no no 0.",
                f"fix {FIELD_DRAG} all property/atom {FIELD_DRAG} scalar no no no 0.",
                f"unfix {GRAVITY_FIX}",
                f"fix {FORCE_FIX} all external pf/callback 1 1000000000"]
    return ["fix air_coupling all couple/cfd couple_every 0 mpi",
            f"fix {FORCE_FIX} all couple/cfd/force/implicit"]


def bind_air_force(engine) -> None:
    """Bind the compiled force of :func:`air_force_commands` (native): a e_z − b v from the two
    fields plus each bead's weight, the deck's −9.81 m/s² along z (it replaces its fix gravity,
    so the weight never misses a force evaluation)."""
    from dem.deck import GRAVITY_M_S2

    engine.bind_linear_force(FORCE_FIX, FIELD_FORCE_UP, FIELD_DRAG, gravity_z_m_s2=-GRAVITY_M_S2)


def column_geometry(section_config):
    """(z_section_top_m, z_cone_top_m, tube_radius_m, grain_density_kg_m3) of a dem section."""
    from dem.deck import section_layout

    layout = section_layout(section_config)
    return (float(layout.z_section_top_m), float(layout.z_cone_top_m),
            float(layout.tube_radius_m), float(section_config.material.density_kg_m3))


def column_areas(z_top_m, n_bins, h_m, tube_radius_m, aperture_radius_m, z_cone_top_m):
    """Cross-sections of an air column that may reach into the outlet cone.

    The cone's radius grows linearly from the aperture radius at z = 0 to R at z_cone_top
    (LIGGGHTS z up); bin j spans z_top − (j+1) h .. z_top − j h.

    Returns
    -------
    bin_area_ratio : (n_bins,) array
        Exact volume inside tube and cone between the bin's faces / (π R² h).
    face_area_ratio : (n_bins+1,) array
        π r(z_f)² / π R² at each face (1 in the tube).
    """
    R, ra, zc = float(tube_radius_m), float(aperture_radius_m), float(z_cone_top_m)
    faces = z_top_m - np.arange(n_bins + 1) * h_m

    def radius(z):
        if zc <= 0.0:
            return np.full_like(z, R)
        return np.where(z >= zc, R, ra + (R - ra) * np.clip(z, 0.0, zc) / zc)

    def volume_below(z):
        """Volume inside the wall from z = 0 up to z, m³ (frustum, then cylinder)."""
        zi = np.clip(z, 0.0, zc)
        r = radius(zi)
        cone = math.pi * zi * (ra * ra + ra * r + r * r) / 3.0
        return cone + math.pi * R * R * np.maximum(z - zc, 0.0)

    vol = volume_below(faces[:-1]) - volume_below(faces[1:])
    return vol / (math.pi * R * R * h_m), radius(faces) ** 2 / (R * R)


def regime_number_of(params: AirParams, length_m: float, c: float) -> float:
    """L v_sound / D (SPEC §7) for this air model at particle fraction c."""
    if params.permeability == "fixed":
        k = params.permeability_m2 * params.permeability_scale
    else:
        k = float(carman_kozeny_permeability(c, params.grain_diameter_m)) * params.permeability_scale
    d = pressure_diffusivity(k, c, params.p0_pa, params.polytropic_exponent, params.viscosity_pa_s)
    return float(length_m * mixture_sound_speed(c, params.p0_pa, params.gamma) / d)


class AirCoupling:
    """StepHook coupling the 1D compressible Darcy air to every bead (module docstring).

    Parameters
    ----------
    air_params : AirParams
        The parsed ``[air]`` table.
    section_config : dem.config.SectionConfig
        The section (geometry, material).
    initial_pressure_pa : callable or None
        Optional initial pressure profile ``f(depth_m array) -> Pa`` (verify's diffusion check);
        default p₀ everywhere.
    record : bool
        Write fields.npz/probes.csv at :meth:`finish`.
    """

    name = "air"
    stages = frozenset({"static", "flow", "blocked"})
    # called from inside LIGGGHTS' runs when dem can (dem/callback.py): no `run` per refresh.
    # In a step's post_force the beads' positions are those of the step's end time t and
    # their velocities those at t − dt/2; the fields written there act in that step's force.
    in_run = True
    # sum the per-atom forces at each refresh into last_total_force_up_n: a diagnostic (verify's
    # momentum check, tests), one more pass over the beads per refresh, so off by default
    track_total_force = False

    def __init__(self, air_params, section_config, initial_pressure_pa=None, record=True):
        if not isinstance(air_params, AirParams):
            air_params = AirParams.from_mapping(dict(air_params))
        self.params = air_params
        self.section_config = section_config
        self.interval_steps = int(air_params.coupling_interval_steps)
        self.initial_pressure_pa = initial_pressure_pa
        self.record = bool(record)
        (self.z_top_m, self.z_cone_top_m, self.tube_radius_m,
         self.grain_density_kg_m3) = column_geometry(section_config)
        self.through_cone = air_params.column_bottom == "aperture"
        self.z_bottom_m = 0.0 if self.through_cone else self.z_cone_top_m
        self.tube_length_m = self.z_top_m - self.z_cone_top_m
        self.length_m = self.z_top_m - self.z_bottom_m
        self.n_bins = max(1, int(round(self.length_m / air_params.bin_width_m)))
        self.h_m = self.length_m / self.n_bins
        self.area_m2 = math.pi * self.tube_radius_m ** 2
        self.bin_volume_m3 = self.area_m2 * self.h_m
        self.z_m = (np.arange(self.n_bins) + 0.5) * self.h_m
        self.bin_area_ratio = self.face_area_ratio = None
        if self.through_cone:
            self.bin_area_ratio, self.face_area_ratio = column_areas(
                self.z_top_m, self.n_bins, self.h_m, self.tube_radius_m,
                0.5 * float(section_config.geometry.aperture_m), self.z_cone_top_m)
        self.forced = air_params.outlet_forcing != "none"
        self.outlet_q_m_s = 0.0
        self.slabs = SlabRecorder(self.z_top_m, self.tube_length_m,
                                  air_params.slab_thickness_m or air_params.bin_width_m)
        self.column = None
        self.recorder = None
        self.outlet_open_time_s = math.nan
        self.outlet_close_time_s = math.nan     # the blocked stage (an arch closes the outlet), if any
        self.outlet_open_times_s = []           # every opening and closing (protocol.releases)
        self.outlet_close_times_s = []
        self.last_time_s = None
        self.n_refresh = 0
        self.last_total_force_up_n = 0.0
        self.interval_check = None
        # the bins' fields, written in place at every refresh (bin_fields, the refresh kernel)
        self.c = np.zeros(self.n_bins)
        self.v = np.zeros(self.n_bins)
        self.face_advection = np.zeros(self.n_bins + 1)    # (1 − c_f) v_f from the plane cuts
        self.gradient_pa_m = np.zeros(self.n_bins)
        self._no_faces = np.zeros(self.n_bins + 1)          # the general binning has no face sums
        self._bin_ratio = (np.ones(self.n_bins) if self.bin_area_ratio is None
                           else self.bin_area_ratio)
        self._face_ratio = (np.ones(self.n_bins + 1) if self.face_area_ratio is None
                            else self.face_area_ratio)
        # per substep: the bottom end's pressure (in), the top face's mass flux and the top
        # end's pressure after it (out; the recorder's air flux)
        self._substeps = np.zeros((3, int(air_params.air_substeps)))
        self._slot = np.zeros(0, dtype=np.intp)
        self._lower = np.zeros(0)
        self._two_bins = None         # every bead within two bins? (chosen at the first binning)
        self._outlet_q = np.zeros(1)  # the fused refresh's outlet flux, m/s
        # which fixes carry the force: chosen by commands() (engine stand-ins that never call
        # it get LIGGGHTS' implicit fix's field names)
        self.native_force = False

    def __setstate__(self, state):
        """A hook pickled in a checkpoint by an earlier version lacks the lists of openings
        and closings: start them from the single times it has."""
        for key in ("open", "close"):
            single = state.get(f"outlet_{key}_time_s", math.nan)
            state.setdefault(f"outlet_{key}_times_s",
                             [single] if single == single else [])
        state.setdefault("_outlet_q", np.zeros(1))     # and the fused refresh's output cell
        self.__dict__.update(state)

    # ------------------------------------------------------------------ StepHook
    def commands(self) -> list[str]:
        self.native_force = native_force_available()
        return air_force_commands(self.native_force)

    def after_commands(self, engine) -> None:
        """Called by dem right after it issued :meth:`commands` (fresh or resumed run), before
        any ``run``: binds the compiled force, which from then on also carries gravity."""
        if self.native_force:
            bind_air_force(engine)

    def start(self, engine, time_s, run_dir) -> None:
        p = self.params
        self.run_dir = Path(run_dir)
        self._bin(engine)
        initial = None
        if self.initial_pressure_pa is not None:
            initial = np.asarray(self.initial_pressure_pa(self.z_m), dtype=float)
        self.column = AirColumn(p, self.n_bins, self.c, initial, bin_width_m=self.h_m,
                                bin_area_ratio=self.bin_area_ratio,
                                face_area_ratio=self.face_area_ratio)
        self.column.velocity_m_s = self.v.copy()
        if self._two_bins:
            self.column.face_advection_m_s = self.face_advection.copy()
        self._substeps[0] = self.column.bot_p_pa
        probes = p.probe_depths_m if p.probe_depths_m is not None else tuple(
            self.tube_length_m * f for f in (0.25, 0.5, 0.75))
        slices = p.slice_depths_m if p.slice_depths_m is not None else (0.5 * self.tube_length_m,)
        for name, depths in (("probe_depths_m", probes), ("slice_depths_m", slices)):
            for d in depths:
                if not 0.0 <= d <= self.length_m:
                    from continuum.validate import ParameterError
                    raise ParameterError(f"air.{name}", d,
                                         f"depths in [0, {self.length_m:.6g}] m (the air column)")
        thickness = min(p.slice_thickness_m, self.length_m)
        self.recorder = Recorder(self.n_bins, self.h_m, probes, slices, thickness,
                                 p.sample_interval_s, self.tube_radius_m,
                                 self.grain_density_kg_m3)
        self._apply_forces(engine)
        self.interval_check = check_coupling_interval(
            self.c, self.column.permeability_m2, p.viscosity_pa_s, engine.dt_s,
            self.interval_steps, p.c_floor, rho_kg_m3=self.grain_density_kg_m3)
        if not self.interval_check.step_ratio < 1.0:
            print(f"granpipe air: WARNING drag relaxation time {self.interval_check.relaxation_time_s:.3g} s "
                  f"is below the DEM step {engine.dt_s:.3g} s: explicit drag unstable", file=sys.stderr)
        self.last_time_s = float(time_s)
        if self.record and self.slabs.slab_of_id is None:
            self.slabs.tag(engine, time_s, self.z_m, self.c)
        if math.isnan(self.outlet_open_time_s):
            # dem runs the plugged "static" stage first (if any), then opens: the first stage
            # this hook sees starts now.
            self.outlet_open_time_s = float(time_s) + self._static_steps() * engine.dt_s
        if self.record:
            self._sample(time_s)

    def outlet_pressure_pa(self, time_s: float) -> float:
        """The open bottom end's pressure at ``time_s``, Pa (the forcing counts from the
        outlet's opening; coupling/params.py)."""
        return self.params.bottom_end_pressure_pa + self.params.outlet_pressure_offset_pa(
            float(time_s) - self.outlet_open_time_s)

    def _static_steps(self) -> int:
        from dem.deck import build_deck

        return int(build_deck(self.section_config).static_steps)

    def stage_started(self, stage: str, time_s: float) -> None:
        """Optional hook method: dem tells which stage begins. Records the outlet's first
        opening and first closing (the forcing's clock and the records' marks) and every
        reopening (``protocol.releases`` > 1), whose forcing runs on from the first."""
        if stage == "flow":
            if not self.outlet_open_times_s:
                self.outlet_open_time_s = float(time_s)
            self.outlet_open_times_s.append(float(time_s))
        elif stage == "blocked":
            if not self.outlet_close_times_s:
                self.outlet_close_time_s = float(time_s)
            self.outlet_close_times_s.append(float(time_s))

    def after_steps(self, engine, step, time_s) -> None:
        dt = float(time_s) - self.last_time_s
        if dt <= 0.0:
            return
        col = self.column
        n_sub = self.params.air_substeps
        substeps = self._substeps
        if self.forced:
            for k in range(n_sub):
                substeps[0, k] = self.outlet_pressure_pa(self.last_time_s + (k + 1) * dt / n_sub)
            col.bot_p_pa = float(substeps[0, n_sub - 1])
        if engine.comm is None and self._two_bins:
            self._bin_and_refresh(engine, dt / n_sub, substeps)
        else:
            x, r = self._bin(engine)
            self._refresh(engine, dt / n_sub, substeps, x, r)
        if self.record:
            for k in range(n_sub):
                q_top = float(substeps[1, k]) / col.density(float(substeps[2, k]))
                self.recorder.accumulate(dt / n_sub, q_top, self.outlet_q_m_s)
        self.last_time_s = float(time_s)
        self.n_refresh += 1
        if self.record and self.recorder.due(time_s):
            self._sample(time_s, engine)

    def resume(self, engine) -> None:
        """Re-derive the per-atom force fields after ``read_restart`` (checkpoint resume).

        ``read_restart`` leaves the ``fix property/atom`` fields at zero (LIGGGHTS-NOTES); the
        air column itself is restored with the hook, so a binning pass and a force split on the
        restored beads give back exactly the fields the interrupted run was applying.
        """
        # only the beads' slots come from the restored beads: the bin fields are those the
        # interrupted run binned (in a run's post_force its velocities were at t − dt/2, not
        # the restart's t), so they are kept
        binned = (self.c.copy(), self.v.copy(), self.face_advection.copy())
        self._bin(engine)
        self.c[:], self.v[:], self.face_advection[:] = binned
        self._apply_forces(engine)

    def finish(self, run_dir) -> dict:
        run_dir = Path(run_dir)
        summary = self.summary()
        if self.record and self.recorder is not None:
            npz, csv = self.recorder.write(run_dir, self.fields_scalars())
            summary["fields_file"] = npz.name
            summary["probes_file"] = csv.name
            if self.slabs.slab_of_id is not None:
                slabs = self.slabs.write(run_dir, self.slab_scalars())
                summary["slabs_file"] = slabs.name
        return summary

    # ------------------------------------------------------------------ internals
    def _bin(self, engine):
        """Bin the beads (slots kept for the split) and write the bins' c, v̄ and w; returns
        the engine's views of the positions and radii (the split's)."""
        x = engine.positions()
        v = engine.velocities()
        r = engine.radii()
        self._size_bead_buffers(x.shape[0])
        if self._two_bins is None:
            # one kernel choice for all ranks: the reduced arrays must have the same length
            # everywhere (a rank without beads, or with only small ones, would choose
            # differently); made once — no bead is inserted or resized after settling
            two = bool(max_two_bins(r, self.h_m))
            if engine.comm is not None:
                two = engine.allreduce_sum(0 if two else 1) == 0
            self._two_bins = two
        nb = self.n_bins
        if self._two_bins:
            vol, mom, area, flux = bin_particles_and_faces(x, v, r, self.z_top_m, self.h_m, nb,
                                                           self._slot, self._lower)
        else:
            vol, mom = bin_particles_general(x, v, r, self.z_top_m, self.h_m, nb)
            area = flux = self._no_faces
        if engine.comm is not None:
            summed = engine.allreduce_sum(np.concatenate([vol, mom, area, flux]))
            vol, mom = summed[:nb], summed[nb:2 * nb]
            area, flux = summed[2 * nb:3 * nb + 1], summed[3 * nb + 1:]
        self.outlet_q_m_s = bin_fields(vol, mom, area, flux, int(self._two_bins),
                                       int(self.through_cone), self.bin_volume_m3, self.area_m2,
                                       self._bin_ratio, self._face_ratio, self.c, self.v,
                                       self.face_advection)
        return x, r

    def _size_bead_buffers(self, n: int) -> None:
        """The binning's per-bead outputs (slot, volume in it) for the n local beads."""
        if self._slot.shape[0] != n:
            self._slot = np.empty(n, dtype=np.intp)
            self._lower = np.empty(n)

    def _bin_and_refresh(self, engine, dt_sub_s, substeps) -> None:
        """:meth:`_bin` then :meth:`_refresh` in one compiled call (one rank, every bead
        within two bins), with the same numbers."""
        x = engine.positions()
        self._size_bead_buffers(x.shape[0])
        col = self.column
        out_a, out_b = self._force_fields(engine)
        smallest = air_bin_and_refresh(engine.velocities(), int(self.through_cone),
                                       self.bin_volume_m3, self.area_m2, self._outlet_q,
                                       dt_sub_s, substeps, float(col.bot_p_pa), self.c, self.v,
                                       self.face_advection, 1, *col.kernel_state(),
                                       self.gradient_pa_m, x, engine.radii(), self._slot,
                                       self._lower, 1, self.z_top_m, out_a, out_b)
        self.outlet_q_m_s = float(self._outlet_q[0])
        col.check_mass(smallest, dt_sub_s)
        if self.track_total_force:
            self._track_total_force(engine, out_a, out_b)

    def _apply_forces(self, engine) -> None:
        """Write the force fields from the column's current state (no air step)."""
        self._refresh(engine, 0.0, self._substeps[:, :0], engine.positions(), engine.radii())

    def _refresh(self, engine, dt_sub_s, substeps, x, r) -> None:
        """``substeps.shape[1]`` air steps of ``dt_sub_s``, then the bins' gradient and each
        bead's force coefficients into LIGGGHTS' per-atom fields: one compiled call
        (coupling/_kernels_refresh.py). LIGGGHTS z up: F_z = −(A − B v_down) = −A − B v_z."""
        col = self.column
        out_a, out_b = self._force_fields(engine)
        smallest = air_refresh(dt_sub_s, substeps, float(col.bot_p_pa), self.c, self.v,
                               self.face_advection, int(self._two_bins), *col.kernel_state(),
                               self.gradient_pa_m, x, r, self._slot, self._lower,
                               int(self._two_bins), self.z_top_m, out_a, out_b)
        col.check_mass(smallest, dt_sub_s)
        if self.track_total_force:
            self._track_total_force(engine, out_a, out_b)

    def _track_total_force(self, engine, out_a, out_b) -> None:
        """What LIGGGHTS will apply now, Σ_i (a_i − b_i v_z,i), from its own per-atom arrays."""
        vz = engine.velocities()[:, 2]
        total = float(np.sum(out_a) - np.dot(out_b, vz))
        if engine.comm is not None:
            total = float(engine.allreduce_sum(total))
        self.last_total_force_up_n = total

    def _sample(self, time_s, engine=None) -> None:
        col = self.column
        p_top, p_bot = col.end_pressures()
        self.recorder.sample(time_s, self.c, self.v, col.pressure_pa, p_top, p_bot,
                             col.superficial_air_flux_m_s())
        if engine is not None and self.slabs.slab_of_id is not None:
            self.slabs.sample(time_s, engine, self.z_m, self.gradient_pa_m,
                              self._bead_force_up(engine), p_bot)

    def _force_fields(self, engine):
        """Views of the per-atom fields LIGGGHTS reads the air force from: (a, b), a the
        explicit force (N, z up) and b the drag coefficient (N·s/m), of whichever fix."""
        if self.native_force:
            return (engine.extract_fix_peratom(FIELD_FORCE_UP),
                    engine.extract_fix_peratom(FIELD_DRAG))
        return (engine.extract_fix_peratom_array(FIELD_EXPLICIT_FORCE, 3)[:, 2],
                engine.extract_fix_peratom(FIELD_DRAG_COEFFICIENT))

    def _bead_force_up(self, engine):
        """The air force LIGGGHTS applies to each local bead now, N, z up: a − b v_z."""
        a, b = self._force_fields(engine)
        return a - b * engine.velocities()[:, 2]

    # ------------------------------------------------------------------ reporting
    def bed_particle_fraction(self) -> float:
        """Mean c over the bins that hold packed beads (c ≥ 0.3)."""
        dense = self.c >= 0.3
        return float(np.mean(self.c[dense])) if np.any(dense) else float(np.mean(self.c))

    def regime_number(self) -> float:
        return regime_number_of(self.params, self.tube_length_m, self.bed_particle_fraction())

    def expected_net_force_up_n(self) -> float:
        """π R² (p_bottom_end − p_top_end), N (z up): what the grains must feel in total."""
        p_top, p_bot = self.column.end_pressures()
        return self.area_m2 * (p_bot - p_top)

    def fields_scalars(self) -> dict:
        return {
            "outlet_open_time_s": self.outlet_open_time_s,
            "outlet_close_time_s": self.outlet_close_time_s, "p0_pa": self.params.p0_pa,
            "tube_radius_m": self.tube_radius_m, "grain_density_kg_m3": self.grain_density_kg_m3,
            "section_length_m": self.tube_length_m, "outlet_z_m": self.tube_length_m,
            "aperture_z_m": self.length_m,
            "permeability_scale": self.params.permeability_scale,
            "regime_number": self.regime_number(),
        }

    def slab_scalars(self) -> dict:
        return {"outlet_open_time_s": self.outlet_open_time_s,
                "outlet_close_time_s": self.outlet_close_time_s, "p0_pa": self.params.p0_pa,
                "outlet_open_times_s": np.asarray(self.outlet_open_times_s, dtype=float),
                "outlet_close_times_s": np.asarray(self.outlet_close_times_s, dtype=float),
                "tube_radius_m": self.tube_radius_m,
                "grain_density_kg_m3": self.grain_density_kg_m3,
                "section_length_m": self.tube_length_m, "gravity_m_s2": GRAVITY_M_S2}

    def summary(self) -> dict:
        col = self.column
        out = {"n_bins": self.n_bins, "bin_width_m": self.h_m, "column_length_m": self.length_m,
               "z_top_m": self.z_top_m, "z_bottom_m": self.z_bottom_m,
               "n_refresh": self.n_refresh, "params": self.params.to_mapping(),
               "force_fix": ("compiled linear force (fix external)" if self.native_force
                             else "couple/cfd/force/implicit")}
        if col is not None:
            c_bed = self.bed_particle_fraction()
            out.update({
                "bed_particle_fraction": c_bed,
                "regime_number_L_vsound_over_D": self.regime_number(),
                "permeability_bed_m2": float(np.median(permeability_per_bin(
                    np.array([c_bed]), self.params))),
                "pressure_min_pa": float(np.min(col.pressure_pa)),
                "pressure_max_pa": float(np.max(col.pressure_pa)),
                "coupling_interval": self.interval_check.to_mapping()
                if self.interval_check else None,
            })
        return out
