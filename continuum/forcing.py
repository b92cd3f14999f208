"""The outlet pressure forcing: δp(t) added to the outlet's outside pressure.

SPEC §2: intermittency "can also be triggered externally by periodic injections and suctions
of air close to the constriction". Both the DEM's air column (coupling/params.py, the
``[air]`` table's ``outlet_forcing``) and the lab-frame continuum model (continuum/tube.py)
take the same waveforms with the same keys, validated and evaluated here once:

- ``square``: offset + A for the first ``duty`` of each period (injection), offset − A after;
- ``sine``: offset + A sin 2π (t/T + phase);
- ``table``: offset + δp linear between the points (``outlet_table_time_s`` from 0 s,
  ``outlet_table_pressure_pa``), held after the last one, or repeated every period if set.

t is the time since the outlet opened, s; δp = 0 before it.

:func:`outlet_pressure_offset` is plain Python on floats, so that the DEM's air coupling
evaluates it without loading numba (a coupled worker never imports numba);
continuum/tube.py compiles the same source into its kernel.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from .validate import ParameterError, require_choice, require_numbers, require_range

__all__ = ["OUTLET_FORCINGS", "FORCING_KEYS", "validate_outlet_forcing", "forcing_arguments",
           "outlet_pressure_offset"]

# the index is the kernel's code
OUTLET_FORCINGS = ("none", "square", "sine", "table")
# keys that belong to some waveforms only (a key set for another one is refused)
FORCING_KEYS = {
    "outlet_amplitude_pa": ("square", "sine"),
    "outlet_period_s": ("square", "sine", "table"),
    "outlet_duty": ("square",),
    "outlet_phase": ("square", "sine"),
    "outlet_table_time_s": ("table",),
    "outlet_table_pressure_pa": ("table",),
}


def validate_outlet_forcing(values: Mapping[str, Any], defaults: Mapping[str, Any],
                            p0_pa: float) -> tuple | None:
    """Check the forcing keys of a parameter set (``outlet_forcing``, ``outlet_offset_pa``
    and :data:`FORCING_KEYS`); ``defaults`` are the unset values. δp stays within ±p₀/2.

    Returns
    -------
    (times, pressures) of a table forcing as float tuples, else None.

    Raises
    ------
    ParameterError
        Naming the key, its value and what is allowed.
    """
    kind = values["outlet_forcing"]
    require_choice("outlet_forcing", kind, OUTLET_FORCINGS)
    for key, kinds in FORCING_KEYS.items():
        if kind not in kinds and values[key] != defaults[key]:
            raise ParameterError(key, values[key], "unset unless outlet_forcing is one of "
                                 + ", ".join(repr(k) for k in kinds))
    if kind == "none":
        if values["outlet_offset_pa"] != defaults["outlet_offset_pa"]:
            raise ParameterError("outlet_offset_pa", values["outlet_offset_pa"],
                                 "unset unless outlet_forcing is set (a constant outlet "
                                 "pressure is the outlet's end pressure)")
        return None
    half = 0.5 * p0_pa
    require_range("outlet_offset_pa", values["outlet_offset_pa"], -half, half)
    period = values["outlet_period_s"]
    if kind in ("square", "sine"):
        require_range("outlet_amplitude_pa", values["outlet_amplitude_pa"], 0.0, half,
                      lo_open=True)
        if period is None:
            raise ParameterError("outlet_period_s", None,
                                 f"a period in s (outlet_forcing = {kind!r} needs one)")
        require_range("outlet_phase", values["outlet_phase"], 0.0, 1.0, hi_open=True)
    if period is not None:
        require_range("outlet_period_s", period, 1e-6, 100.0)
    if kind == "square":
        require_range("outlet_duty", values["outlet_duty"], 0.0, 1.0, lo_open=True,
                      hi_open=True)
    if kind != "table":
        return None
    t, dp = values["outlet_table_time_s"], values["outlet_table_pressure_pa"]
    if t is None or dp is None:
        raise ParameterError("outlet_table_time_s" if t is None else
                             "outlet_table_pressure_pa", None,
                             "a list of numbers (outlet_forcing = 'table' needs "
                             "outlet_table_time_s and outlet_table_pressure_pa)")
    t = require_numbers("outlet_table_time_s", t)
    dp = require_numbers("outlet_table_pressure_pa", dp)
    if len(t) != len(dp) or len(t) < 2:
        raise ParameterError("outlet_table_pressure_pa", list(dp),
                             f"as many points as outlet_table_time_s ({len(t)}), at least 2")
    if t[0] != 0.0 or any(b <= a for a, b in zip(t, t[1:])):
        raise ParameterError("outlet_table_time_s", list(t), "times increasing strictly from 0 s")
    if max(abs(x) for x in dp) > half:
        raise ParameterError("outlet_table_pressure_pa", list(dp), f"values within ±{half:.6g} Pa")
    if period is not None and period < t[-1]:
        raise ParameterError("outlet_period_s", period,
                             f"at least the table's last time {t[-1]:.6g} s")
    return t, dp


def forcing_arguments(values: Mapping[str, Any]) -> tuple:
    """The arguments of :func:`outlet_pressure_offset` after t, from validated values."""
    kind = OUTLET_FORCINGS.index(values["outlet_forcing"])
    if values["outlet_forcing"] == "table":
        tab_t = np.array(values["outlet_table_time_s"], dtype=float)
        tab_dp = np.array(values["outlet_table_pressure_pa"], dtype=float)
    else:
        tab_t = tab_dp = np.zeros(2)
    period = values["outlet_period_s"]
    return (kind, float(values["outlet_amplitude_pa"]), float(values["outlet_offset_pa"]),
            -1.0 if period is None else float(period), float(values["outlet_duty"]),
            float(values["outlet_phase"]), tab_t, tab_dp)


def outlet_pressure_offset(t, kind, amplitude, offset, period, duty, phase, table_t, table_dp):
    """δp(t), Pa; t in s since the outlet opened (t < 0: 0). ``kind`` indexes
    :data:`OUTLET_FORCINGS`; the rest is :func:`forcing_arguments` (module docstring).
    Written for numba too (continuum/tube.py compiles it): scalar arithmetic only."""
    if kind == 0 or t < 0.0:
        return 0.0
    if kind == 3:
        if period > 0.0:
            t = t - period * math.floor(t / period)
        k = table_t.shape[0]
        if t <= table_t[0]:
            return offset + table_dp[0]
        if t >= table_t[k - 1]:
            return offset + table_dp[k - 1]
        j = 1
        while table_t[j] < t:
            j += 1
        w = (t - table_t[j - 1]) / (table_t[j] - table_t[j - 1])
        return offset + table_dp[j - 1] + w * (table_dp[j] - table_dp[j - 1])
    x = t / period + phase
    frac = x - math.floor(x)
    if kind == 1:
        wave = 1.0 if frac < duty else -1.0
    else:
        wave = math.sin(2.0 * math.pi * frac)
    return offset + amplitude * wave
