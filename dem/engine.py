"""The small LIGGGHTS engine object that dem/ and coupling/ drive (upper layer of STYLE.md).

:class:`Engine` wraps one :class:`dem.library.Library` instance with what a run loop needs:
``command``/``commands``, ``run(n_steps)`` with automatic ``pre yes`` after any fix change
(LIGGGHTS-NOTES: with ``pre no`` after a fix change a run silently does nothing), the clock,
and zero-copy numpy views of the per-atom arrays of the **local** atoms of this rank.

Views alias LIGGGHTS memory. They are fetched again by every accessor call, and must be
re-fetched after every ``run``: the arrays move when they grow, and atoms are re-ordered
whenever LIGGGHTS sorts them — ``ids()`` is the only stable key (index by it, not by row).

Units are LIGGGHTS ``units si``: m, s, kg, N. Axis convention: see :mod:`dem.geometry`
(z up, gravity −z, outlet at the bottom).

In-run callbacks: a ``fix ID group external pf/callback N Napply`` issued through :meth:`Engine.command`
is wired at once to this engine's trampoline (:mod:`dem.callback` builds the shim that makes
that possible), which calls :attr:`Engine.on_step` ``(step)`` from inside the ``run`` — every N
steps, plus once in each run's setup — and keeps the fix's own force array at zero. An
exception raised there cannot cross LIGGGHTS' C++ frames: the trampoline stores it, ignores
the remaining calls of that ``run``, and :meth:`Engine.run` raises it when the run returns.
:meth:`Engine.step_callbacks_available` says whether the shim could be built.

Engine failures: an invalid command or a lost atom makes LIGGGHTS call ``exit(1)`` (or
``MPI_Abort``, or crash): the process dies. Use :mod:`dem.worker` to run an engine in a child
process whenever the caller must survive that; ``Engine`` itself only records the log path so
the worker can read the ERROR line and tail.
"""
from __future__ import annotations

import ctypes
import os
from pathlib import Path

import numpy as np

from dem.library import LIBRARY_NAME, Library

__all__ = ["Engine"]

# First words of commands after which the next run must set up again (`pre yes`).
_SETUP_CHANGING = frozenset({
    "fix", "unfix", "compute", "uncompute", "pair_style", "pair_coeff", "timestep",
    "neighbor", "neigh_modify", "region", "group", "variable", "create_atoms",
    "delete_atoms", "read_restart", "read_data", "set", "velocity", "dump", "undump",
    "displace_atoms", "change_box", "communicate", "atom_modify", "thermo_style",
    "thermo_modify", "processors",
})


class Engine:
    """One LIGGGHTS instance with per-atom views and a run method.

    Parameters
    ----------
    log_path : path
        LIGGGHTS log file (``-log``). Always a real file: its tail carries error messages.
    screen_path : path or None
        Screen output file (``-screen``); default: ``screen.txt`` next to the log. Not
        ``none`` (segfaults some commands, LIGGGHTS-NOTES).
    comm : mpi4py.MPI.Comm or None
        Communicator for ``lammps_open``; None → ``lammps_open_no_mpi``.
    library : str
        Shared library to load.

    Notes
    -----
    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, log_path, screen_path=None, comm=None, library: str = LIBRARY_NAME):
        self.log_path = Path(log_path)
        self.screen_path = Path(screen_path) if screen_path else self.log_path.with_name("screen.txt")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.comm = comm
        self.lib = Library(["-log", os.fspath(self.log_path), "-screen", os.fspath(self.screen_path),
                            "-echo", "log"], comm=comm, library=library)
        self._needs_setup = True          # the first run always needs `pre yes`
        self.history: list[str] = []      # every command issued, in order (for decks/debugging)
        self.on_step = None               # callable(step) called inside runs (module docstring)
        self._callback_error = None       # exception raised inside the last run's callbacks
        self._trampoline = None           # the ctypes function LIGGGHTS calls (kept alive here)
        self._zeroed_external = (None, 0)  # (fexternal row-0 address, rows zeroed)

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Destroy the LIGGGHTS instance (``lammps_close``)."""
        self.lib.close()

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ input
    def command(self, line: str) -> None:
        """Issue one LIGGGHTS command (``lammps_command``). Marks setup dirty if it changes fixes."""
        line = line.strip()
        if not line or line.startswith("#"):
            return
        self.history.append(line)
        words = line.split()
        if words[0] in _SETUP_CHANGING:
            self._needs_setup = True
        self.lib.command(line)
        if words[0] == "fix" and len(words) > 4 and words[3] == "external" and words[4] == "pf/callback":
            self._wire_callback(words[1])

    # ------------------------------------------------------------------ in-run callbacks
    def step_callbacks_available(self) -> bool:
        """Whether ``fix external pf/callback`` can call back into Python (:mod:`dem.callback`)."""
        from dem.callback import load_shim

        return load_shim(self.lib._lib) is not None

    def _wire_callback(self, fix_id: str) -> None:
        from dem.callback import CALLBACK_TYPE, load_shim, shim_error

        setter = load_shim(self.lib._lib)
        if setter is None:
            # the fix now exists without a callback: LIGGGHTS would stop at the next run
            raise RuntimeError(f"fix {fix_id} external pf/callback needs the callback shim: {shim_error()}")
        if self._trampoline is None:
            self._trampoline = CALLBACK_TYPE(self._callback)
        rc = setter(self.lib.handle, fix_id.encode(), ctypes.cast(self._trampoline, ctypes.c_void_p), None)
        if rc != 0:
            raise RuntimeError(f"fix {fix_id}: setting its callback failed (code {rc})")

    def _callback(self, caller, step, nlocal, ids, x, fexternal) -> None:
        # called by LIGGGHTS from post_force: nothing may propagate out of here
        try:
            if nlocal > 0:
                # zero fexternal when LIGGGHTS has (re)allocated it; rows of atoms that
                # migrate in from another rank arrive with that rank's zeros
                row0 = ctypes.addressof(fexternal[0].contents)
                if row0 != self._zeroed_external[0] or nlocal > self._zeroed_external[1]:
                    np.ctypeslib.as_array(fexternal[0], shape=(nlocal, 3))[:] = 0.0
                    self._zeroed_external = (row0, nlocal)
            if self._callback_error is None and self.on_step is not None:
                self.on_step(int(step))
        except BaseException as err:    # noqa: BLE001 — re-raised by run()
            if self._callback_error is None:
                self._callback_error = err

    def commands(self, lines) -> None:
        """Issue several commands in order (each via ``lammps_command``)."""
        for line in lines:
            self.command(line)

    def run(self, n_steps: int, pre: bool | None = None, post: bool = False) -> None:
        """Advance ``n_steps`` DEM steps (``run N pre yes|no post yes|no``).

        Parameters
        ----------
        n_steps : int
            Number of time steps (≥ 1; 0 performs a setup only).
        pre : bool or None
            ``None`` (default): ``pre yes`` only if a setup-changing command was issued since
            the last run. ``False`` is overridden to ``yes`` in that case, because LIGGGHTS
            silently skips the run otherwise.
        post : bool
            Print LIGGGHTS' timing summary at the end of the run.
        """
        n_steps = int(n_steps)
        if n_steps < 0:
            raise ValueError(f"n_steps must be >= 0, got {n_steps}")
        do_pre = self._needs_setup or bool(pre)
        self.lib.command(f"run {n_steps} pre {'yes' if do_pre else 'no'} post {'yes' if post else 'no'}")
        self._needs_setup = False
        if self._callback_error is not None:
            err, self._callback_error = self._callback_error, None
            raise err

    # ------------------------------------------------------------------ globals
    @property
    def natoms(self) -> int:
        """Total number of atoms on all ranks."""
        return self.lib.get_natoms()

    @property
    def nlocal(self) -> int:
        """Number of atoms owned by this rank."""
        return int(self.lib.extract_global("nlocal"))

    @property
    def step(self) -> int:
        """Current time-step number (``update->ntimestep``)."""
        return int(self.lib.extract_global("ntimestep"))

    @property
    def dt_s(self) -> float:
        """Current time step, s."""
        return float(self.lib.extract_global("dt"))

    @property
    def time_s(self) -> float:
        """Simulated time, s: ``ntimestep · dt`` (granpipe never changes dt within a run;
        restart files keep ``ntimestep``, so the clock continues across cached packings)."""
        return self.step * self.dt_s

    # ------------------------------------------------------------------ per-atom views
    def positions(self) -> np.ndarray:
        """View (nlocal, 3) of positions x, m. Writable; re-fetch after every run."""
        return self.lib.extract_atom("x")

    def velocities(self) -> np.ndarray:
        """View (nlocal, 3) of velocities v, m/s."""
        return self.lib.extract_atom("v")

    def forces(self) -> np.ndarray:
        """View (nlocal, 3) of forces f, N (those of the last force evaluation)."""
        return self.lib.extract_atom("f")

    def omegas(self) -> np.ndarray:
        """View (nlocal, 3) of angular velocities, rad/s."""
        return self.lib.extract_atom("omega")

    def radii(self) -> np.ndarray:
        """View (nlocal,) of radii, m."""
        return self.lib.extract_atom("radius")

    def masses(self) -> np.ndarray:
        """View (nlocal,) of per-atom masses (rmass), kg."""
        return self.lib.extract_atom("rmass")

    def ids(self) -> np.ndarray:
        """View (nlocal,) of atom ids (int32): the stable key across sorting."""
        return self.lib.extract_atom("id")

    def types(self) -> np.ndarray:
        """View (nlocal,) of atom types (int32)."""
        return self.lib.extract_atom("type")

    def images(self) -> np.ndarray:
        """Periodic image counts (nlocal, 3) decoded from LIGGGHTS' packed ``image`` flags (a copy).

        LAMMPS_SMALLBIG packs 10 bits per axis with offset 512 (IMGMAX).
        """
        packed = self.lib.extract_atom("image").astype(np.int64)
        out = np.empty((packed.size, 3), dtype=np.int64)
        out[:, 0] = (packed & 1023) - 512
        out[:, 1] = ((packed >> 10) & 1023) - 512
        out[:, 2] = (packed >> 20) - 512
        return out

    def extract_fix_peratom(self, fix_id: str) -> np.ndarray:
        """Writable view (nlocal,) of the per-atom vector of ``fix property/atom`` ``fix_id``.

        A value written takes effect at the next force evaluation (e.g. through
        ``fix addforce`` with an atom-style variable ``f_ID``).
        """
        return self.lib.extract_fix_peratom_vector(fix_id)

    def extract_fix_peratom_array(self, fix_id: str, ncol: int) -> np.ndarray:
        """Writable view (nlocal, ncol) of a vector-style ``fix property/atom`` field (e.g. the
        ``dragforce`` and ``uf`` fields of ``fix couple/cfd/force/implicit``)."""
        return self.lib.extract_fix_peratom_array(fix_id, ncol)

    def compute_peratom(self, compute_id: str, ncol: int) -> np.ndarray:
        """View (nlocal, ncol) of a per-atom array compute (e.g. ``stress/atom``, ncol = 6).

        LAMMPS evaluates it on the current step if invoked there; issue ``run 0`` first otherwise.
        """
        return self.lib.extract_compute_peratom_array(compute_id, ncol)

    def fix_vector(self, fix_id: str, index: int) -> float:
        """Element ``index`` of a fix's global vector (e.g. total force on a stress mesh)."""
        return self.lib.extract_fix_vector_element(fix_id, index)

    def variable(self, name: str) -> float:
        """Value of an equal-style variable."""
        return self.lib.extract_variable_equal(name)

    # ------------------------------------------------------------------ reductions across ranks
    def allreduce_sum(self, value):
        """Sum a scalar or array over ranks (identity without a communicator)."""
        if self.comm is None:
            return value
        from mpi4py import MPI
        if np.isscalar(value):
            return self.comm.allreduce(value, op=MPI.SUM)
        arr = np.ascontiguousarray(value)
        out = np.empty_like(arr)
        self.comm.Allreduce(arr, out, op=MPI.SUM)
        return out

    def kinetic_energy_j(self) -> float:
        """Translational kinetic energy of all atoms, J (reduced over ranks)."""
        v = self.velocities()
        m = self.masses()
        return float(self.allreduce_sum(0.5 * float(np.dot(m, np.einsum("ij,ij->i", v, v)))))
