"""Exact volume binning of spheres on 1D bins along the tube axis (SPEC §6).

Each sphere's volume is split EXACTLY between the bins it overlaps, using spherical-cap
volumes: the part of a sphere of radius r centred at depth ζ that lies above depth s is

    V_cap(t) = π t² (3 r − t) / 3,   t = clamp(s − (ζ − r), 0, 2 r),

so bin j = [j h, (j+1) h) receives V_ij = V_cap(t(s_{j+1})) − V_cap(t(s_j)). Summed over the
bins, V_ij gives 4/3 π r³ to round-off for a sphere inside the column; parts above depth 0
or below the bottom of the column are dropped (they are outside the air domain).
A centre-point count would put a whole bead (≈ 2.8e-12 m³ against a bin of ≈ 3.7e-9 m³ at
h = 0.525 mm) in one bin and make c jump by 1e-3 per bead crossing a face; the exact split
moves c continuously.

Per bin the kernels return the particle volume Σ_i V_ij and the volume-weighted momentum
Σ_i V_ij v_i, from which c_j = Σ V_ij / (π R² h) and v̄_j = Σ V_ij v_i / Σ V_ij.
:func:`split_to_particles` is the transpose: given per-bin coefficients a_j, b_j
(per unit particle volume) it returns A_i = Σ_j V_ij a_j and B_i = Σ_j V_ij b_j, which is how
coupling/forces.py gives each bead its share of a bin's air force so the bin sums are exact.

Face fluxes (:func:`face_fluxes`): a bead cuts the plane at distance s from its centre in a
disc of area π(r² − s²), so Σ_i π(r_i² − s_i²) v_i is exactly the grain volume flux through a
face and the bins' grain volumes change by its differences. coupling/air.py uses it for the air
the grains carry through each face, (1 − c_f) v_f: with bin-averaged face values instead, a
rigidly translating packing would pump air between bins (spurious pressure with the air
trapped; the README gives the figures, tests/coupling the check).

Coordinates: the kernels take LIGGGHTS coordinates (z up, dem/geometry.py) and convert to
SPEC's convention here, at one boundary: depth ζ = z_top − z (down from the top of the air
column), downward velocity v = −v_z.

Kernels are pure (arrays and scalars in, arrays out), no Python loops, written in numba's
nopython subset in coupling/_kernels_binning.py and run ahead-of-time compiled or with
``numba.njit(cache=True)`` (coupling/native.py: the coupled DEM worker then needs no numba).
Its speed against a numpy linear-hat binning: benchmarks/coupling.py (figures in the README).
"""
from __future__ import annotations

import numpy as np

from coupling import _kernels_binning as _src
from coupling.native import kernel as _kernel

__all__ = ["bin_particles", "bin_particles_and_faces", "face_fluxes", "bin_averages", "bin_fields",
           "split_to_particles", "bin_particles_general",
           "split_to_particles_general", "max_two_bins", "cap_volume", "linear_hat_binning_numpy"]

# The kernels' sources (and their docstrings) are in coupling/_kernels_binning.py, numba-free;
# coupling/native.py runs them ahead-of-time compiled (no numba in the process) or with njit.
cap_volume = _kernel(_src, "cap_volume", __name__)
bin_particles = _kernel(_src, "bin_particles", __name__)
bin_particles_and_faces = _kernel(_src, "bin_particles_and_faces", __name__)
face_fluxes = _kernel(_src, "face_fluxes", __name__)
bin_averages = _kernel(_src, "bin_averages", __name__)
bin_fields = _kernel(_src, "bin_fields", __name__)
split_to_particles = _kernel(_src, "split_to_particles", __name__)
max_two_bins = _kernel(_src, "max_two_bins", __name__)
bin_particles_general = _kernel(_src, "bin_particles_general", __name__)
split_to_particles_general = _kernel(_src, "split_to_particles_general", __name__)


def linear_hat_binning_numpy(x_m, v_m_s, radius_m, z_top_m, bin_width_m, n_bins):
    """Baseline for benchmarks/coupling.py: plain numpy linear-hat (cloud-in-cell) binning.

    Each particle's whole volume goes to the two nearest bin centres, linearly weighted by
    its centre's position. Less accurate than :func:`bin_particles` (a bead straddling a face
    is not split by its geometry) and allocates several temporaries per call.
    """
    volume = 4.0 / 3.0 * np.pi * radius_m ** 3
    x = (z_top_m - x_m[:, 2]) / bin_width_m - 0.5
    left = np.floor(x)
    w_right = x - left
    left = left.astype(np.int64)
    right = left + 1
    v_down = -v_m_s[:, 2]
    vol = np.zeros(n_bins + 2)
    mom = np.zeros(n_bins + 2)
    li = np.clip(left + 1, 0, n_bins + 1)
    ri = np.clip(right + 1, 0, n_bins + 1)
    wl = volume * (1.0 - w_right)
    wr = volume * w_right
    vol += np.bincount(li, wl, n_bins + 2) + np.bincount(ri, wr, n_bins + 2)
    mom += np.bincount(li, wl * v_down, n_bins + 2) + np.bincount(ri, wr * v_down, n_bins + 2)
    return vol[1:-1], mom[1:-1]
