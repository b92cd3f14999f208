"""Run-directory outputs, all written atomically (temp file in the same directory, os.replace).

- ``snapshots/particles_NNNNNN.vtu`` + ``particles.pvd``: particle snapshots for ParaView
  (meshio VTU, point data: id, type, radius_m, velocity_m_s; PVD indexes them by time);
- ``outlet_flow.csv``: time_s, mass_out_kg (cumulative), F_m (kg/s) over the last sample
  interval, and the paper's superficial velocity q = F_m / (ρ π R²) (m/s) (SPEC §1);
- ``summary.json``, ``config.toml`` (resolved), ``layout.json``.
"""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np

from continuum.files import atomic_target, atomic_write_json, atomic_write_text

__all__ = ["atomic_write_text", "atomic_write_json", "write_vtu_snapshot", "write_pvd", "progress_printer",
           "write_flow_csv", "superficial_velocity_m_s"]


def superficial_velocity_m_s(mass_flow_kg_s, grain_density_kg_m3: float, tube_radius_m: float):
    """q = F_m / (ρ π R²), m/s (SPEC §1): the grains' superficial velocity in the tube."""
    return np.asarray(mass_flow_kg_s, dtype=float) / (grain_density_kg_m3 * math.pi * tube_radius_m ** 2)


def write_vtu_snapshot(path, positions_m, velocities_m_s, radii_m, ids, types) -> Path:
    """One particle snapshot as VTU (vertex cells), atomically, sorted by id."""
    import meshio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    order = np.argsort(ids)
    points = np.ascontiguousarray(positions_m[order], dtype=float)
    n = len(points)
    mesh = meshio.Mesh(points, [("vertex", np.arange(n).reshape(-1, 1))],
                       point_data={"id": np.asarray(ids)[order].astype(np.int32),
                                   "type": np.asarray(types)[order].astype(np.int32),
                                   "radius_m": np.asarray(radii_m)[order].astype(float),
                                   "velocity_m_s": np.asarray(velocities_m_s)[order].astype(float)})
    with atomic_target(path, ".vtu") as tmp:
        meshio.write(os.fspath(tmp), mesh, file_format="vtu")
    return path


def write_pvd(path, entries) -> Path:
    """PVD collection: ``entries`` = [(time_s, relative vtu path), ...]."""
    rows = "\n".join(f'    <DataSet timestep="{t:.9g}" group="" part="0" file="{f}"/>' for t, f in entries)
    text = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n")
    return atomic_write_text(path, text)


def write_flow_csv(path, time_s, mass_out_kg, mass_flow_kg_s, q_m_s, base_load_n) -> Path:
    """Outlet mass-flow time series (columns: time_s, mass_out_kg, mass_flow_kg_s, q_m_s,
    base_load_n — the downward force of the beads on cone (+ plug while closed), N)."""
    rows = ["time_s,mass_out_kg,mass_flow_kg_s,q_m_s,base_load_n"]
    for t, m, f, q, b in zip(time_s, mass_out_kg, mass_flow_kg_s, q_m_s, base_load_n):
        rows.append(f"{t:.9g},{m:.9g},{f:.9g},{q:.9g},{b:.9g}")
    return atomic_write_text(path, "\n".join(rows) + "\n")


def progress_printer(stream=None):
    """A progress callback for :func:`dem.launcher.launch_section`: one status line on
    ``stream`` (default stderr), rewritten in place: stage, bar, simulated time, rate, ETA."""
    stream = sys.stderr if stream is None else stream

    def show(rec):
        rate = rec.get("particle_steps_per_s", float("nan"))
        eta = rec.get("eta_s", float("nan"))
        total = rec.get("total_steps") or 0
        frac = min(1.0, rec["done_steps"] / total) if total else 0.0
        bar = "#" * int(20 * frac) + "-" * (20 - int(20 * frac))
        eta_txt = (f"{eta:6.0f} s" if eta == eta
                   else "until settled" if rec["stage"] == "settle" else "     ? s")
        stream.write(f"\r{rec['stage']:>6} [{bar}] t_sim = {rec['time_s'] * 1e3:8.2f} ms  "
                     f"{rate:9.3g} particle-steps/s  ETA {eta_txt}")
        stream.flush()
    return show
