"""Thin ctypes layer over ``libliggghts.so.3`` (LIGGGHTS 3.8.0, classic LAMMPS C API).

This is the lowest of the two layers of shared/STYLE.md: it declares every C signature in
one block (:data:`_SIGNATURES`), encodes strings once, and maps raw pointers onto numpy
arrays without copying. It knows nothing about granular physics; :mod:`dem.engine` sits on
top of it.

What the C library does on errors (measured, shared/LIGGGHTS-NOTES.md): an input error or a
lost atom calls ``Error::all`` → ``MPI_Finalize`` + ``exit(1)``; some paths call
``MPI_Abort``; a bad pointer segfaults. None of these can be caught in-process — there is no
exceptions mode in 3.8.0 — so this layer does not pretend to: :mod:`dem.worker` runs the
engine in a child process and turns those deaths into :class:`dem.worker.EngineError`.
What *can* be checked here is checked: a NULL handle after ``lammps_open`` and NULL
pointers from the ``extract`` functions raise :class:`LibraryError`.

Type sizes: the Debian build uses LAMMPS_SMALLBIG, so ``tagint`` (atom ids) and ``int``
(types, nlocal) are 32-bit and ``bigint`` (natoms, ntimestep) is 64-bit.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

import numpy as np

__all__ = ["LibraryError", "Library", "LIBRARY_NAME"]

#: Shared library loaded by default; override with $GRANPIPE_LIGGGHTS_LIB.
LIBRARY_NAME = os.environ.get("GRANPIPE_LIGGGHTS_LIB", "libliggghts.so.3")

_vp = ctypes.c_void_p
_cp = ctypes.c_char_p
_int = ctypes.c_int

# Every C function used, with (argtypes, restype): the one place signatures live.
# MPI_Comm is a pointer in Open MPI (the MPI Debian's LIGGGHTS links), hence c_void_p.
_SIGNATURES = {
    "lammps_open": ([_int, ctypes.POINTER(_cp), _vp, ctypes.POINTER(_vp)], None),
    "lammps_open_no_mpi": ([_int, ctypes.POINTER(_cp), ctypes.POINTER(_vp)], None),
    "lammps_close": ([_vp], None),
    "lammps_file": ([_vp, _cp], None),
    "lammps_command": ([_vp, _cp], _cp),
    "lammps_free": ([_vp], None),
    "lammps_extract_global": ([_vp, _cp], _vp),
    "lammps_extract_atom": ([_vp, _cp], _vp),
    "lammps_extract_compute": ([_vp, _cp, _int, _int], _vp),
    "lammps_extract_fix": ([_vp, _cp, _int, _int, _int, _int], _vp),
    "lammps_extract_variable": ([_vp, _cp, _cp], _vp),
    "lammps_get_natoms": ([_vp], _int),
}

# Per-atom arrays this layer knows how to view: name → (C element type, columns, is double**).
_ATOM_ARRAYS = {
    "x": (ctypes.c_double, 3, True),
    "v": (ctypes.c_double, 3, True),
    "f": (ctypes.c_double, 3, True),
    "omega": (ctypes.c_double, 3, True),
    "radius": (ctypes.c_double, 1, False),
    "rmass": (ctypes.c_double, 1, False),
    "id": (ctypes.c_int, 1, False),
    "type": (ctypes.c_int, 1, False),
    "mask": (ctypes.c_int, 1, False),
    "image": (ctypes.c_int, 1, False),   # imageint = int (LAMMPS_SMALLBIG), packed 10 bits/axis
}

# Global scalars: name → C type (LAMMPS_SMALLBIG).
_GLOBALS = {
    "dt": ctypes.c_double,
    "atime": ctypes.c_double,
    "ntimestep": ctypes.c_int64,
    "natoms": ctypes.c_int64,
    "nlocal": ctypes.c_int,
    "nghost": ctypes.c_int,
}


class LibraryError(RuntimeError):
    """A failure the ctypes layer can detect (NULL handle or pointer, closed handle)."""


def _load(name: str) -> ctypes.CDLL:
    # RTLD_GLOBAL: LIGGGHTS and its MPI library must share symbols with mpi4py if present.
    try:
        lib = ctypes.CDLL(name, mode=ctypes.RTLD_GLOBAL)
    except OSError as err:
        found = ctypes.util.find_library("liggghts")
        if found is None:
            raise LibraryError(f"cannot load LIGGGHTS library {name!r}: {err}") from err
        lib = ctypes.CDLL(found, mode=ctypes.RTLD_GLOBAL)
    for fname, (argtypes, restype) in _SIGNATURES.items():
        func = getattr(lib, fname)
        func.argtypes = argtypes
        func.restype = restype
    return lib


class Library:
    """One LIGGGHTS instance behind the C API.

    Parameters
    ----------
    args : list of str
        Command-line arguments (without the program name), e.g.
        ``["-log", "log.liggghts", "-screen", "screen.txt"]``. Give real ``-log`` and
        ``-screen`` paths: ``none`` makes some commands segfault (LIGGGHTS-NOTES).
    comm : mpi4py.MPI.Comm or None
        Communicator to run on (``lammps_open``); ``None`` uses ``lammps_open_no_mpi``
        (MPI_COMM_WORLD, initialised as a singleton if needed).
    library : str
        Shared library name or path.
    """

    def __init__(self, args: list[str] | None = None, comm=None, library: str = LIBRARY_NAME):
        self._lib = _load(library)
        self.comm = comm
        argv_list = [b"liggghts"] + [str(a).encode() for a in (args or [])]
        # Keep the argv buffer alive as long as the instance: LAMMPS stores pointers into it.
        self._argv = (_cp * len(argv_list))(*argv_list)
        handle = _vp()
        if comm is None:
            self._lib.lammps_open_no_mpi(len(argv_list), self._argv, ctypes.byref(handle))
        else:
            from mpi4py import MPI  # optional dependency, only for communicator runs
            comm_ptr = _vp.from_address(MPI._addressof(comm)).value
            self._lib.lammps_open(len(argv_list), self._argv, comm_ptr, ctypes.byref(handle))
        if not handle.value:
            raise LibraryError("lammps_open returned a NULL handle")
        self._handle = handle
        self._views = {}          # (kind, name) → (address, n, view): see _view
        self._global_refs = {}    # name → ctypes view of the global (see extract_global)

    # ---------------------------------------------------------------- lifecycle
    @property
    def handle(self) -> ctypes.c_void_p:
        """The opaque LAMMPS* handle (raises once closed)."""
        if self._handle is None:
            raise LibraryError("LIGGGHTS instance is closed")
        return self._handle

    @property
    def closed(self) -> bool:
        return self._handle is None

    def close(self) -> None:
        """Destroy the instance (``lammps_close``). Safe to call twice."""
        if self._handle is not None:
            self._lib.lammps_close(self._handle)
            self._handle = None
            self._views = {}
            self._global_refs = {}

    def __enter__(self) -> "Library":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- input
    def command(self, line: str) -> None:
        """Execute one input line (``lammps_command``).

        An invalid command makes LIGGGHTS exit the process (see module docstring).
        """
        self._lib.lammps_command(self.handle, line.encode())
        if line.split()[:1] == ["clear"]:
            self._global_refs = {}      # `clear` rebuilds the Atom and Update objects

    def file(self, path: str | os.PathLike) -> None:
        """Execute an input file (``lammps_file``)."""
        self._lib.lammps_file(self.handle, os.fsencode(path))
        self._global_refs = {}          # it may have said `clear`

    # ---------------------------------------------------------------- globals
    def extract_global(self, name: str):
        """A global scalar (``lammps_extract_global``): dt, atime, ntimestep, natoms, nlocal, nghost."""
        ref = self._global_refs.get(name)
        if ref is None:
            # the pointer is to a member of LAMMPS' Atom or Update object (&atom->nlocal, …),
            # which live until `clear`: a ctypes view of it is read for ≈ 0.1 µs, where the
            # C call costs several (the air coupling reads nlocal seven times per refresh)
            ctype = _GLOBALS.get(name)
            if ctype is None:
                raise LibraryError(f"unknown global {name!r}; known: {sorted(_GLOBALS)}")
            ptr = self._lib.lammps_extract_global(self.handle, name.encode())
            if not ptr:
                raise LibraryError(f"lammps_extract_global({name!r}) returned NULL")
            ref = self._global_refs[name] = ctype.from_address(ptr)
        return ref.value

    def get_natoms(self) -> int:
        """Total number of atoms on all ranks (``lammps_get_natoms``; 64-bit via extract_global)."""
        return int(self.extract_global("natoms"))

    # ---------------------------------------------------------------- per-atom views
    def extract_atom(self, name: str, nlocal: int | None = None) -> np.ndarray:
        """Zero-copy numpy view of a per-atom array of the local atoms (``lammps_extract_atom``).

        The view aliases LIGGGHTS memory: valid until the arrays are reallocated (atoms
        inserted) — re-fetch after every run. Shape (nlocal, 3) for x/v/f/omega, (nlocal,)
        otherwise.
        """
        spec = _ATOM_ARRAYS.get(name)
        if spec is None:
            raise LibraryError(f"unknown per-atom array {name!r}; known: {sorted(_ATOM_ARRAYS)}")
        ctype, ncol, is_2d = spec
        n = int(self.extract_global("nlocal")) if nlocal is None else int(nlocal)
        ptr = self._lib.lammps_extract_atom(self.handle, name.encode())
        if not ptr:
            raise LibraryError(f"lammps_extract_atom({name!r}) returned NULL")
        if n == 0:
            return np.empty((0, ncol) if is_2d else (0,), dtype=np.dtype(ctype))
        # double** whose rows are one contiguous block (LAMMPS memory->create): view row 0
        data = ctypes.c_void_p.from_address(ptr).value if is_2d else ptr
        return self._view(("atom", name), data, n, ncol if is_2d else 0, ctype)

    def _view(self, key, address: int, n: int, ncol: int, ctype) -> np.ndarray:
        """numpy view (n, ncol) (ncol 0: (n,)) of the LIGGGHTS memory at ``address``, reused
        while the address and n are unchanged: building one costs ≈ 5 µs, a few % of a
        30k-bead air refresh that fetches seven of them (the memory at an unchanged address is
        the same array, or its reallocation, of the same length)."""
        cached = self._views.get(key)
        if cached is not None and cached[0] == address and cached[1] == n:
            return cached[2]
        shape = (n, ncol) if ncol else (n,)
        view = np.ctypeslib.as_array(ctypes.cast(address, ctypes.POINTER(ctype)), shape=shape)
        self._views[key] = (address, n, view)
        return view

    def extract_fix_peratom_vector(self, fix_id: str, nlocal: int | None = None) -> np.ndarray:
        """Writable view of a ``fix property/atom`` per-atom vector
        (``lammps_extract_fix(h, id, 1, 1, 0, 0)``), shape (nlocal,)."""
        n = int(self.extract_global("nlocal")) if nlocal is None else int(nlocal)
        ptr = self._lib.lammps_extract_fix(self.handle, fix_id.encode(), 1, 1, 0, 0)
        if not ptr:
            raise LibraryError(f"lammps_extract_fix({fix_id!r}, per-atom vector) returned NULL")
        if n == 0:
            return np.empty(0)
        return self._view(("fix", fix_id), ptr, n, 0, ctypes.c_double)

    def extract_fix_peratom_array(self, fix_id: str, ncol: int, nlocal: int | None = None) -> np.ndarray:
        """Writable view (nlocal, ncol) of a ``fix property/atom`` per-atom vector-style field
        (``lammps_extract_fix(h, id, 1, 2, 0, 0)``; LAMMPS stores 2D per-atom arrays
        contiguously, so the first row pointer spans them all)."""
        ptr = self._lib.lammps_extract_fix(self.handle, fix_id.encode(), 1, 2, 0, 0)
        return self._peratom_rows(ptr, f"lammps_extract_fix({fix_id!r}, per-atom array)", ncol, nlocal,
                                  key=("fix", fix_id))

    def extract_compute_scalar(self, compute_id: str) -> float:
        """Global scalar of a compute (``lammps_extract_compute(h, id, 0, 0)``).

        LAMMPS evaluates the compute on the current step if it has not been invoked yet.
        """
        ptr = self._lib.lammps_extract_compute(self.handle, compute_id.encode(), 0, 0)
        if not ptr:
            raise LibraryError(f"lammps_extract_compute({compute_id!r}, scalar) returned NULL")
        return ctypes.c_double.from_address(ptr).value

    def extract_compute_peratom_array(self, compute_id: str, ncol: int, nlocal: int | None = None) -> np.ndarray:
        """View (nlocal, ncol) of a per-atom array compute (``lammps_extract_compute(h, id, 1, 2)``)."""
        ptr = self._lib.lammps_extract_compute(self.handle, compute_id.encode(), 1, 2)
        return self._peratom_rows(ptr, f"lammps_extract_compute({compute_id!r}, per-atom array)",
                                  ncol, nlocal, key=("compute", compute_id))

    def _peratom_rows(self, ptr, what: str, ncol: int, nlocal: int | None, key) -> np.ndarray:
        """(nlocal, ncol) view of a LAMMPS ``double **`` per-atom array (contiguous rows)."""
        if not ptr:
            raise LibraryError(f"{what} returned NULL")
        n = int(self.extract_global("nlocal")) if nlocal is None else int(nlocal)
        if n == 0:
            return np.empty((0, ncol))
        row0 = ctypes.c_void_p.from_address(ptr).value
        return self._view(key + (ncol,), row0, n, ncol, ctypes.c_double)

    def extract_fix_scalar(self, fix_id: str) -> float:
        """Global scalar of a fix (``lammps_extract_fix(h, id, 0, 0, 0, 0)``; value copied, freed)."""
        ptr = self._lib.lammps_extract_fix(self.handle, fix_id.encode(), 0, 0, 0, 0)
        if not ptr:
            raise LibraryError(f"lammps_extract_fix({fix_id!r}, scalar) returned NULL")
        value = ctypes.c_double.from_address(ptr).value
        self._lib.lammps_free(ptr)
        return value

    def extract_fix_vector_element(self, fix_id: str, index: int) -> float:
        """Element ``index`` of a fix's global vector (``lammps_extract_fix(h, id, 0, 1, i, 0)``)."""
        ptr = self._lib.lammps_extract_fix(self.handle, fix_id.encode(), 0, 1, int(index), 0)
        if not ptr:
            raise LibraryError(f"lammps_extract_fix({fix_id!r}, vector[{index}]) returned NULL")
        value = ctypes.c_double.from_address(ptr).value
        self._lib.lammps_free(ptr)
        return value

    def extract_variable_equal(self, name: str) -> float:
        """Value of an equal-style variable (``lammps_extract_variable``; copied, then freed)."""
        ptr = self._lib.lammps_extract_variable(self.handle, name.encode(), None)
        if not ptr:
            raise LibraryError(f"lammps_extract_variable({name!r}) returned NULL")
        value = ctypes.c_double.from_address(ptr).value
        self._lib.lammps_free(ptr)
        return value
