"""The one analysis sequence of a coupled run: load → resample → fronts → J closure.

Every consumer — the report (validation/report.py), ``granpipe closure``
(validation/commands.py) and the batch's results table (validation/batch.py) — goes through
:func:`fronts_and_closure`, so all of them measure on the same uniform time grid
(:func:`validation.closure.resample_uniform`) with the same front rule and closure settings.
"""
from __future__ import annotations

from dataclasses import dataclass

from continuum.fields import Fields, load_fields
from continuum.validate import ParameterError

from .closure import ClosureResult, ClosureSettings, extract_closure, resample_uniform
from .fronts import FrontAnalysis, FrontRule, detect_fronts

__all__ = ["FrontsAndClosure", "fronts_and_closure"]


@dataclass(frozen=True)
class FrontsAndClosure:
    """What the sequence found. ``fields`` are the resampled fields the others were measured on;
    ``closure`` is None when J could not be extracted, with the reason in ``closure_error``."""

    fields: Fields
    fronts: FrontAnalysis
    closure: ClosureResult | None
    closure_error: BaseException | None


def fronts_and_closure(source, closure_settings: ClosureSettings = ClosureSettings(),
                       front_rule: FrontRule = FrontRule(), progress=None,
                       closure_errors=(ParameterError,)) -> FrontsAndClosure:
    """Resample a run's fields onto one uniform time grid, detect the fronts, extract J.

    Parameters
    ----------
    source : run directory, ``fields.npz`` path or :class:`continuum.fields.Fields`
    closure_settings, front_rule : the analysis settings (defaults: the paper's procedure)
    progress : callable(str) or None
        Told the name of each step as it starts.
    closure_errors : tuple of exception types
        Failures of the closure step recorded in the result instead of raised (a batch
        records any failure; a single report only bad input).
    """
    def step(name):
        if progress is not None:
            progress(name)

    fields = source if isinstance(source, Fields) else load_fields(source)
    fields = resample_uniform(fields)       # one uniform time grid for every analysis
    step("detecting fronts")
    fronts = detect_fronts(fields, front_rule)
    step("extracting the J closure")
    try:
        closure, error = extract_closure(fields, closure_settings, fronts=fronts), None
    except closure_errors as exc:
        closure, error = None, exc
    return FrontsAndClosure(fields=fields, fronts=fronts, closure=closure, closure_error=error)
