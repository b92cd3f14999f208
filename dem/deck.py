"""The LIGGGHTS deck of a section, as data (lists of command strings).

The same command lists feed the in-process engine (:mod:`dem.run`) and the file
``deck.liggghts`` run by the plain binary (``liggghts -in deck.liggghts`` in the run
directory), so the two cannot drift apart. The file version expresses the settle criterion
with LIGGGHTS' own ``label``/``if``/``jump`` loop; the in-process run issues the identical
``run`` chunks and evaluates the same variable ``v_vrms``, so both make the same decisions and
— as tests/dem check — produce the same settled bed.

Stages (SPEC §6):

1. **setup** — box periodic in z (the recycling feed), materials, Hertz–Mindlin contacts
   (``pair gran model hertz tangential history`` + optional ``cohesion sjkr`` + optional
   ``rolling_friction epsd2``), gravity −z, tube wall (``primitive zcylinder``), cone mesh and
   plug disc mesh (``mesh/surface/stress``, which report their total force: the base load).
2. **fill** — polydisperse beads from constant-radius templates poured by ``insert/pack``
   into a loose cylinder above the cone.
3. **settle** — ``run`` chunks of ``settle_check_s`` until the bulk is at rest (after
   ``settle_min_s``; criterion in dem/run.py). With cohesion (and the default
   ``protocol.cohesion_during_settle = false``) fill and settle run at sjkr k = 0 and
   :attr:`Deck.cohesion_on` sets the configured k right after (dem/config.py says why).
   With ``protocol.preparation = "dense"`` the fill and this loop run at the reduced friction
   and restitution, :attr:`Deck.settle_finish` brings the material's back, and the same
   loop runs again from its first check (dem/config.py, "Preparation"). With
   ``protocol.settle_rayleigh_fraction`` the fill and first loop run at that time step, and
   :attr:`Deck.settle_finish` brings back the run's before the second loop.
4. **open** — ``unfix`` the plug wall and mesh (after the box top has come down to the
   settled column plus ``headroom_m``: :attr:`Deck.tighten`).
5. **flow** — ``run`` for ``flow_s``.
6. **close** (optional, ``blocked_s`` > 0) — the beads in the aperture are arrested (an arch
   at the constriction), then **blocked** — ``run`` for ``blocked_s``: the blockage front
   runs up the flowing column from that arch.
7. **reopen** (``protocol.releases`` > 1) — the arch's beads go back into the integrator and
   stages 5–6 repeat, ``releases`` times in all: each release after the first starts from
   the rest a blockage left, a column at rest on the arch (as in the paper's intermittent
   flow), which gives several release events per poured bed.

Rolling resistance: ``epsd2`` (``material.rolling_model``; ``cdt`` and ``none`` on request),
although the Debian build's whitelist of optimized contact templates lacks the combination and
its steps run the generic template, slower than ``cdt``'s. Why: epsd2's rolling torque has an
elastic spring (limited at μ_r R F_n), so a bed at rest holds a static rolling resistance; cdt's
torque is the full μ_r R F_n against the sign of the rolling velocity alone, with nothing at
rest, so a static contact's torque flips with its jitter. The release phases the closure is
fitted on start from a bed at rest, and measured on the same beds the two models give the same
packing and base load but different discharge rates (README, "Rolling resistance: epsd2 or
cdt"), so the choice is not free, and the campaigns' figures are epsd2's.

Feeding: beads that leave the aperture fall through ``drop_gap_m``, cross the periodic z
boundary and re-enter at the top of the box, where they fall onto the column (whose free
surface is ``headroom_m`` below the box top). Chosen over fed insertion because N stays
constant (coupling's bins see the same beads, per-atom arrays never grow so LIGGGHTS' pointers
stay valid — LIGGGHTS-NOTES), the mass that passed is exact (each wrap decrements the bead's
z image count), and re-entry happens inside the tube automatically since the aperture is
narrower than the tube. Cost: the feed is a rain of beads falling ≈ headroom + gap; the top
of the column is a loose, agitated layer ≈ a few d thick — measure below it.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from continuum.relations import GRAVITY_M_S2
from continuum.validate import ParameterError
from dem.config import SectionConfig
from dem.geometry import (SectionLayout, cone_frustum_mesh, cone_height_m, cone_volume_m3,
                          disc_mesh, write_stl)

__all__ = ["Deck", "build_deck", "section_layout", "check_column_fits", "bead_count", "CONE_FILE", "PLUG_FILE",
           "GRAVITY_FIX", "GRAVITY_M_S2", "balanced_window_shift", "slab_counts"]

CONE_FILE = "cone.stl"
GRAVITY_FIX = "gravi"      # the deck's `fix gravity`, GRAVITY_M_S2 along −z (a hook may fold it into its force)
PLUG_FILE = "plug.stl"
SETTLED_DUMP = "settled.dump"
# settle criterion (dem/run.py): the loose top layer may move this many times faster than the
# bulk, but never faster than MAX_SURFACE_SPEED_M_S (a third of √(2 g d̄) ≈ 0.06 m/s, the speed
# of a bead that has fallen one diameter: beads still raining from the fill are excluded)
SURFACE_SPEED_FACTOR = 10.0
# MPI balance (Deck.balance_shift_m): a bead in the cone costs its own pair work plus its
# share of the cone (and plug) mesh wall's, which only the lowest rank does: counted as
# 1 + this many beads (the mesh wall's measured cost spread over the cone's beads, README)
CONE_BEAD_EXTRA_COST = 2.0
MAX_SURFACE_SPEED_M_S = 0.02



def section_layout(cfg: SectionConfig) -> SectionLayout:
    """Heights of cone, section, box and fill region (see dem/geometry.py)."""
    g, m, p = cfg.geometry, cfg.material, cfg.protocol
    z_cone_top = cone_height_m(g.tube_radius_m, g.aperture_m, g.cone_half_angle_deg)
    z_section_top = z_cone_top + g.section_length_m
    n = bead_count(cfg)
    area_fill = math.pi * (g.tube_radius_m - m.max_radius_m) ** 2
    fill_height = n * m.mean_volume_m3 / (p.fill_fraction * area_fill)
    z_fill_bottom = z_cone_top + m.max_radius_m
    z_fill_top = z_fill_bottom + fill_height
    z_box_top = max(z_section_top + g.headroom_m, z_fill_top + m.max_radius_m)
    return SectionLayout(
        tube_radius_m=g.tube_radius_m, aperture_m=g.aperture_m,
        cone_half_angle_deg=g.cone_half_angle_deg, z_cone_top_m=z_cone_top,
        z_section_top_m=z_section_top, z_box_bottom_m=-g.drop_gap_m, z_box_top_m=z_box_top,
        z_fill_bottom_m=z_fill_bottom, z_fill_top_m=z_fill_top,
        plug_radius_m=0.5 * g.aperture_m + 2.0 * m.max_radius_m,
        plug_z_m=-0.25 * 2.0 * m.min_radius_m)


def bead_count(cfg: SectionConfig) -> int:
    """Beads that fill cone + section at ``packing_estimate``: N = φ V / v̄."""
    g, m = cfg.geometry, cfg.material
    volume = cone_volume_m3(g.tube_radius_m, g.aperture_m, g.cone_half_angle_deg) \
        + math.pi * g.tube_radius_m ** 2 * g.section_length_m
    return int(round(cfg.protocol.packing_estimate * volume / m.mean_volume_m3))


def _next_prime(n: int) -> int:
    """Smallest prime >= n (LIGGGHTS wants prime seeds > 10000)."""
    n = max(int(n), 10007)
    while True:
        if n % 2 and all(n % k for k in range(3, int(math.isqrt(n)) + 1, 2)):
            return n
        n += 1


def _steps(time_s: float, dt_s: float) -> int:
    return max(1, int(round(time_s / dt_s)))


def _pairtable(bead: float, wall: float) -> str:
    # peratomtypepair with 2 types: 11 12 21 22 (wall–wall never meets; give it the wall value).
    return f"2 {bead:.10g} {wall:.10g} {wall:.10g} {wall:.10g}"


@dataclasses.dataclass(frozen=True)
class Deck:
    """Commands of every stage plus the numbers the run loop needs.

    Attributes
    ----------
    setup, fill, restart_header, open, flow_outputs : list of str
        Command lists (see module docstring); ``restart_header`` replaces ``setup``'s box
        creation when starting from a cached restart file.
    settle_chunk_steps, settle_min_checks, settle_max_checks : int
    settle_velocity_m_s : float
    flow_steps, static_steps : int
    dt_s : float
    n_beads : int
    layout : SectionLayout
    """

    header: tuple
    physics: tuple
    fill: tuple
    static_begin: tuple
    static_end: tuple
    open: tuple
    settle_chunk_steps: int
    settle_min_checks: int
    settle_max_checks: int
    settle_velocity_m_s: float
    static_steps: int
    flow_steps: int
    flow_chunk_steps: int
    dt_s: float
    n_beads: int
    layout: SectionLayout
    _mesh_segments: int = 48
    cohesion_on: tuple = ()            # commands that switch sjkr on after settling
    settle_finish: tuple = ()          # after a dense or staged first settle: the material's
                                       # friction and the run's dt (then the bed settles again)
    settle_first_chunk_steps: int = 0  # steps per check of the first settle (its dt)
    bulk_top_m: float = 0.0            # settle criterion: bulk = beads below this height
    settle_ceiling_m: float = 0.0      # … and no bead above this one (nothing still falling)
    settle_top_velocity_m_s: float = 0.0   # … and the top layer's rms speed below this
    tighten: tuple = ()                # after settling: box top down to the column + headroom
    box_top_floor_m: float = 0.0       # … never below this (column + headroom) …
    box_top_bead_margin_m: float = 0.0  # … nor below the highest bead plus this
    window_keep_m: tuple = ()          # (z_lo, z_hi, margin): what the periodic z window holds
    flow_thermo: tuple = ()            # after settling: thermo without the settle computes
    close: tuple = ()                  # the arch that blocks the outlet (the blocked stage)
    arch_zone: tuple = ()              # (radius, z_lo, z_hi) m of the arch's region
    blocked_steps: int = 0
    releases: int = 1                  # flow → blocked cycles (protocol.releases)
    reopen: tuple = ()                 # the arch's beads back in the integrator (release 2, …)

    def settle_test(self, vrms_bulk_m_s: float, vrms_top_m_s: float, z_max_m: float) -> bool:
        """The settle decision of the file deck's ``if`` (same rounded thresholds)."""
        return (vrms_bulk_m_s < float(f"{self.settle_velocity_m_s:.6g}")
                and vrms_top_m_s < float(f"{self.settle_top_velocity_m_s:.6g}")
                and z_max_m < float(f"{self.settle_ceiling_m:.10g}"))

    def box_top_m(self, z_max_m: float) -> float:
        """The box top :attr:`tighten` chooses for a bed whose highest bead is at ``z_max_m``."""
        return max(z_max_m + self.box_top_bead_margin_m, self.box_top_floor_m)

    def balance_shift_m(self, z_m, n_slabs: int) -> float:
        """The window shift for :meth:`tighten_shifted` that balances the beads at heights
        ``z_m`` (all of them, every rank's) over ``n_slabs`` ranks along z
        (:func:`balanced_window_shift`); 0 for one rank."""
        import numpy as np

        z = np.asarray(z_m, float)
        if n_slabs <= 1 or z.size == 0:
            return 0.0
        keep_lo, keep_hi, margin = self.window_keep_m
        lo, hi = self.layout.z_box_bottom_m, self.box_top_m(float(z.max()))
        keep_hi = max(keep_hi, float(z.max()) + margin)
        weights = 1.0 + CONE_BEAD_EXTRA_COST * (z < self.layout.z_cone_top_m)
        return balanced_window_shift(z, lo, hi, n_slabs, keep_hi - hi, keep_lo - lo, weights)

    def tighten_shifted(self, shift_m: float) -> list[str]:
        """:attr:`tighten`, with the periodic z window then moved up by ``shift_m`` (both
        bounds, so the period is unchanged; see :func:`balanced_window_shift`). A shift of 0
        returns :attr:`tighten` itself, command for command."""
        if shift_m == 0.0:
            return list(self.tighten)
        lo = self.layout.z_box_bottom_m + shift_m
        return [*self.tighten[:-1], f"variable box_hi equal v_box_top{shift_m:+.10g}",
                f"change_box all z final {lo:.10g} ${{box_hi}} units box"]

    def restart_header(self, restart_path: str) -> list[str]:
        """Header for a run from a cached settled packing (LIGGGHTS-NOTES: after read_restart
        re-issue newton/communicate/neighbor, properties, pair style, walls, gravity,
        integrator and timestep — :attr:`physics` does all of that)."""
        return ["atom_style granular", "atom_modify map array", "boundary f f p",
                "newton off", "communicate single vel yes", "units si", "processors 1 1 *",
                f"read_restart {restart_path}"]

    def _settle_loop(self, name: str, min_checks: int, chunk_steps: int) -> list[str]:
        return [
            f"variable {name}_i loop {self.settle_max_checks}",
            f"label {name}_loop",
            f"run {chunk_steps}",
            f'if "${{{name}_i}} >= {min_checks} && ${{vrms_bulk}} < {self.settle_velocity_m_s:.6g}'
            f' && ${{vrms_top}} < {self.settle_top_velocity_m_s:.6g}'
            f' && ${{z_max}} < {self.settle_ceiling_m:.10g}" then "jump SELF {name}_done"',
            f"next {name}_i",
            f"jump SELF {name}_loop",
            f"label {name}_done",
        ]

    def settle_loop_text(self) -> list[str]:
        """The settle criterion as a LIGGGHTS loop (file deck only; in-process mirrors it).
        A dense preparation or a staged time step runs it twice: at the reduced friction and
        the settling dt, then (after :attr:`settle_finish`) at the material's friction and the
        run's dt, from its first check on."""
        lines = self._settle_loop("settle", self.settle_min_checks, self.settle_chunk_steps)
        if self.settle_finish:
            lines = [*self._settle_loop("first", self.settle_min_checks, self.settle_first_chunk_steps),
                     'print "granpipe: first settle stopped at step ${stepnow} with '
                     'bulk vrms = ${vrms_bulk} m/s"',
                     *self.settle_finish,
                     *self._settle_loop("settle", 1, self.settle_chunk_steps)]
        return [
            *lines,
            'print "granpipe: settle stopped at step ${stepnow} with vrms = ${vrms} m/s, '
            'bulk vrms = ${vrms_bulk} m/s, top vrms = ${vrms_top} m/s, z_max = ${z_max} m"',
            *self.cohesion_on,
        ]

    def text(self, stop_after_settle: bool = False) -> str:
        """The full file deck (fill → settle → open → flow), runnable in the run directory.

        ``stop_after_settle``: end after writing the settled bed (settled.dump, settled.restart).
        """
        lines = ["# granpipe section deck: run with `liggghts -in deck.liggghts` in this directory",
                 f"# {self.n_beads} beads, dt = {self.dt_s:.6g} s; axis: z up, aperture at z = 0",
                 *self.header, *self.physics, *self.fill, *self.settle_loop_text(),
                 f"write_dump all custom {SETTLED_DUMP} id type radius x y z vx vy vz modify sort id",
                 "write_restart settled.restart"]
        if stop_after_settle:
            return "\n".join(lines) + "\n"
        lines += [*self.tighten, *self.flow_thermo]
        if self.static_steps:
            lines += [*self.static_begin, f"run {self.static_steps}", *self.static_end]
        lines += [*self.open,
                  f"dump snap all custom/vtk {self.flow_chunk_steps} snapshots/flow_*.vtk id type radius x y z vx vy vz",
                  f"run {self.flow_steps}"]
        for k in range(self.releases):
            if k:
                lines += [*self.reopen, f"run {self.flow_steps}"]
            if self.blocked_steps:
                lines += [*self.close_for(k), f"run {self.blocked_steps}"]
        return "\n".join(lines) + "\n"

    def close_for(self, release: int) -> tuple:
        """The commands that close the outlet after flow stage ``release`` (0, 1, …): the
        first's; later ones name a new region (a region id cannot be reused, and regions are
        not in a checkpoint's restart file). The arch's groups are new each time:
        :attr:`reopen` deletes them (LIGGGHTS would add to an existing group)."""
        if release == 0:
            return self.close
        zone = f"arch_zone{release}"
        return tuple(c.replace("arch_zone", zone) for c in self.close)

    def write(self, directory) -> Path:
        """Write ``deck.liggghts`` and the meshes it loads into ``directory`` (atomically)."""
        from dem.output import atomic_write_text

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "snapshots").mkdir(exist_ok=True)
        write_meshes(self.layout, directory, self._mesh_segments)
        return atomic_write_text(directory / "deck.liggghts", self.text())


def slab_counts(z_m, z_lo_m: float, period_m: float, n_slabs: int, weights=None) -> "np.ndarray":
    """Beads (or their ``weights``) in each of ``n_slabs`` equal slabs of the periodic z window
    [z_lo, z_lo + period), positions wrapped into it as LIGGGHTS would. Shapes: z_m, weights
    (n,) → (n_slabs,)."""
    import numpy as np

    u = np.mod(np.asarray(z_m, float) - z_lo_m, period_m) / period_m
    k = np.minimum((u * n_slabs).astype(np.int64), n_slabs - 1)
    return np.bincount(k, weights=weights, minlength=n_slabs)


def balanced_window_shift(z_m, z_lo_m: float, z_hi_m: float, n_slabs: int,
                          shift_min_m: float, shift_max_m: float, weights=None,
                          n_candidates: int = 401) -> float:
    """Shift of the periodic z window [z_lo, z_hi] that balances the beads (their ``weights``,
    default 1 each) over ``n_slabs`` uniform slabs (the ranks of ``processors 1 1 n_slabs``).

    LIGGGHTS 3.8 splits the box into equal slabs and has no ``balance`` command, while the
    beads fill neither the drop gap below the aperture nor the headroom above the column,
    and the cone holds few. Moving the whole window by s, [z_lo + s, z_hi + s], keeps the
    period (and so the recycling: a bead still wraps after the same fall) and moves every cut:
    with the walls and the bed kept inside the window (``shift_min_m`` ≤ s ≤
    ``shift_max_m``, from :attr:`Deck.window_keep_m`), the dynamics are those of the unshifted
    window, up to floating-point order; only beads in flight through the gap or the headroom
    are represented at the other end. Returns the candidate s (``n_candidates`` evenly over
    the allowed range, and 0) with the smallest largest slab load, the smallest ``|s|`` among
    ties; 0 for one slab or an empty range.
    """
    import numpy as np

    if n_slabs <= 1 or not shift_min_m < shift_max_m:
        return 0.0
    period = z_hi_m - z_lo_m
    candidates = np.append(np.linspace(shift_min_m, shift_max_m, n_candidates), 0.0)
    candidates = candidates[np.argsort(np.abs(candidates), kind="stable")]
    best, best_max = 0.0, None
    for s in candidates:
        m = float(slab_counts(z_m, z_lo_m + s, period, n_slabs, weights).max())
        if best_max is None or m < best_max * (1.0 - 1e-12):
            best, best_max = float(s), m
    return best


def write_meshes(layout: SectionLayout, directory, n_segments: int = 48) -> None:
    """Write cone.stl and plug.stl for ``layout`` into ``directory``."""
    directory = Path(directory)
    pts, tri = cone_frustum_mesh(layout.tube_radius_m, layout.aperture_m, layout.cone_half_angle_deg,
                                 n_segments=n_segments)
    write_stl(directory / CONE_FILE, pts, tri)
    pts, tri = disc_mesh(layout.plug_radius_m, layout.plug_z_m, n_segments=n_segments)
    write_stl(directory / PLUG_FILE, pts, tri)


# Long by design: the deck in LIGGGHTS' own order (STYLE: decks are data); splitting would scatter it.
def build_deck(cfg: SectionConfig, mesh_dir: str = ".") -> Deck:
    """Build the deck of ``cfg``. ``mesh_dir``: directory the STL paths are relative to."""
    m, g, p, o = cfg.material, cfg.geometry, cfg.protocol, cfg.output
    layout = section_layout(cfg)
    dt = cfg.timestep_s
    n = bead_count(cfg)
    half_box = g.tube_radius_m + 2.0 * m.max_radius_m
    skin = 0.25 * max(m.diameters_m)
    # settle criterion heights (dem/run.py): the column top is expected at z_section_top
    # (N sized at packing_estimate); allow ±10 % of the length for the real packing, and keep
    # the measured bulk 3 d_max below the lowest expected top (loose surface layer excluded)
    d_max = max(m.diameters_m)
    bulk_top = max(layout.z_cone_top_m + d_max, layout.z_section_top_m - 0.1 * g.section_length_m - 3 * d_max)
    settle_ceiling = layout.z_section_top_m + 0.1 * g.section_length_m + 3 * d_max

    header = ["atom_style granular", "atom_modify map array", "boundary f f p", "newton off",
              "communicate single vel yes", "units si",
              f"processors 1 1 {p.processors_z if p.processors_z else '*'}",
              f"region box block {-half_box:.10g} {half_box:.10g} {-half_box:.10g} {half_box:.10g} "
              f"{layout.z_box_bottom_m:.10g} {layout.z_box_top_m:.10g} units box",
              "create_box 2 box"]

    models = "model hertz tangential history"
    if m.cohesive:
        models += " cohesion sjkr"
    if m.rolling_model != "none":
        models += f" rolling_friction {m.rolling_model}"
    mesh = lambda name: str(Path(mesh_dir) / name)  # noqa: E731
    thermo_steps = _steps(o.thermo_interval_s, dt)
    physics = []
    if min(m.youngs_modulus_pa, m.wall_youngs_modulus_pa) < 5e6:
        physics.append("soft_particles yes")     # LIGGGHTS refuses E < 5e6 Pa in SI otherwise
    restitution_m3 = ("fix m3 all property/global coefficientRestitution peratomtypepair "
                      + _pairtable(m.restitution_bead, m.restitution_wall))
    friction_m4 = ("fix m4 all property/global coefficientFriction peratomtypepair "
                   + _pairtable(m.friction_bead, m.friction_wall))
    rolling_m5 = ("fix m5 all property/global coefficientRollingFriction peratomtypepair "
                  + _pairtable(m.rolling_friction_bead, m.rolling_friction_wall))
    physics += [
        f"neighbor {skin:.6g} bin", "neigh_modify delay 0",
        f"fix m1 all property/global youngsModulus peratomtype {m.youngs_modulus_pa:.10g} {m.wall_youngs_modulus_pa:.10g}",
        f"fix m2 all property/global poissonsRatio peratomtype {m.poisson_ratio:.10g} {m.wall_poisson_ratio:.10g}",
        restitution_m3,
        friction_m4,
    ]
    if m.rolling_model != "none":
        physics.append(rolling_m5)
    physics_m6 = ("fix m6 all property/global cohesionEnergyDensity peratomtypepair "
                  + _pairtable(m.cohesion_bead_j_m3, m.cohesion_wall_j_m3))
    if m.cohesive:
        physics.append(physics_m6)
    physics += [
        f"pair_style gran {models}", "pair_coeff * *",
        f"timestep {dt:.10g}",
        f"fix {GRAVITY_FIX} all gravity {GRAVITY_M_S2:.10g} vector 0.0 0.0 -1.0",
        f"fix tube all wall/gran {models} primitive type 2 zcylinder {g.tube_radius_m:.10g} 0.0 0.0",  # = `tube`
        f"fix cone all mesh/surface/stress file {mesh(CONE_FILE)} type 2 curvature_tolerant yes",
        f"fix plug all mesh/surface/stress file {mesh(PLUG_FILE)} type 2",
        # LIGGGHTS allows one mesh wall/gran only: cone and plug share it until opening.
        f"fix meshwall all wall/gran {models} mesh n_meshes 2 meshes cone plug",
        "fix integr all nve/sphere",
        "compute ke all ke",
        "variable vrms equal sqrt(2.0*c_ke/(mass(all)+1e-30))",
        "variable stepnow equal step",
        "variable base_load_n equal -(f_cone[3]+f_plug[3])",
        # settle criterion (dem/run.py): bulk below bulk_top, nothing above settle_ceiling
        f"region settle_bulk block INF INF INF INF INF {bulk_top:.10g} units box",
        "compute ke_atom all ke/atom",
        "variable mass_atom atom mass",
        "compute ke_bulk all reduce/region settle_bulk sum c_ke_atom v_mass_atom",
        "variable vrms_bulk equal sqrt(2.0*c_ke_bulk[1]/(c_ke_bulk[2]+1e-30))",
        f"region settle_top block INF INF INF INF {bulk_top:.10g} INF units box",
        "compute ke_top all reduce/region settle_top sum c_ke_atom v_mass_atom",
        "variable vrms_top equal sqrt(2.0*c_ke_top[1]/(c_ke_top[2]+1e-30))",
        "variable z_max equal bound(all,zmax)",
        # the settle variables are read between runs: thermo (which prints on the last step of
        # every run) must invoke their computes, or LIGGGHTS calls them "not current"
        "thermo_style custom step time atoms c_ke v_vrms v_vrms_bulk v_vrms_top v_z_max v_base_load_n",
        f"thermo {thermo_steps}",
        "thermo_modify lost error norm no flush yes",
    ]
    # LIGGGHTS evaluates thermo at the start and end of every `run`; the settle computes
    # (ke/atom, two reduce/region) then cost ≈ half a step of a 30k-bead bed per `run 1`, which
    # is what a coupling refreshed every step pays. After settling nothing reads them.
    flow_thermo = ["thermo_style custom step time atoms c_ke v_vrms v_base_load_n",
                   "thermo_modify lost error norm no flush yes"]

    templates = []
    weights = []
    # Seeds: distinct primes > 10000 derived from the config seed (same seed → same bed).
    seeds = []
    s = 10007 + 7919 * (p.seed % 100003)
    for _ in range(len(m.diameters_m) + 2):
        s = _next_prime(s + 1)
        seeds.append(s)
    for i, (d, w) in enumerate(zip(m.diameters_m, m.number_weights)):
        templates.append(f"fix pts{i + 1} all particletemplate/sphere {seeds[i + 2]} "
                         f"atom_type 1 density constant {m.density_kg_m3:.10g} radius constant {0.5 * d:.10g}")
        weights.append(f"pts{i + 1} {w / sum(m.number_weights):.10g}")
    cohesion_on = []
    if m.cohesive and not p.cohesion_during_settle:
        cohesion_on = [physics_m6]
    # Dense preparation (dem/config.py): fill and settle at the reduced friction, then the
    # material's friction comes back (re-issued fixes take effect at the next `run`, pre yes)
    # and the bed settles again under the same criterion.
    reduce_friction, restore_friction = [], []
    if p.preparation == "dense":
        reduce_friction = ["fix m4 all property/global coefficientFriction peratomtypepair "
                           + _pairtable(p.preparation_friction, p.preparation_friction)]
        restore_friction = [friction_m4]
        if p.preparation_restitution != m.restitution_bead or p.preparation_restitution != m.restitution_wall:
            reduce_friction.append("fix m3 all property/global coefficientRestitution peratomtypepair "
                                   + _pairtable(p.preparation_restitution, p.preparation_restitution))
            restore_friction.append(restitution_m3)
        if m.rolling_model != "none":
            reduce_friction.append("fix m5 all property/global coefficientRollingFriction "
                                   "peratomtypepair " + _pairtable(0.0, 0.0))
            restore_friction.append(rolling_m5)
    # Staged time step (protocol.settle_rayleigh_fraction): fill and settle at dt_settle, then
    # the run's dt comes back and the bed meets the criterion again at it.
    dt_settle = cfg.settle_timestep_s
    staged = dt_settle != dt
    settle_finish = list(restore_friction) + ([f"timestep {dt:.10g}"] if staged else [])
    fill = [
        *([f"timestep {dt_settle:.10g}"] if staged else []),
        *(["fix m6 all property/global cohesionEnergyDensity peratomtypepair " + _pairtable(0.0, 0.0)]
          if cohesion_on else []),                                                 # k = 0
        *reduce_friction,
        *templates,
        f"fix pdd all particledistribution/discrete/numberbased {seeds[0]} {len(templates)} " + " ".join(weights),
        f"region fillreg cylinder z 0.0 0.0 {g.tube_radius_m - m.max_radius_m - 1e-7:.10g} "
        f"{layout.z_fill_bottom_m:.10g} {layout.z_fill_top_m:.10g} units box",
        f"fix ins all insert/pack seed {seeds[1]} distributiontemplate pdd insert_every once "
        f"overlapcheck yes all_in yes vel constant 0.0 0.0 {-p.fill_velocity_m_s:.10g} region fillreg "
        f"particles_in_region {n} ntry_mc 10000",
        "run 1",
        "unfix ins",
    ]
    # Opening: the shared mesh wall is re-created with the cone only (its tangential contact
    # history restarts at that instant — one step of an otherwise continuous wall).
    open_ = ["unfix meshwall", "unfix plug", "variable base_load_n equal -f_cone[3]",
             f"fix meshwall all wall/gran {models} mesh n_meshes 1 meshes cone"]
    # Closing (protocol.blocked_s): an arch at the constriction. The beads inside the aperture
    # (from one radius below its plane to two diameters above it) are arrested — zero velocity
    # and spin, and taken out of the integrator — so they hold the column like a jammed arch
    # of the same beads would (LIGGGHTS-NOTES: one mesh wall only, and a plug mesh put back
    # under moving beads would overlap them). Beads already below it fall out as they would.
    arch_zone = (g.tube_radius_m, -0.5 * d_max, 2.0 * d_max)      # radius, z_lo, z_hi
    close_ = [f"region arch_zone cylinder z 0.0 0.0 {arch_zone[0]:.10g} "
              f"{arch_zone[1]:.10g} {arch_zone[2]:.10g} units box",
              "group arch region arch_zone",
              "group mobile subtract all arch",
              "velocity arch set 0.0 0.0 0.0 units box",
              # (LIGGGHTS' `set` has no omega: dem/run.py zeroes the arch's spins through the
              # engine's omega view, with the same zone, Deck.arch_zone; the file deck keeps
              # the spins the arch's beads had, which their still contacts then slide at)
              "unfix integr",
              "fix integr mobile nve/sphere"]
    # Reopening (protocol.releases > 1): the arch is released — its beads go back into the
    # integrator with the speeds they were arrested at (zero) and fall out as the flow resumes;
    # its groups go (no fix uses them now; 3.8 has `delete`, not `clear`), for the next arch.
    reopen = ["unfix integr", "fix integr all nve/sphere", "group arch delete",
              "group mobile delete"]
    # After settling the box top comes down from the loose fill's top to the column plus
    # headroom (never below the highest bead): recycled beads then fall onto the column from
    # headroom_m, not from the fill height, and MPI's equal sub-domains along z share the beads.
    # (LIGGGHTS' max() is a vector reduction, not max(a, b): an `if` picks the larger.)
    tighten = [f"variable box_top_column equal {layout.z_section_top_m + g.headroom_m:.10g}",
               f"variable box_top_beads equal v_z_max+{d_max:.10g}",
               'if "${box_top_beads} > ${box_top_column}" then '
               '"variable box_top equal ${box_top_beads}" else "variable box_top equal ${box_top_column}"',
               f"change_box all z final {layout.z_box_bottom_m:.10g} ${{box_top}} units box"]
    # The periodic window may move (MPI balance, Deck.tighten_shifted) as long as it holds the
    # walls and the arch zone at the bottom, the air column and the bed at the top, each a
    # neighbour cutoff (d_max + skin) inside, so no wall or column bead meets the boundary.
    cutoff = d_max + skin
    window_keep = (min(layout.plug_z_m, -0.5 * d_max) - cutoff, layout.z_section_top_m + cutoff, cutoff)
    tube = f"fix tube all wall/gran {models} primitive type 2 zcylinder {g.tube_radius_m:.10g} 0.0 0.0"
    static_begin, static_end = [], []
    if p.wall_shear_m_s > 0:
        # Janssen protocol: the tube slides up past the plugged column, so wall friction is
        # fully mobilised in the direction that carries weight (like lowering the base).
        static_begin = ["unfix tube", f"{tube} shear z {p.wall_shear_m_s:.10g}"]
        static_end = ["unfix tube", tube]
    chunk = _steps(p.settle_check_s, dt)
    first_chunk = _steps(p.settle_check_s, dt_settle)
    return Deck(
        header=tuple(header), physics=tuple(physics), fill=tuple(fill), open=tuple(open_),
        static_begin=tuple(static_begin), static_end=tuple(static_end),
        settle_chunk_steps=chunk, settle_first_chunk_steps=first_chunk,
        settle_min_checks=max(1, int(math.ceil(p.settle_min_s / (first_chunk * dt_settle)))),
        settle_max_checks=max(1, int(math.ceil(p.settle_max_s / (first_chunk * dt_settle)))),
        settle_velocity_m_s=p.settle_velocity_m_s,
        static_steps=int(round(p.static_s / dt)), flow_steps=int(round(p.flow_s / dt)),
        blocked_steps=int(round(p.blocked_s / dt)), close=tuple(close_), tighten=tuple(tighten),
        releases=p.releases, reopen=tuple(reopen),
        flow_thermo=tuple(flow_thermo), arch_zone=arch_zone, window_keep_m=window_keep,
        box_top_floor_m=layout.z_section_top_m + g.headroom_m, box_top_bead_margin_m=d_max,
        flow_chunk_steps=_steps(o.snapshot_interval_s or p.flow_s or dt, dt),
        dt_s=dt, n_beads=n, layout=layout, _mesh_segments=g.mesh_segments,
        cohesion_on=tuple(cohesion_on), settle_finish=tuple(settle_finish), bulk_top_m=bulk_top, settle_ceiling_m=settle_ceiling,
        settle_top_velocity_m_s=min(SURFACE_SPEED_FACTOR * p.settle_velocity_m_s, MAX_SURFACE_SPEED_M_S))


def check_column_fits(cfg: "SectionConfig", table: str, params, written=(),
                      what: str = "column") -> None:
    """Cross-checks of a binned-column extension (``params``, parsed from ``[table]``) against
    the section, before any run starts; the application calls it with its own tables (dem
    names none). Reads, where ``params`` has them:

    - ``bin_width_m`` at most the column: the column must hold at least one bin;
    - ``sample_interval_s``, when the user's file sets it (``written``: the keys the file
      writes in ``[table]``; a round trip through ``to_mapping`` writes every key), at most
      the run's static + flow + blocked time when that is > 0: a longer interval records
      nothing after the start (a default is left to short test runs);
    - every ``probe_depths_m`` / ``slice_depths_m`` inside the column, [0, L].

    The column runs from the section top down to the cone top, or to the aperture (z = 0)
    with ``column_bottom = "aperture"``; L from dem's layout.
    """
    layout = section_layout(cfg)
    bottom = 0.0 if getattr(params, "column_bottom", None) == "aperture" else layout.z_cone_top_m
    length = float(layout.z_section_top_m - bottom)
    width = getattr(params, "bin_width_m", None)
    if isinstance(width, (int, float)) and width > length:
        raise ParameterError(f"{table}.bin_width_m", width,
                             f"<= the {what}, {length:.6g} m (section top to its bottom)",
                             f"is wider than the {what}")
    p = cfg.protocol
    run_s = p.after_settle_s
    interval = getattr(params, "sample_interval_s", None)
    if ("sample_interval_s" in written and isinstance(interval, (int, float)) and run_s > 0
            and interval > run_s):
        raise ParameterError(f"{table}.sample_interval_s", interval,
                             f"<= the run after settling, static_s + releases × (flow_s + blocked_s) = {run_s:g} s",
                             "is longer than the run")
    for key in ("probe_depths_m", "slice_depths_m"):
        depths = getattr(params, key, None) or ()
        for d in depths:
            if not 0.0 <= d <= length:
                raise ParameterError(f"{table}.{key}", list(depths),
                                     f"depths in [0, {length:.6g}] m (below the section top, above "
                                     "the column's bottom)",
                                     f"has {d:g} m outside the {what}")
