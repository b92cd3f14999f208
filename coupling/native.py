"""The coupling kernels without numba at run time: ahead-of-time compilation.

Why: the air coupling runs its kernels inside the DEM worker process, and there numba itself
is the memory cost, not the coupling's data: ``import numba`` and initialising LLVM for the
first cached ``@njit`` kernel would put a coupled worker above the memory target of
benchmarks/coupling.py (coupled ≤ 1.5× uncoupled peak RSS). The speed is the same either way
(the README's table, from benchmarks/kernels.py).

What: the kernels are written once, as plain Python in numba's nopython subset, in
``coupling/_kernels_binning.py``, ``coupling/_kernels_air.py`` and
``coupling/_kernels_refresh.py`` (their public names are imported from coupling/binning.py,
coupling/air.py and coupling/hook.py). A source module may call another's kernels: it names
them in ``KERNEL_IMPORTS`` (name → source module), and its JIT copy calls that module's JIT
copy. This module runs them two ways:

1. **native** (default): numba's own AOT compiler (``numba.pycc.CC``) builds all of them,
   with the same ``njit`` options, into one CPython extension module that needs only numpy at
   run time. Loading it imports neither numba nor llvmlite.
2. **JIT** (fallback): ``numba.njit(cache=True, **options)`` applied to a second copy of the
   same source module, imported only when needed.

Every public kernel is a small dispatcher (:func:`kernel`): if the arguments match one of the
kernel's ``NATIVE_SIGNATURES`` (dtype, ndim, contiguity, writeable outputs; checked here
because a pycc wrapper only checks an array's item size) it calls the native function,
otherwise the JIT one — so any call that worked before still works, with the same result.
The extension is built for the host CPU (``target_cpu = "host"``, like the JIT), so the two give
bitwise-identical results (tests/coupling/test_coupling_native.py).

Build and cache
---------------
The extension lives in ``$GRANPIPE_NATIVE_CACHE`` or, by default, ``~/.cache/granpipe/native``
— the directory of the other compiled helper (dem/callback.py's LIGGGHTS callback shim, same
variable), next to dem's packing cache (``~/.cache/granpipe/packings``) but not under
``$GRANPIPE_CACHE``: a test or CI job that points the packing cache at a fresh directory should
not pay for a rebuild too. Its file name
carries a hash of the kernel sources, this file, the numba/llvmlite/numpy/Python versions and
ABI, and the CPU (model and ISA flags; the code is built for this CPU), so a change of any of
them builds a new one and a cache shared between machines is safe.

It is built on first use, by whichever process first calls a kernel (normally the DEM worker
when the air hook starts), in a SEPARATE short-lived ``python`` process: the process that needs
the kernels never imports numba, even on the first run. The builder takes an exclusive lock
(``fcntl.flock``) so concurrent first uses build once, compiles into a temporary directory in
the cache directory and publishes the file with ``os.replace`` (atomic). It is built
once per machine and version. ``python3 -m coupling.native`` builds (or reports) it ahead of
time; ``--rebuild`` forces a new build.

If the build fails (no C compiler, no Python headers, no setuptools, unwritable cache), the
kernels run with numba's JIT and ONE warning goes to stderr; the failure is recorded next to
the extension (``*.failed``) so later processes don't retry it (``python3 -m coupling.native
--rebuild`` does). ``GRANPIPE_NATIVE=0`` selects the JIT path silently. ``numba.pycc`` is
deprecated (numba 0.68); a numba without it is such a failed build.
"""
from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import re
import sys
import threading
from pathlib import Path

from continuum import files

__all__ = ["native_enabled", "KERNEL_MODULES", "cache_dir", "build_key", "extension_path", "native_module",
           "ensure_built", "build", "kernel", "jit_function", "native_function", "WorkerImports",
           "main"]

#: kernel-source modules compiled into the extension (numba-free; see module docstring)
KERNEL_MODULES = ("coupling._kernels_binning", "coupling._kernels_air", "coupling._kernels_refresh")
#: modules whose constants the kernels read (frozen into the compiled code): hashed too
KERNEL_CONSTANT_MODULES = ("continuum.relations",)
_PREFIX = "granpipe_native_"
_BUILD_TIMEOUT_S = 900.0

_lock = threading.RLock()
_resolved = False
_module = None
_warned = False
_jit_modules: dict = {}


# ----------------------------------------------------------------------------- where
def cache_dir() -> Path:
    """Directory of the built extension: ``$GRANPIPE_NATIVE_CACHE``, else
    ``~/.cache/granpipe/native`` (:func:`continuum.files.cache_dir`)."""
    return files.cache_dir("native")


def native_enabled() -> bool:
    """False when ``GRANPIPE_NATIVE`` is 0/no/off/false: no compiled helpers (JIT kernels, and
    the air force through LIGGGHTS' implicit fix; coupling/hook.py). The switch is dem's
    (:func:`dem.callback.native_enabled`), which also keeps the callback shim off."""
    from dem.callback import native_enabled as enabled

    return enabled()


def _source_file(module_name: str) -> Path:
    return Path(importlib.util.find_spec(module_name).origin)


def _cpu_identity() -> str:
    """Model and ISA flags of this CPU (the extension is compiled for it)."""
    import platform

    parts = [platform.machine(), platform.processor()]
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key = line.split(":", 1)[0].strip()
                if key in ("model name", "flags", "Features", "CPU part", "CPU implementer"):
                    parts.append(line.strip())
                elif not line.strip() and len(parts) > 2:
                    break                          # first processor's block is enough
    except OSError:
        pass
    return "\n".join(parts)


def _versions() -> dict:
    import importlib.metadata as metadata
    import platform
    import sysconfig

    import numpy as np

    def version(dist):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return "absent"

    return {"numba": version("numba"), "llvmlite": version("llvmlite"), "numpy": np.__version__,
            "python": sys.version, "cache_tag": sys.implementation.cache_tag,
            "ext_suffix": sysconfig.get_config_var("EXT_SUFFIX") or ".so",
            "platform": platform.platform(terse=True)}


@functools.lru_cache(maxsize=1)
def build_key() -> str:
    """Hash naming the extension: kernel sources, this file, versions, ABI, CPU (16 hex)."""
    h = hashlib.sha256()
    for path in [_source_file(m) for m in KERNEL_MODULES + KERNEL_CONSTANT_MODULES] + [Path(__file__)]:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    for key, value in sorted(_versions().items()):
        h.update(f"{key}={value}\n".encode())
    h.update(_cpu_identity().encode())
    return h.hexdigest()[:16]


def extension_path() -> Path:
    """Path of the extension module for this build key (it may not exist yet)."""
    import sysconfig

    suffix = sysconfig.get_config_var("EXT_SUFFIX") or ".so"
    return cache_dir() / f"{_PREFIX}{build_key()}{suffix}"


def _failure_marker(path: Path) -> Path:
    return path.parent / (path.name.split(".", 1)[0] + ".failed")


# ----------------------------------------------------------------------------- load
def _warn(reason: str) -> None:
    global _warned
    if _warned:
        return
    _warned = True
    print("granpipe: WARNING the ahead-of-time compiled coupling kernels are unavailable "
          f"({reason}); running them with numba's JIT instead: same results, but each coupled "
          "DEM worker's memory is ≈ 125 MiB higher (numba + LLVM). Fix the cause and run "
          "`python3 -m coupling.native --rebuild`, or set GRANPIPE_NATIVE=0 to silence this.",
          file=sys.stderr, flush=True)


def _import_extension(path: Path):
    from importlib.machinery import ExtensionFileLoader

    name = path.name.split(".", 1)[0]
    if name in sys.modules:
        return sys.modules[name]
    loader = ExtensionFileLoader(name, str(path))
    spec = importlib.util.spec_from_file_location(name, str(path), loader=loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    sys.modules[name] = module
    return module


def _tail(text: str, n: int = 12) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return "\n".join(lines[-n:])


def ensure_built() -> Path | None:
    """Path of the extension, building it in a separate process first if needed.

    Never imports numba in this process. Returns None (after ONE warning on stderr) when the
    extension is disabled or cannot be built; an earlier failed build is not retried.
    """
    if not native_enabled():
        return None
    try:
        path = extension_path()
    except OSError as exc:          # kernel sources unreadable: nothing to build from
        _warn(f"cannot hash the kernel sources: {exc}")
        return None
    if path.exists():
        return path
    marker = _failure_marker(path)
    if marker.exists():
        _warn(f"an earlier build failed, see {marker}")
        return None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _warn(f"cannot create the cache directory {path.parent}: {exc}")
        return None
    import subprocess
    import time

    print(f"granpipe: compiling the coupling kernels ahead of time into {path} "
          "(once per machine and version; minutes on a busy machine)", file=sys.stderr, flush=True)
    package_root = str(Path(__file__).resolve().parent.parent)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([package_root] + ([env["PYTHONPATH"]]
                                                          if env.get("PYTHONPATH") else []))
    code = ("import sys; from coupling.native import _build_entry; "
            "sys.exit(_build_entry(sys.argv[1], sys.argv[2]))")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-c", code, str(path), build_key()], env=env,
                              stdin=subprocess.DEVNULL, capture_output=True, text=True,
                              timeout=_BUILD_TIMEOUT_S)
        ok, detail = proc.returncode == 0 and path.exists(), proc.stderr + proc.stdout
    except (OSError, subprocess.SubprocessError) as exc:
        ok, detail = False, f"{type(exc).__name__}: {exc}"
    if ok:
        print(f"granpipe: coupling kernels compiled in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr, flush=True)
        return path
    errors = [ln.strip() for ln in detail.splitlines()
              if re.match(r"^[A-Za-z_][\w.]*(Error|Exception|Exit)\b", ln.strip())]
    reason = (errors[-1] if errors else _tail(detail, 1) or "no output")[:300]
    try:
        from continuum.files import atomic_write_text

        atomic_write_text(marker, f"build of {path.name} failed:\n{_tail(detail, 40)}\n")
    except OSError:
        pass
    _warn(f"build failed: {reason}; details in {marker}")
    return None


def native_module():
    """The loaded extension module (built first if needed), or None: the JIT path then."""
    global _resolved, _module
    if _resolved:
        return _module
    with _lock:
        if not _resolved:
            path = ensure_built()
            module = None
            if path is not None:
                try:
                    module = _import_extension(path)
                except (ImportError, OSError) as exc:
                    _warn(f"cannot load {path}: {exc}")
            _module, _resolved = module, True
    return _module


# ----------------------------------------------------------------------------- the JIT copy
def _jit_module(module_name: str):
    """A second copy of kernel-source module ``module_name`` with every function of its
    ``JIT_OPTIONS`` replaced by ``numba.njit(cache=True, **options)`` of itself (imports numba).

    The kernels call each other through module globals, which numba resolves when it compiles,
    so within this copy they all call each other's compiled versions.
    """
    with _lock:
        module = _jit_modules.get(module_name)
        if module is not None:
            return module
        from numba import njit

        name = module_name + "_jit"
        spec = importlib.util.spec_from_file_location(name, _source_file(module_name))
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        for fn_name, options in module.JIT_OPTIONS.items():
            setattr(module, fn_name, njit(cache=True, **options)(getattr(module, fn_name)))
        # kernels it imports from another source module: that module's JIT copy's
        for fn_name, source in getattr(module, "KERNEL_IMPORTS", {}).items():
            setattr(module, fn_name, getattr(_jit_module(source), fn_name))
        _jit_modules[module_name] = module
        return module


def jit_function(module_name: str, name: str):
    """The ``numba.njit`` dispatcher of kernel ``name`` of ``module_name`` (imports numba)."""
    return getattr(_jit_module(module_name), name)


def _export_name(module_name: str, name: str, variant: int) -> str:
    return f"{module_name.rsplit('._kernels_', 1)[-1]}__{name}__{variant}"


def native_function(module_name: str, name: str, variant: int = 0):
    """The extension's compiled ``name`` for signature ``variant``, or None if unavailable."""
    module = native_module()
    return None if module is None else getattr(module, _export_name(module_name, name, variant),
                                               None)


# ----------------------------------------------------------------------------- dispatch
def _split_top(text: str) -> list[str]:
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i].strip())
            start = i + 1
    if text[start:].strip():
        parts.append(text[start:].strip())
    return parts


def _argument_types(signature: str) -> list[str]:
    """Argument type strings of a numba signature string ``"ret(arg, arg, …)"``."""
    depth = 0
    for i in range(len(signature) - 1, -1, -1):
        ch = signature[i]
        if ch == ")":
            depth += 1
        elif ch == "(":
            depth -= 1
            if depth == 0:
                return _split_top(signature[i + 1:-1])
    raise ValueError(f"not a signature: {signature!r}")


_DTYPES = {"f8": "float64", "intp": "intp"}


def _make_check(signature: str, outputs=()):
    """Predicate ``accepts(*args)``: do the arguments have exactly the types the native
    variant was compiled for (pycc's wrapper would reinterpret anything of the same item size)?"""
    import numpy as np

    terms = []
    types = _argument_types(signature)
    for i, t in enumerate(types):
        a = f"a{i}"
        if "[" in t:
            dtype, dims = t[:t.index("[")], t[t.index("[") + 1:-1].split(",")
            term = (f"isinstance({a}, _nd) and {a}.ndim == {len(dims)} "
                    f"and {a}.dtype == _{dtype}")
            if dims[-1].strip() == "::1":
                term += f" and {a}.flags.c_contiguous"
            if i in outputs:
                term += f" and {a}.flags.writeable"
        elif t == "f8":
            term = f"isinstance({a}, _real)"
        elif t == "intp":
            term = f"isinstance({a}, _int)"
        else:
            raise ValueError(f"argument type {t!r} of {signature!r} not handled")
        terms.append(f"({term})")
    names = ", ".join(f"a{i}" for i in range(len(types)))
    src = (f"def accepts(*args):\n    if len(args) != {len(types)}:\n        return False\n"
           f"    {names}, = args\n    return {' and '.join(terms) or 'True'}\n")
    namespace = {"_nd": np.ndarray, "_real": (float, int, np.integer), "_int": (int, np.integer),
                 **{f"_{k}": np.dtype(v) for k, v in _DTYPES.items()}}
    exec(compile(src, f"<accepts {signature}>", "exec"), namespace)
    return namespace["accepts"]


def kernel(source, name: str, public_module: str | None = None):
    """The public callable of kernel ``name`` of kernel-source module ``source`` (a module).

    Calls the native function of the first ``source.NATIVE_SIGNATURES[name]`` variant the
    arguments match, otherwise the ``njit`` version (numba imported then). Keyword arguments
    go to the JIT version. The extension is looked up (and built, if needed) at the first
    call, not at import.
    """
    py_fn = getattr(source, name)
    module_name = source.__name__
    signatures = getattr(source, "NATIVE_SIGNATURES", {}).get(name, ())
    outputs = getattr(source, "OUTPUT_ARGUMENTS", {}).get(name, ())
    checks = [_make_check(sig, outputs) for sig in signatures]
    variants = None

    def dispatch(*args, **kwargs):
        nonlocal variants
        if variants is None:
            resolved = []
            for i, accepts in enumerate(checks):
                fn = native_function(module_name, name, i)
                if fn is not None:
                    resolved.append((accepts, fn))
            variants = resolved
        if not kwargs:
            for accepts, fn in variants:
                if accepts(*args):
                    return fn(*args)
        return jit_function(module_name, name)(*args, **kwargs)

    functools.update_wrapper(dispatch, py_fn)
    if public_module:
        dispatch.__module__ = public_module
    return dispatch


# ----------------------------------------------------------------------------- build
def _trampoline(target, py_fn):
    """A plain function with ``py_fn``'s parameters that calls the njit ``target``: pycc
    compiles exported functions with default flags, and a call to a dispatcher compiles the
    callee with the dispatcher's OWN options (fastmath, boundscheck, inline) — as the JIT does."""
    import inspect

    params = ", ".join(inspect.signature(py_fn).parameters)
    namespace = {"_target": target}
    exec(compile(f"def {py_fn.__name__}({params}):\n    return _target({params})\n",
                 f"<trampoline {py_fn.__name__}>", "exec"), namespace)
    return namespace[py_fn.__name__]


def build(path: Path | None = None, force: bool = False) -> Path:
    """Compile the extension into ``path`` (default :func:`extension_path`) in THIS process
    (imports numba; :func:`ensure_built` runs it in a separate process). Atomic and safe when
    several processes build at once; returns the path. Raises on failure."""
    import json
    import shutil
    import tempfile
    import time

    path = Path(path) if path is not None else extension_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    with files.file_lock(path.parent / (path.name.split(".", 1)[0] + ".lock")):
        if path.exists() and not force:
            return path                          # another process built it meanwhile
        t0 = time.perf_counter()
        work = Path(tempfile.mkdtemp(prefix=".build-", dir=path.parent))
        old_tempdir = tempfile.tempdir
        try:
            tempfile.tempdir = str(work)         # pycc's object files (it leaks them on errors)
            from numba.pycc import CC
            import llvmlite.binding as llvm

            cc = CC(path.name.split(".", 1)[0])
            cc.output_dir = str(work)
            cc.output_file = path.name
            cc.target_cpu = "host"               # as the JIT: same code, same results
            exported = []
            for module_name in KERNEL_MODULES:
                jit = _jit_module(module_name)
                plain = importlib.import_module(module_name)
                for name, signatures in jit.NATIVE_SIGNATURES.items():
                    for i, sig in enumerate(signatures):
                        symbol = _export_name(module_name, name, i)
                        cc.export(symbol, sig)(_trampoline(getattr(jit, name),
                                                           getattr(plain, name)))
                        exported.append(symbol)
            cc.compile()
            os.replace(work / path.name, path)
            info = {"extension": path.name, "build_key": path.name.split(".", 1)[0][len(_PREFIX):],
                    "exported": exported, "llvm_cpu": llvm.get_host_cpu_name(),
                    "build_s": time.perf_counter() - t0, **_versions()}
            files.atomic_write_text(path.parent / (path.name.split(".", 1)[0] + ".json"),
                                    json.dumps(info, indent=1) + "\n")
            _failure_marker(path).unlink(missing_ok=True)
        finally:
            tempfile.tempdir = old_tempdir
            shutil.rmtree(work, ignore_errors=True)
    return path


def _build_entry(path: str, expected_key: str) -> int:
    """Entry point of the build process started by :func:`ensure_built`."""
    if build_key() != expected_key:
        print(f"build key mismatch: {build_key()} here, {expected_key} in the caller "
              "(different sources or interpreter on sys.path)", file=sys.stderr)
        return 3
    build(Path(path))
    return 0


from dem.hooks import PassiveHook  # noqa: E402 — stdlib-only module, after the helpers above


class WorkerImports(PassiveHook):
    """Diagnostic dem step hook (``hook_paths=("coupling.native:WorkerImports",)``): reports in
    the run summary, under ``"worker_imports"``, whether the worker process had numba, llvmlite
    or pandas loaded at the end of its stages and which kernel extension it loaded — the
    evidence that a coupled worker ran without numba's memory. Never called between stages."""

    name = "worker_imports"

    def __init__(self, section_config=None):
        pass

    def finish(self, run_dir):
        loaded = [name for name in sys.modules if name.startswith(_PREFIX)]
        return {"numba": "numba" in sys.modules, "llvmlite": "llvmlite" in sys.modules,
                "pandas": "pandas" in sys.modules, "native_extension": loaded[0] if loaded else None}


def main(argv=None) -> int:
    """``python3 -m coupling.native [--rebuild] [--json]``: build the extension now."""
    import argparse
    import json
    import time

    ap = argparse.ArgumentParser(prog="python3 -m coupling.native",
                                 description="Build (or report) the ahead-of-time compiled "
                                             "coupling kernels (see coupling/native.py).")
    ap.add_argument("--rebuild", action="store_true",
                    help="build again even if built, and forget an earlier failure")
    ap.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    args = ap.parse_args(argv)
    path = extension_path()
    if args.rebuild:
        _failure_marker(path).unlink(missing_ok=True)
    existed = path.exists() and not args.rebuild
    t0 = time.perf_counter()
    if not existed:
        print(f"building {path} ...", file=sys.stderr, flush=True)
        build(path, force=args.rebuild)
    out = {"path": str(path), "built_now": not existed, "seconds": time.perf_counter() - t0,
           "cache_dir": str(path.parent)}
    print(json.dumps(out) if args.json else
          f"{'built' if not existed else 'already built'}: {path} ({out['seconds']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
