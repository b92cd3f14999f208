"""A Python function called by LIGGGHTS inside a ``run``, every time step, through ``fix external``.

Why: a hook refreshed every step (the air coupling at N = 1) driven as ``run 1`` calls pays
LIGGGHTS' per-``run`` overhead every step (setup, thermo at both ends; ≈ 0.2 ms, a few % of a
dense section's step; LIGGGHTS-NOTES). ``fix external pf/callback`` calls a function pointer
from the fix's ``post_force`` on every step of one long ``run``, so no per-step ``run`` is
needed.

The classic C API of ``libliggghts.so.3`` has no way to hand that function pointer to the fix
(LIGGGHTS-NOTES: "no fix-external callback is reachable from C"): ``FixExternal::set_callback``
is a C++ member function of an object the C API never returns. :func:`load_shim` therefore
compiles, once per machine, a five-line C++ shim against the headers of Debian's
``libliggghts-dev`` (``/usr/include/liggghts``) that finds the fix by id and calls
``set_callback``; the shared object is cached (:func:`native_cache_dir`) under a name made from
a hash of its source and of the LIGGGHTS library it links. Without a C++ compiler or the
headers, :func:`load_shim` returns None (with the reason in :func:`shim_error`) and dem drives
its hooks with ``run N`` chunks, as before: slower, same physics.

What the fix does with its own force array: ``pf/callback Ncall Napply`` adds ``fexternal`` to
every bead's force every Napply steps. granpipe's forces go through their own fixes (the air
coupling's ``couple/cfd/force/implicit``), so dem asks for Napply = 10⁹ (the sweep would cost
≈ 1 % of a dense step for nothing), and the trampoline (:class:`dem.engine.Engine`) keeps
``fexternal`` at zero anyway: it zeroes the array whenever LIGGGHTS reallocates it (the array
is created uninitialised and grows with the atom arrays; rows migrating between ranks carry
their zeros with them).

When LIGGGHTS calls it: from ``post_force`` of every step (after the pair forces, before the
second velocity half-step: positions at the step's end time t, velocities at t − dt/2), and once more in the
setup of every ``run`` (same step number again: dem's dispatcher skips a step it has seen).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

__all__ = ["CALLBACK_TYPE", "load_shim", "shim_error", "native_cache_dir", "SHIM_SOURCE"]

#: ``FixExternal::FnPtr``: (caller pointer, bigint step, int nlocal, tagint *ids, double **x,
#: double **fexternal); LAMMPS_SMALLBIG: bigint = int64, tagint = int.
CALLBACK_TYPE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int,
                                 ctypes.POINTER(ctypes.c_int),
                                 ctypes.POINTER(ctypes.POINTER(ctypes.c_double)),
                                 ctypes.POINTER(ctypes.POINTER(ctypes.c_double)))

SHIM_SOURCE = r"""
// granpipe: hand a function pointer to LIGGGHTS' fix external (dem/callback.py).
#include <cstring>
#include "lammps.h"
#include "modify.h"
#include "fix.h"
#include "fix_external.h"
using namespace LAMMPS_NS;
extern "C" int granpipe_set_external_callback(void *handle, const char *fix_id, void *fn,
                                              void *caller) {
  LAMMPS *lmp = static_cast<LAMMPS *>(handle);
  int ifix = lmp->modify->find_fix(fix_id);
  if (ifix < 0) return -1;                                  // no fix with that id
  Fix *fix = lmp->modify->fix[ifix];
  if (std::strcmp(fix->style, "external") != 0) return -2;  // not a fix external
  static_cast<FixExternal *>(fix)->set_callback(
      reinterpret_cast<FixExternal::FnPtr>(fn), caller);
  return 0;
}
"""

_LIGGGHTS_INCLUDE = os.environ.get("GRANPIPE_LIGGGHTS_INCLUDE", "/usr/include/liggghts")
_state: dict = {}


def native_cache_dir() -> Path:
    """Where compiled helpers live: ``$GRANPIPE_NATIVE_CACHE``, else ``~/.cache/granpipe/native``."""
    env = os.environ.get("GRANPIPE_NATIVE_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "granpipe" / "native"


def _mpi_include_dirs() -> list[str]:
    # LIGGGHTS' lammps.h includes mpi.h (Debian links Open MPI); only its C types are needed
    for cmd in (["mpicxx", "--showme:incdirs"], ["mpicc", "--showme:incdirs"]):
        try:
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.SubprocessError):
            continue
        if out.returncode == 0 and out.stdout.split():
            return out.stdout.split()
    return [str(p.parent) for p in Path("/usr/lib").glob("*/openmpi/include/mpi.h")]


def _library_path(lib) -> str:
    """Real path of the loaded LIGGGHTS library (the shim must link this very file)."""
    name = getattr(lib, "_name", None) or "libliggghts.so.3"
    with open("/proc/self/maps") as fh:
        for line in fh:
            if Path(name).name.split(".so")[0] in line and ".so" in line:
                return line.split()[-1]
    return name


def _build(target: Path, library_path: str) -> None:
    compiler = shutil.which(os.environ.get("CXX", "g++")) or shutil.which("c++")
    if compiler is None:
        raise RuntimeError("no C++ compiler (g++) on PATH")
    if not (Path(_LIGGGHTS_INCLUDE) / "fix_external.h").exists():
        raise RuntimeError(f"LIGGGHTS headers not found in {_LIGGGHTS_INCLUDE} "
                           "(Debian package libliggghts-dev; or set GRANPIPE_LIGGGHTS_INCLUDE)")
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        src = Path(tmp) / "shim.cpp"
        src.write_text(SHIM_SOURCE)
        out = Path(tmp) / target.name
        cmd = [compiler, "-O2", "-shared", "-fPIC", "-DOMPI_SKIP_MPICXX", "-DMPICH_SKIP_MPICXX",
               f"-I{_LIGGGHTS_INCLUDE}"] + [f"-I{d}" for d in _mpi_include_dirs()] + [
               str(src), "-o", str(out), library_path]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
        os.replace(out, target)       # atomic: a concurrent builder ends with the same file


def load_shim(lib):
    """The shim's ``granpipe_set_external_callback`` for the loaded LIGGGHTS ``lib`` (a ctypes
    CDLL), building it on first use; None if it cannot be built (see :func:`shim_error`)."""
    if "fn" in _state:
        return _state["fn"]
    fn = None
    try:
        library_path = _library_path(lib)
        st = os.stat(library_path)
        key = hashlib.sha1(f"{SHIM_SOURCE}|{os.path.realpath(library_path)}|{st.st_size}|"
                           f"{st.st_mtime_ns}".encode()).hexdigest()[:16]
        target = native_cache_dir() / f"liggghts_callback_{key}.so"
        if not target.exists():
            _build(target, library_path)
        shim = ctypes.CDLL(str(target), mode=ctypes.RTLD_GLOBAL)
        fn = shim.granpipe_set_external_callback
        fn.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_void_p, ctypes.c_void_p]
        fn.restype = ctypes.c_int
        _state["error"] = None
    except Exception as err:        # any failure means: no in-run callbacks, run in chunks
        _state["error"] = f"{type(err).__name__}: {err}"
    _state["fn"] = fn
    return fn


def shim_error() -> str | None:
    """Why :func:`load_shim` returned None (None if it did not, or was not called)."""
    return _state.get("error")
