"""Parameter validation shared by every granpipe package.

It lives in continuum/ because continuum/ is the foundation package (the one with no
dependency on the others); dem/, coupling/ and validation/ import it from here.

Every check raises :class:`ParameterError`, whose message names the parameter, the value it
was given and the allowed range, so a bad input is refused before any long run starts.
"""
from __future__ import annotations

import math
from typing import Any

__all__ = ["ParameterError", "require_range", "require_positive", "require_choice",
           "load_toml", "require_output_dir", "require_output_file"]


class ParameterError(ValueError):
    """A parameter value the program cannot accept: out of range, unknown, unreadable.

    Attributes
    ----------
    name : str
        Parameter name as the user spells it: the CLI flag (``--aperture``), the positional
        argument (``CONFIG``) or the config key (``geometry.aperture_m``).
    value : Any
        The rejected value.
    allowed : str
        Human-readable description of the allowed range or set.
    problem : str
        What is wrong, as a predicate: "is out of range" (the default), "is not a known key",
        "is not valid TOML (…)", "does not exist", …

    Instances pickle (they cross the worker pipe of dem/worker.py with all four fields).
    """

    def __init__(self, name: str, value: Any, allowed: str, problem: str = "is out of range"):
        self.name = name
        self.value = value
        self.allowed = allowed
        self.problem = problem
        super().__init__(name, value, allowed, problem)

    def __str__(self) -> str:
        return f"parameter {self.name!r} = {self.value!r} {self.problem}: allowed {self.allowed}"

    def __reduce__(self):
        return (type(self), (self.name, self.value, self.allowed, self.problem))

    def renamed(self, names: dict) -> "ParameterError":
        """The same error under the name the user typed (``names``: internal → user name,
        e.g. ``{"outlet_aperture_m": "--aperture"}``); itself if the name is not in it."""
        if self.name not in names:
            return self
        return type(self)(names[self.name], self.value, self.allowed, self.problem)


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def require_range(name: str, value: Any, lo: float | None = None, hi: float | None = None,
                  lo_open: bool = False, hi_open: bool = False) -> None:
    """Require a finite real ``value`` in the interval given by ``lo``/``hi``.

    ``lo_open``/``hi_open`` make that end exclusive; ``None`` leaves it unbounded.
    """
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    interval = f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"
    if not _is_real(value):
        raise ParameterError(name, value, f"a finite real number in {interval}",
                             "is missing" if value is None else "is not a finite real number")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ParameterError(name, value, interval)
    if hi is not None and (value > hi or (hi_open and value == hi)):
        raise ParameterError(name, value, interval)


def require_numbers(name: str, value: Any, lo: float | None = None) -> tuple:
    """A list of finite real numbers (each ≥ ``lo`` when given), as a tuple of floats."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise ParameterError(name, value, "a list of finite real numbers")
    out = []
    for item in value:
        require_range(name, item, lo, None)
        out.append(float(item))
    return tuple(out)


def require_positive(name: str, value: Any) -> None:
    """Require a finite real ``value > 0``."""
    require_range(name, value, 0.0, None, lo_open=True)


def require_choice(name: str, value: Any, choices) -> None:
    """Require ``value`` to be one of ``choices``."""
    choices = tuple(choices)
    if value not in choices:
        raise ParameterError(name, value, "one of " + ", ".join(repr(c) for c in choices),
                             "is not one of the choices")


def load_toml(path, name: str, what: str) -> dict:
    """Parse the TOML file ``path``; a missing, unreadable (directory, not UTF-8, no
    permission) or malformed file is a :class:`ParameterError` naming ``name`` (how the CLI
    calls that argument) and ``what`` the file must be."""
    import tomllib
    from pathlib import Path

    allowed = f"an existing, readable {what} (UTF-8 text)"
    try:
        with Path(path).open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ParameterError(name, str(path), allowed, "does not exist") from None
    except IsADirectoryError:
        raise ParameterError(name, str(path), allowed, "is a directory") from None
    except UnicodeDecodeError as err:
        raise ParameterError(name, str(path), allowed,
                             f"is not UTF-8 text (byte {err.start}: {err.reason})") from None
    except tomllib.TOMLDecodeError as err:
        raise ParameterError(name, str(path), allowed, f"is not valid TOML ({err})") from None
    except OSError as err:
        raise ParameterError(name, str(path), allowed,
                             f"cannot be read ({err.strerror or err})") from None


def require_output_dir(name: str, path) -> "Path":
    """Check, before any work, that ``path`` can be the output directory: it is a directory or
    can be created, and a file can be written in it. Creates it; returns it as a Path.

    Actually tries (mkdir, then a probe file that is removed again): permission bits say
    nothing when running as root, and a read-only or full file system only shows on writing.
    """
    import os
    import tempfile
    from pathlib import Path

    p = Path(path)
    allowed = "a directory that exists or can be created, writable"
    if p.exists() and not p.is_dir():
        raise ParameterError(name, str(path), allowed, "is an existing file, not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=p, prefix=".granpipe-probe.")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise ParameterError(name, str(path), allowed,
                             f"cannot be written ({err.strerror or err})") from None
    return p


def require_output_file(name: str, path) -> "Path":
    """Check, before any work, that the file ``path`` can be written: not an existing
    directory, and its directory exists or can be created and is writable (a probe file)."""
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        raise ParameterError(name, str(path), "a file path (not a directory)",
                             "is an existing directory")
    try:
        require_output_dir(name, p.parent if str(p.parent) else ".")
    except ParameterError as err:
        raise ParameterError(name, str(path), "a file in a writable directory",
                             err.problem.replace("is an existing file", "has a file as its directory")) from None
    return p
