"""Atomic result files, shared by every granpipe package.

A result file is either the old version or the complete new one, never half-written: each
writer writes a temporary file in the target's own directory (so the rename stays on one file
system), flushes it to disk, and ``os.replace``-s it into place. A kill at any moment leaves at
worst a hidden ``.NAME.*.tmp`` beside the result, never a truncated result.

It lives in continuum/ beside :mod:`continuum.validate` because continuum/ is the foundation
package that depends on no other. So does :func:`cache_dir`, the one place that says where
granpipe's caches are.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["atomic_write", "atomic_write_text", "atomic_write_json", "atomic_save_npz",
           "atomic_target", "jsonable", "cache_dir", "CACHE_ENV", "file_lock"]

# granpipe's caches under ~/.cache/granpipe, each movable by its environment variable:
# settled packings (dem/run.py) and compiled helpers (the callback shim, the AOT kernels).
CACHE_ENV = {"packings": "GRANPIPE_CACHE", "native": "GRANPIPE_NATIVE_CACHE"}


def cache_dir(kind: str) -> Path:
    """The directory of one of granpipe's caches (:data:`CACHE_ENV`): the path in its
    environment variable if set, else ``~/.cache/granpipe/<kind>``."""
    env = os.environ.get(CACHE_ENV[kind])
    return Path(env) if env else Path.home() / ".cache" / "granpipe" / kind


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _atomic(path, write) -> Path:
    """Call ``write(binary_handle)`` on a temp file beside ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_umask())      # mkstemp makes 0600; give the usual mode
        os.replace(tmp, path)
    except BaseException as err:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(err, OSError) and not err.filename:   # a full disk: say which file
            raise OSError(err.errno, err.strerror, os.fspath(path)) from err
        raise
    return path


def atomic_write(path, data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically; returns the path."""
    payload = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    return _atomic(path, lambda handle: handle.write(payload))


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    return atomic_write(path, text)


def jsonable(obj):
    """``obj`` with numpy scalars/arrays, tuples and paths made JSON types; NaN/inf → None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.floating, float)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def atomic_write_json(path, data, indent: int | None = 2) -> Path:
    """Write ``data`` as JSON (keys sorted; NaN/inf → null) to ``path`` atomically."""
    return atomic_write_text(path, json.dumps(jsonable(data), indent=indent, sort_keys=True,
                                              allow_nan=False) + "\n")


def atomic_save_npz(path, compressed: bool = False, **arrays) -> Path:
    """``np.savez`` (``np.savez_compressed`` if ``compressed``) of ``arrays`` to ``path``
    atomically; returns the path."""
    save = np.savez_compressed if compressed else np.savez
    return _atomic(path, lambda handle: save(handle, **arrays))


def atomic_target(path, suffix: str = ""):
    """Context manager for writers that take a file *name* (matplotlib, meshio, pandas):
    yields a temporary path beside ``path`` (ending in ``suffix``, for writers that go by the
    extension), renamed onto ``path`` when the block ends, removed if it raises."""
    import contextlib

    @contextlib.contextmanager
    def target():
        final = Path(path)
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=final.parent, prefix=f".{final.name}.", suffix=f".tmp{suffix}")
        os.close(fd)
        try:
            yield Path(tmp)
            os.chmod(tmp, 0o666 & ~_umask())
            os.replace(tmp, final)
        except BaseException as err:
            if os.path.exists(tmp):
                os.unlink(tmp)
            if isinstance(err, OSError) and (not err.filename or err.filename == tmp):
                # a full disk: name the file the user will look for, not the temp file
                raise OSError(err.errno, err.strerror, os.fspath(final)) from err
            raise

    return target()


def file_lock(path):
    """Exclusive advisory lock on ``path`` (context manager; a no-op without fcntl): one
    process at a time builds a cached helper, the others wait and then find it built."""
    import contextlib

    @contextlib.contextmanager
    def locked():
        try:
            import fcntl
        except ImportError:          # not POSIX: concurrent builders just both build
            yield
            return
        with open(path, "a+b") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)

    return locked()
