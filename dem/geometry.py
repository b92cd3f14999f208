"""Tube section geometry: conical outlet and plug as STL meshes, and the box layout.

Axis convention (LIGGGHTS coordinates, used everywhere in dem/)
---------------------------------------------------------------
- the tube axis is the z axis, x = y = 0; **z points up**, gravity acts along −z;
- z = 0 is the plane of the aperture (the lower, narrow end of the cone);
- the cone rises from radius δ/2 at z = 0 to the tube radius R at
  z_cone_top = (R − δ/2) / tan θ   (θ the cone half-angle; θ = 90° gives a flat orifice plate);
- the section of length L_s sits above it: z_section_top = z_cone_top + L_s;
- the box is periodic in z from z_box_bottom = −drop_gap to z_box_top: beads leaving the
  aperture fall through the gap, cross the periodic boundary and re-enter at the top of the
  box, above the free surface (the recycling feed, see :mod:`dem.deck`).

SPEC §3 measures z downward from the top of the section: z_spec = z_section_top − z (what
coupling/ converts at its boundary; :class:`SectionLayout` holds the numbers it needs).

The cone wall is a triangulated surface of revolution (``n_segments`` around, rings spaced by
≈ one bead diameter along the generatrix), its normals pointing into the granular side; the
plug is a flat disc slightly larger than the aperture, a quarter of the smallest diameter
below it (coplanar with a flat orifice plate, a bead over the rim would touch both surfaces
with the same overlap and be held twice as stiffly; below it, plate and plug are two distinct
contacts, and the gap is far too narrow for any bead to pass). Both are ASCII STL written by
meshio and loaded by ``fix mesh/surface/stress`` (which also reports the total force on them).
"""
from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from continuum.files import atomic_target

__all__ = ["SectionLayout", "cone_frustum_mesh", "disc_mesh", "write_stl", "cone_height_m",
           "cone_volume_m3"]


def cone_height_m(tube_radius_m: float, aperture_m: float, half_angle_deg: float) -> float:
    """Height of the cone from aperture to tube wall, m: (R − δ/2) / tan θ (0 for θ = 90°)."""
    if half_angle_deg >= 90.0:
        return 0.0
    return (tube_radius_m - 0.5 * aperture_m) / math.tan(math.radians(half_angle_deg))


def cone_volume_m3(tube_radius_m: float, aperture_m: float, half_angle_deg: float) -> float:
    """Volume inside the conical frustum, m³: π h (R² + R r + r²) / 3 with r = δ/2."""
    h = cone_height_m(tube_radius_m, aperture_m, half_angle_deg)
    r = 0.5 * aperture_m
    R = tube_radius_m
    return math.pi * h * (R * R + R * r + r * r) / 3.0


def cone_frustum_mesh(tube_radius_m: float, aperture_m: float, half_angle_deg: float,
                      n_segments: int = 48, ring_spacing_m: float = 175e-6):
    """Triangulated cone wall from radius δ/2 at z = 0 to R at z = cone height.

    Returns
    -------
    points : (n, 3) float array, m
    triangles : (m, 3) int array
        Oriented so that normals point towards the axis/up (the side the beads are on).
    """
    r0 = 0.5 * aperture_m
    h = cone_height_m(tube_radius_m, aperture_m, half_angle_deg)
    slant = math.hypot(tube_radius_m - r0, h)
    n_rings = max(2, int(math.ceil(slant / ring_spacing_m)) + 1)
    s = np.linspace(0.0, 1.0, n_rings)
    radius = r0 + s * (tube_radius_m - r0)
    height = s * h
    phi = np.linspace(0.0, 2.0 * math.pi, n_segments, endpoint=False)
    px = radius[:, None] * np.cos(phi)[None, :]
    py = radius[:, None] * np.sin(phi)[None, :]
    pz = np.broadcast_to(height[:, None], px.shape)
    points = np.column_stack([px.ravel(), py.ravel(), pz.ravel()])
    ring = np.arange(n_rings - 1)[:, None] * n_segments
    j = np.arange(n_segments)[None, :]
    a = (ring + j).ravel()
    b = (ring + (j + 1) % n_segments).ravel()
    c = a + n_segments
    d = b + n_segments
    # (a, c, b) and (b, c, d): counter-clockwise seen from inside/above → normals inward-up.
    triangles = np.concatenate([np.column_stack([a, c, b]), np.column_stack([b, c, d])])
    return points, triangles


def disc_mesh(radius_m: float, z_m: float = 0.0, n_segments: int = 48):
    """Flat disc of given radius at height z: a fan around the centre, normals +z."""
    phi = np.linspace(0.0, 2.0 * math.pi, n_segments, endpoint=False)
    rim = np.column_stack([radius_m * np.cos(phi), radius_m * np.sin(phi), np.full(n_segments, z_m)])
    points = np.vstack([[0.0, 0.0, z_m], rim])
    j = np.arange(n_segments)
    triangles = np.column_stack([np.zeros(n_segments, dtype=int), 1 + j, 1 + (j + 1) % n_segments])
    return points, triangles


def write_stl(path, points, triangles) -> Path:
    """Write an ASCII STL with meshio, atomically (temp file in the same dir, os.replace)."""
    import meshio

    path = Path(path)
    with atomic_target(path, ".stl") as tmp:
        meshio.write(os.fspath(tmp), meshio.Mesh(np.asarray(points, float),
                                                 [("triangle", np.asarray(triangles))]),
                     file_format="stl", binary=False)
    return path


@dataclasses.dataclass(frozen=True)
class SectionLayout:
    """Heights (m, LIGGGHTS z up, aperture at z = 0) of a section; see the module docstring."""

    tube_radius_m: float
    aperture_m: float
    cone_half_angle_deg: float
    z_cone_top_m: float
    z_section_top_m: float
    z_box_bottom_m: float
    z_box_top_m: float
    z_fill_bottom_m: float
    z_fill_top_m: float
    plug_radius_m: float
    plug_z_m: float

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def spec_depth_m(self, z_m):
        """SPEC §3 depth below the section top (downward positive) for LIGGGHTS z."""
        return self.z_section_top_m - np.asarray(z_m, dtype=float)
