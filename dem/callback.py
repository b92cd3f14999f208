"""Native callbacks for LIGGGHTS' ``fix external``: Python called inside a ``run``, and a compiled
per-bead linear force, through a small C++ shim compiled against LIGGGHTS' headers.

Why: a hook refreshed every step (the air coupling at N = 1) driven as ``run 1`` calls pays
LIGGGHTS' per-``run`` overhead every step (setup, thermo at both ends; ≈ 0.2 ms, a few % of a
dense section's step; LIGGGHTS-NOTES). ``fix external pf/callback`` calls a function pointer
from the fix's ``post_force`` on every step of one long ``run``, so no per-step ``run`` is
needed.

The classic C API of ``libliggghts.so.3`` has no way to hand that function pointer to the fix
(LIGGGHTS-NOTES: "no fix-external callback is reachable from C"): ``FixExternal::set_callback``
is a C++ member function of an object the C API never returns. :func:`load_shim` therefore
compiles, once per machine, the C++ shim :data:`SHIM_SOURCE` against the headers of Debian's
``libliggghts-dev`` (``/usr/include/liggghts``); the shared object is cached
(:func:`native_cache_dir`) under a name made from a hash of its source and of the LIGGGHTS
library it links. Without a C++ compiler or the headers, :func:`load_shim` returns None (with
the reason in :func:`shim_error`) and dem drives its hooks with ``run N`` chunks and the air
force goes through LIGGGHTS' own ``couple/cfd/force/implicit``: slower, same physics.

The shim binds a ``fix external`` to one of two C++ callbacks:

- a **gate** (:data:`PYTHON_STEP_TYPE`): calls a Python function ``f(step)`` on the steps
  ``phase + k·every`` (k ≥ 1) only, so a hook refreshed every 10 steps costs no Python call on
  the other nine (a ctypes callback is ≈ 5 µs);
- a **linear force**: adds ``F = a e_z − b v`` to every bead of the fix's group every step, with
  ``a`` (N) and ``b`` (N·s/m) read from two ``fix property/atom`` scalar fields (which LIGGGHTS
  carries along when it sorts atoms or moves them between ranks) and ``v`` the bead's current
  velocity. This is what ``couple/cfd/force/implicit`` computes with ``uf = 0``,
  ``Ksl (uf − v) + dragforce`` with ``dragforce = (0, 0, a)``, in the same floating-point
  order, but it reads 2 per-bead fields instead of 7, and it can be switched off and on inside
  a run (the benchmark's same-run comparison). Optionally it also adds the weight m g_z in the
  same loop (then ``fix gravity`` is removed): on this machine one pass over 30k beads' forces
  costs ≈ 1 % of a dense section's step (a C++ loop like ``fix gravity``'s: 78 µs with the
  caches flushed, against a 7.6 ms step; the air force's loop 120 µs), so folding gravity in
  makes the air force cost ≈ 0.5 % instead of ≈ 1.5 % (coupling/hook.py uses it).

What the fix does with its own force array: ``pf/callback Ncall Napply`` adds ``fexternal`` to
every bead's force every Napply steps. granpipe's forces never go through it, so dem asks for
Napply = 10⁹, and both callbacks keep ``fexternal`` at zero anyway: they zero it whenever
LIGGGHTS reallocates it (it is created uninitialised and grows with the atom arrays; rows
migrating between ranks carry their zeros with them).

When LIGGGHTS calls them: from ``post_force`` of every step (after the pair forces, before the
second velocity half-step: positions at the step's end time t, velocities at t − dt/2), in the
order the fixes were defined, and once more in the setup of every ``run`` (same step number
again: dem's dispatcher skips a step it has seen; the force, like every force, is applied again
in the setup's fresh force evaluation).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from continuum.files import atomic_write_text, cache_dir, file_lock

__all__ = ["PYTHON_STEP_TYPE", "SHIM_ERRORS", "load_shim", "shim_error", "native_cache_dir",
           "native_enabled", "NATIVE_ENV",
           "SHIM_SOURCE"]

#: The Python side of a gate: ``f(step)`` with the int64 step number (LAMMPS_SMALLBIG bigint).
PYTHON_STEP_TYPE = ctypes.CFUNCTYPE(None, ctypes.c_int64)

SHIM_SOURCE = r"""
// granpipe: native callbacks for LIGGGHTS' fix external (dem/callback.py).
#include <cstring>
#include "lammps.h"
#include "atom.h"
#include "modify.h"
#include "fix.h"
#include "fix_external.h"
using namespace LAMMPS_NS;

namespace {
struct Bound {                       // state of one fix external's callback
  double *zeroed_row0 = nullptr;     // fexternal row 0 when it was last zeroed
  int zeroed_rows = 0;
  virtual ~Bound() {}
  void keep_fexternal_zero(double **fext, int nlocal) {
    if (nlocal > 0 && (fext[0] != zeroed_row0 || nlocal > zeroed_rows)) {
      std::memset(fext[0], 0, sizeof(double) * 3 * nlocal);
      zeroed_row0 = fext[0];
      zeroed_rows = nlocal;
    }
  }
};
struct Gate : Bound {
  void (*python)(long long) = nullptr;
  long long every = 1, phase = 0;    // every <= 0: never
};
struct LinearForce : Bound {
  LAMMPS *lmp = nullptr;
  Fix *a = nullptr, *b = nullptr;    // fix property/atom scalar fields: a (N), b (N s/m)
  int groupbit = 0, on = 1;
  int body = 0;                      // also add m g_z (gravity folded in: one pass less)
  double g_z = 0.0;                  // m/s^2, z up
};

void gate_step(void *p, bigint step, int nlocal, int *, double **, double **fext) {
  Gate *g = static_cast<Gate *>(p);
  g->keep_fexternal_zero(fext, nlocal);
  if (g->every <= 0) return;
  const long long k = step - g->phase;
  if (k > 0 && k % g->every == 0) g->python(step);
}

template <bool AIR, bool BODY, bool ALL>
void add_linear_force(const LinearForce *s, int nlocal) {
  Atom *atom = s->lmp->atom;
  const double *a = AIR ? s->a->vector_atom : nullptr, *b = AIR ? s->b->vector_atom : nullptr;
  const double *rmass = atom->rmass;
  // per-atom rows are one contiguous block (LAMMPS memory->create): no row pointers to chase
  const double *v = atom->v[0];
  double *f = atom->f[0];
  const int *mask = atom->mask;
  const double g_z = s->g_z;
  for (int i = 0; i < nlocal; i++) {
    if (!ALL && !(mask[i] & s->groupbit)) continue;
    if (AIR) {
      // couple/cfd/force/implicit's order: f += Ksl (uf - v) with uf = 0, then f += dragforce
      const double bi = b[i];
      f[3 * i] += (0.0 - v[3 * i]) * bi;
      f[3 * i + 1] += (0.0 - v[3 * i + 1]) * bi;
      f[3 * i + 2] += (0.0 - v[3 * i + 2]) * bi;
      f[3 * i + 2] += a[i];
    }
    if (BODY) f[3 * i + 2] += rmass[i] * g_z;     // fix gravity's product: m (-g)
  }
}

void linear_force_step(void *p, bigint, int nlocal, int *, double **, double **fext) {
  LinearForce *s = static_cast<LinearForce *>(p);
  s->keep_fexternal_zero(fext, nlocal);
  if (nlocal <= 0) return;
  const bool all = s->groupbit == 1;            // group "all": every atom, no mask to read
  if (s->on && s->body) {
    if (all) add_linear_force<true, true, true>(s, nlocal);
    else add_linear_force<true, true, false>(s, nlocal);
  } else if (s->on) {
    if (all) add_linear_force<true, false, true>(s, nlocal);
    else add_linear_force<true, false, false>(s, nlocal);
  } else if (s->body) {
    if (all) add_linear_force<false, true, true>(s, nlocal);
    else add_linear_force<false, true, false>(s, nlocal);
  }
}

Fix *find_fix(LAMMPS *lmp, const char *id) {
  const int i = lmp->modify->find_fix(id);
  return i < 0 ? nullptr : lmp->modify->fix[i];
}
FixExternal *find_external(LAMMPS *lmp, const char *id, int *rc) {
  Fix *fix = find_fix(lmp, id);
  if (!fix) { *rc = -1; return nullptr; }                               // no such fix
  if (std::strcmp(fix->style, "external") != 0) { *rc = -2; return nullptr; }
  return static_cast<FixExternal *>(fix);
}
}  // namespace

extern "C" int granpipe_gate_new(void *handle, const char *fix_id, void *python, void **out) {
  int rc = 0;
  FixExternal *fix = find_external(static_cast<LAMMPS *>(handle), fix_id, &rc);
  if (!fix) return rc;
  Gate *g = new Gate;
  g->python = reinterpret_cast<void (*)(long long)>(python);
  fix->set_callback(gate_step, g);
  *out = g;
  return 0;
}

extern "C" void granpipe_gate_schedule(void *gate, long long every, long long phase) {
  Gate *g = static_cast<Gate *>(gate);
  g->every = every;
  g->phase = phase;
}

extern "C" int granpipe_linear_force_new(void *handle, const char *fix_id, const char *a_id,
                                         const char *b_id, int body, double g_z, void **out) {
  LAMMPS *lmp = static_cast<LAMMPS *>(handle);
  int rc = 0;
  FixExternal *fix = find_external(lmp, fix_id, &rc);
  if (!fix) return rc;
  Fix *a = find_fix(lmp, a_id), *b = find_fix(lmp, b_id);
  if (!a || !b) return -3;                                                 // no such field
  if (std::strcmp(a->style, "property/atom") != 0 || std::strcmp(b->style, "property/atom") != 0)
    return -4;                                                             // not a field
  if (body && !lmp->atom->rmass) return -5;                                // no per-atom mass
  LinearForce *s = new LinearForce;
  s->lmp = lmp;
  s->a = a;
  s->b = b;
  s->groupbit = fix->groupbit;
  s->body = body;
  s->g_z = g_z;
  fix->set_callback(linear_force_step, s);
  *out = s;
  return 0;
}

extern "C" void granpipe_linear_force_enable(void *state, int on) {
  static_cast<LinearForce *>(state)->on = on;
}

extern "C" void granpipe_release(void *state) { delete static_cast<Bound *>(state); }
"""

#: what each negative return code of the shim's binders means
SHIM_ERRORS = {-1: "no fix with that id", -2: "not a fix external",
               -3: "no fix property/atom with that id", -4: "not a fix property/atom",
               -5: "the atom style has no per-atom mass (rmass)"}

_LIGGGHTS_INCLUDE = os.environ.get("GRANPIPE_LIGGGHTS_INCLUDE", "/usr/include/liggghts")
_state: dict = {}


NATIVE_ENV = "GRANPIPE_NATIVE"     # "0"/"no"/"off"/"false": JIT kernels, implicit force fix


def native_enabled() -> bool:
    """False when ``$GRANPIPE_NATIVE`` is 0/no/off/false: the packages above use no compiled
    helper of their own (coupling: JIT kernels, LIGGGHTS' implicit force fix). The callback
    shim's in-run gate is governed by ``GRANPIPE_IN_RUN`` (dem/run.py), not by this switch."""
    return os.environ.get(NATIVE_ENV, "1").strip().lower() not in ("0", "no", "off", "false")


def native_cache_dir() -> Path:
    """Where compiled helpers live: ``$GRANPIPE_NATIVE_CACHE``, else ``~/.cache/granpipe/native``."""
    return cache_dir("native")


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
    from dem.library import LIBRARY_NAME

    name = getattr(lib, "_name", None) or LIBRARY_NAME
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


def _failure_marker(target: Path) -> Path:
    return target.with_suffix(".failed")


def _build_once(target: Path, library_path: str) -> None:
    """Build the shim unless an earlier build of the same key failed; one builder at a time
    (file lock), a failure recorded beside the target and reported once on stderr."""
    marker = _failure_marker(target)
    if marker.exists():
        raise RuntimeError(f"an earlier build failed, see {marker} (delete it to retry)")
    target.parent.mkdir(parents=True, exist_ok=True)
    with file_lock(target.with_suffix(".lock")):
        if target.exists():                      # built by another process meanwhile
            return
        if marker.exists():
            raise RuntimeError(f"an earlier build failed, see {marker} (delete it to retry)")
        try:
            _build(target, library_path)
        except Exception as err:
            atomic_write_text(marker, f"build of {target.name} failed:\n{err}\n")
            print(f"granpipe: WARNING cannot build the LIGGGHTS callback shim ({err}); hooks run "
                  "between `run N` chunks and the air force goes through LIGGGHTS' own fix "
                  f"(same physics, slower). Details in {marker}; delete it to retry, or set "
                  f"{NATIVE_ENV}=0 to silence this.", file=sys.stderr, flush=True)
            raise


def load_shim(lib=None):
    """The shim (a ctypes CDLL with its functions' signatures set) for the loaded LIGGGHTS
    ``lib`` (a ctypes CDLL; None: the library :data:`dem.library.LIBRARY_NAME` this process has
    loaded), building it on first use; None if it cannot be built (see :func:`shim_error`)."""
    if "shim" in _state:
        return _state["shim"]
    library_path = _library_path(lib)
    if not os.path.isabs(library_path):
        # the library is not loaded in this process yet: nothing to link, nothing remembered
        _state["error"] = f"LIGGGHTS library {library_path} is not loaded in this process"
        return None
    shim = None
    try:
        st = os.stat(library_path)
        key = hashlib.sha1(f"{SHIM_SOURCE}|{os.path.realpath(library_path)}|{st.st_size}|"
                           f"{st.st_mtime_ns}".encode()).hexdigest()[:16]
        target = native_cache_dir() / f"liggghts_callback_{key}.so"
        if not target.exists():
            _build_once(target, library_path)
        shim = ctypes.CDLL(str(target), mode=ctypes.RTLD_GLOBAL)
        vp, cp, out = ctypes.c_void_p, ctypes.c_char_p, ctypes.POINTER(ctypes.c_void_p)
        for name, argtypes, restype in (
                ("granpipe_gate_new", [vp, cp, vp, out], ctypes.c_int),
                ("granpipe_gate_schedule", [vp, ctypes.c_longlong, ctypes.c_longlong], None),
                ("granpipe_linear_force_new", [vp, cp, cp, cp, ctypes.c_int, ctypes.c_double, out],
                 ctypes.c_int),
                ("granpipe_linear_force_enable", [vp, ctypes.c_int], None),
                ("granpipe_release", [vp], None)):
            fn = getattr(shim, name)
            fn.argtypes, fn.restype = argtypes, restype
        _state["error"] = None
    except Exception as err:        # any failure means: no native callbacks (chunks, implicit fix)
        _state["error"] = f"{type(err).__name__}: {err}"
        shim = None
    _state["shim"] = shim
    return shim


def shim_error() -> str | None:
    """Why :func:`load_shim` returned None (None if it did not, or was not called)."""
    return _state.get("error")
