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
is wired at once to a gate of the shim (:mod:`dem.callback` builds it) that calls
:attr:`Engine.on_step` ``(step)`` from inside the ``run`` — on the steps
:meth:`Engine.set_step_schedule` selects (default every step; once more in a run's setup) —
and keeps the fix's own force array at zero. An exception raised there cannot cross
LIGGGHTS' C++ frames: the trampoline stores it, ignores the remaining calls of that ``run``,
and :meth:`Engine.run` raises it when the run returns. :meth:`Engine.bind_linear_force` turns
such a fix into a compiled per-bead force a e_z − b v instead (the air coupling's force).
:meth:`Engine.step_callbacks_available` says whether the shim could be built.

Engine failures: an invalid command or a lost atom makes LIGGGHTS call ``exit(1)`` (or
``MPI_Abort``, or crash): the process dies. Use :mod:`dem.worker` to run an engine in a child
process whenever the caller must survive that; ``Engine`` itself only records the log path so
the worker can read the ERROR line and tail.
"""
from __future__ import annotations

import ctypes
import os
import time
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


class RunTimeout(RuntimeError):
    """An in-process run went past its wall-time limit (``Engine.deadline``)."""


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
        self._gates = {}                  # fix id → the shim's gate state (dem/callback.py)
        self._linear_forces = {}          # fix id → the shim's linear-force state
        self.deadline = None              # time.monotonic() after which run() raises RunTimeout

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Destroy the LIGGGHTS instance (``lammps_close``), then the native callbacks' states
        (the fixes that call them are gone by then)."""
        self.lib.close()
        if self._gates or self._linear_forces:
            from dem.callback import load_shim

            shim = load_shim(self.lib._lib)
            for state in [*self._gates.values(), *self._linear_forces.values()]:
                shim.granpipe_release(state)
            self._gates, self._linear_forces = {}, {}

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
        """Whether ``fix external pf/callback`` can call back into Python, and
        :meth:`bind_linear_force` can be used (:mod:`dem.callback`)."""
        from dem.callback import load_shim

        return load_shim(self.lib._lib) is not None

    def _shim(self, what: str):
        from dem.callback import load_shim, shim_error

        shim = load_shim(self.lib._lib)
        if shim is None:
            raise RuntimeError(f"{what} needs the callback shim: {shim_error()}")
        return shim

    def _bound(self, rc: int, what: str, state) -> int:
        from dem.callback import SHIM_ERRORS

        if rc != 0:
            raise RuntimeError(f"{what} failed: {SHIM_ERRORS.get(rc, f'code {rc}')}")
        return state.value

    def _wire_callback(self, fix_id: str) -> None:
        from dem.callback import PYTHON_STEP_TYPE

        # the fix now exists without a callback: LIGGGHTS would stop at the next run
        shim = self._shim(f"fix {fix_id} external pf/callback")
        if self._trampoline is None:
            self._trampoline = PYTHON_STEP_TYPE(self._callback)
        state = ctypes.c_void_p()
        rc = shim.granpipe_gate_new(self.lib.handle, fix_id.encode(),
                                    ctypes.cast(self._trampoline, ctypes.c_void_p), ctypes.byref(state))
        self._gates[fix_id] = self._bound(rc, f"fix {fix_id}: setting its callback", state)

    def set_step_schedule(self, every: int, phase: int) -> None:
        """Call :attr:`on_step` only on the steps ``phase + k·every`` (k ≥ 1) from now on;
        ``every`` ≤ 0: on none. Default (a new fix): every step. Skipping in C++ costs nothing,
        a Python call from inside a run ≈ 5 µs."""
        if self._gates:
            shim = self._shim("set_step_schedule")
            for state in self._gates.values():
                shim.granpipe_gate_schedule(state, int(every), int(phase))

    def bind_linear_force(self, fix_id: str, a_field: str, b_field: str,
                          gravity_z_m_s2: float | None = None) -> None:
        """Make ``fix fix_id … external pf/callback 1 N`` add F = a e_z − b v to each bead of its
        group every step, compiled (:mod:`dem.callback`): ``a`` (N, z up) and ``b`` (N·s/m) are
        the per-atom values of the ``fix property/atom`` scalar fields ``a_field`` and
        ``b_field`` (write them through :meth:`extract_fix_peratom`), ``v`` the bead's velocity
        in that step's ``post_force``. With ``gravity_z_m_s2`` (z up, e.g. −9.81) it also adds
        each bead's weight m g_z, as ``fix gravity`` does (unfix that one). The fix no longer
        calls :attr:`on_step`. Bind before the next ``run``; the fields must outlive the fix
        (never ``unfix`` them first)."""
        shim = self._shim(f"fix {fix_id}: a linear force")
        state = ctypes.c_void_p()
        body = gravity_z_m_s2 is not None
        rc = shim.granpipe_linear_force_new(self.lib.handle, fix_id.encode(), a_field.encode(),
                                            b_field.encode(), int(body),
                                            float(gravity_z_m_s2) if body else 0.0,
                                            ctypes.byref(state))
        self._linear_forces[fix_id] = self._bound(rc, f"fix {fix_id}: binding a linear force", state)
        gate = self._gates.pop(fix_id, None)
        if gate is not None:                # the fix no longer calls it
            shim.granpipe_release(gate)

    def enable_linear_force(self, fix_id: str, on: bool) -> None:
        """Switch a bound linear force's a e_z − b v off or on (from the next force evaluation;
        the fields keep their values; a folded-in weight stays on). For comparisons inside one
        run (benchmarks/coupling.py)."""
        self._shim("enable_linear_force").granpipe_linear_force_enable(
            self._linear_forces[fix_id], int(bool(on)))

    def _callback(self, step) -> None:
        # called by LIGGGHTS from post_force through the shim's gate: nothing may propagate out
        try:
            if self._callback_error is None and self.on_step is not None:
                self.on_step(int(step))
        except BaseException as err:    # noqa: BLE001 — re-raised by run()
            if self._callback_error is None:
                self._callback_error = err

    def check_deadline(self) -> None:
        """Raise :class:`RunTimeout` if :attr:`deadline` (``time.monotonic()``) has passed;
        :meth:`run` calls it before each run, drivers that issue ``run`` commands themselves
        call it between them."""
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise RunTimeout(f"the run passed its wall-time limit at step {self.step} (a run "
                             "is called in chunks; the limit is checked before each)")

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
        self.check_deadline()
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
