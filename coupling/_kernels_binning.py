"""Sources of the binning kernels of coupling/binning.py, free of numba (SPEC §6).

The maths and its documentation are in coupling/binning.py, which is the module to import.
These are plain Python functions written in numba's nopython subset; coupling/native.py
compiles them either ahead of time into a CPython extension (``numba.pycc``: the coupled DEM
worker then runs them without importing numba or llvmlite, nor their memory) or,
when that build is unavailable, with ``numba.njit`` — one source, two ways to run it. Called
directly they run as (slow) Python.

``JIT_OPTIONS`` gives each function's ``njit`` options (``cache=True`` is added by
coupling/native.py); the AOT build compiles with the same ones. ``NATIVE_SIGNATURES`` lists,
per public kernel, the types the extension is built for, fastest first (C-contiguous arrays,
then any strides: ``extract_fix_peratom_array(...)[:, 2]`` is a strided view); a call whose
arguments match none of them runs the JIT version. ``OUTPUT_ARGUMENTS`` are the arrays a kernel
writes (they must be writeable to take the native path).
"""
from __future__ import annotations

import math

import numpy as np

from continuum.relations import PARTICLE_FRACTION_CAP

_PI_3 = math.pi / 3.0


def _cap(t, r):
    """Volume, m³, of the cap of height t ∈ [0, 2r] of a sphere of radius r."""
    if t <= 0.0:
        return 0.0
    if t >= 2.0 * r:
        return 4.0 / 3.0 * math.pi * r * r * r
    return math.pi * t * t * (3.0 * r - t) / 3.0


def cap_volume(t, r):
    """Spherical-cap volume π t² (3 r − t)/3 for cap height t clamped to [0, 2 r], m³."""
    return _cap(t, r)


def _upper_slot(lo, r, inv_h, bin_width_m, top_slot):
    """(k, t) of a bead (2 r ≤ h) whose shallowest point is at depth ``lo``: the padded slot
    k ∈ [0, n_bins + 1] of the shallower bin it touches, and the height t ∈ [0, 2 r] of its
    cap above the face between slots k and k + 1."""
    s = min(max(lo * inv_h + 1.0, 0.0), top_slot)
    k = np.intp(s)                               # floor, s ≥ 0
    return k, min(max(k * bin_width_m - lo, 0.0), 2.0 * r)


def _lanes_to_bins(acc, n_bins):
    """Sum the 4 interleaved (volume, momentum) accumulator lanes into the bins (pads dropped)."""
    volume = np.zeros(n_bins)
    momentum = np.zeros(n_bins)
    for lane in range(4):
        for j in range(n_bins):
            volume[j] += acc[2 * lane, j + 1]
            momentum[j] += acc[2 * lane + 1, j + 1]
    return volume, momentum


def bin_particles(x_m, v_m_s, radius_m, z_top_m, bin_width_m, n_bins, slot_out, lower_volume_out):
    """Particle volume and volume-weighted downward momentum per bin (beads with 2 r ≤ h).

    With 2 r ≤ h a bead overlaps at most two bins: the one holding its top (shallowest point)
    and the next. Its volume above the face between them is V_cap(face − (ζ − r)), clamped;
    the rest goes to the deeper bin. The accumulation is done in padded arrays (one pad bin
    above depth 0, two below the bottom) so there is no branch per bead; the pads, i.e. the
    parts of beads outside the column, are dropped.

    Parameters
    ----------
    x_m : (n, 3) float64, C-contiguous
        Particle positions, m, LIGGGHTS convention (z up) — the engine's ``positions()`` view.
    v_m_s : (n, 3) float64
        Velocities, m/s (z up).
    radius_m : (n,) float64
        Radii, m; every 2 r must be ≤ ``bin_width_m`` (use :func:`bin_particles_general`
        otherwise; :func:`max_two_bins` checks).
    z_top_m : float
        Height of the top of the air column, m (depth 0).
    bin_width_m : float
        Bin width h, m.
    n_bins : int
        Number of bins; bin j spans depths [j h, (j+1) h).
    slot_out : (n,) intp
        Output: padded index k ∈ [0, n_bins+1] of the shallower bin each bead touches
        (bin j = k − 1); input of :func:`split_to_particles`.
    lower_volume_out : (n,) float64
        Output: the bead's volume in slot k, m³ (the rest, 4/3 π r³ − that, is in slot k+1).

    Returns
    -------
    volume_m3 : (n_bins,) float64
        Σ_i V_ij, particle volume in each bin, m³.
    volume_velocity_m4_s : (n_bins,) float64
        Σ_i V_ij v_i with v downward positive, m⁴/s.
    """
    n = x_m.shape[0]
    inv_h = 1.0 / bin_width_m
    top_slot = n_bins + 0.5
    # Pass 1 (vectorisable): slot and volume split of each bead.
    for i in range(n):
        r = radius_m[i]
        lo = (z_top_m - x_m[i, 2]) - r          # depth of the bead's shallowest point
        k, t = _upper_slot(lo, r, inv_h, bin_width_m, top_slot)
        slot_out[i] = k
        lower_volume_out[i] = _PI_3 * t * t * (3.0 * r - t)
    # Pass 2: scatter into 4 interleaved accumulators (breaks store-to-load dependencies
    # between consecutive beads in the same bin — LIGGGHTS sorts atoms spatially).
    width = n_bins + 3
    acc = np.zeros((8, width))
    for i in range(n):
        lane = (i & 3) * 2
        k = slot_out[i]
        r = radius_m[i]
        v_upper = lower_volume_out[i]
        v_lower = 4.0 * _PI_3 * r * r * r - v_upper
        v_down = -v_m_s[i, 2]
        acc[lane, k] += v_upper
        acc[lane, k + 1] += v_lower
        acc[lane + 1, k] += v_upper * v_down
        acc[lane + 1, k + 1] += v_lower * v_down
    return _lanes_to_bins(acc, n_bins)


def bin_particles_and_faces(x_m, v_m_s, radius_m, z_top_m, bin_width_m, n_bins, slot_out,
                            lower_volume_out):
    """:func:`bin_particles` and :func:`face_fluxes` in one pass over the beads (what the hook
    calls every refresh). Returns (volume_m3, volume_velocity_m4_s, face_area_m2,
    face_flux_m3_s); same arguments and outputs as :func:`bin_particles`."""
    n = x_m.shape[0]
    inv_h = 1.0 / bin_width_m
    top_slot = n_bins + 0.5
    width = n_bins + 3
    acc = np.zeros((8, width))
    face = np.zeros((2, width))
    for i in range(n):
        r = radius_m[i]
        lo = (z_top_m - x_m[i, 2]) - r
        k, t = _upper_slot(lo, r, inv_h, bin_width_m, top_slot)
        v_upper = _PI_3 * t * t * (3.0 * r - t)
        slot_out[i] = k
        lower_volume_out[i] = v_upper
        v_lower = 4.0 * _PI_3 * r * r * r - v_upper
        v_down = -v_m_s[i, 2]
        lane = (i & 3) * 2
        acc[lane, k] += v_upper
        acc[lane, k + 1] += v_lower
        acc[lane + 1, k] += v_upper * v_down
        acc[lane + 1, k + 1] += v_lower * v_down
        cut = math.pi * t * (2.0 * r - t)
        face[0, k] += cut
        face[1, k] += cut * v_down
    volume, momentum = _lanes_to_bins(acc, n_bins)
    return volume, momentum, face[0, :n_bins + 1].copy(), face[1, :n_bins + 1].copy()


def bin_averages(volume_m3, volume_velocity_m4_s, face_area_m2, face_flux_m3_s, bin_volume_m3,
                 tube_area_m2):
    """What the air needs from the binned sums (after the MPI reduction): per bin the particle
    fraction c = V/V_bin and the volume-weighted grain velocity v̄ = Σ V v / V (0 in a bin
    with less than 1e-9 V_bin of grains), and per face the air carried through it by the
    grains, (1 − c_f) v_f, with c_f = cut area / π R² (≤ 0.95) and v_f the cut-area-weighted
    velocity (0 where no bead cuts the face). One call instead of a dozen numpy operations
    on 40-element arrays (≈ 0.1 ms of Python per refresh from a cold cache).

    Returns
    -------
    c : (n_bins,) float64
    grain_velocity_m_s : (n_bins,) float64, downward positive
    face_advection_m_s : (n_bins + 1,) float64
    """
    n = volume_m3.shape[0]
    c = np.empty(n)
    v = np.empty(n)
    for j in range(n):
        c[j] = volume_m3[j] / bin_volume_m3
        if volume_m3[j] > 1e-9 * bin_volume_m3:
            v[j] = volume_velocity_m4_s[j] / volume_m3[j]
        else:
            v[j] = 0.0
    w = np.empty(face_area_m2.shape[0])
    for f in range(face_area_m2.shape[0]):
        area = face_area_m2[f]
        v_face = face_flux_m3_s[f] / area if area > 0.0 else 0.0
        w[f] = (1.0 - min(area / tube_area_m2, PARTICLE_FRACTION_CAP)) * v_face
    return c, v, w


def bin_fields(volume_m3, volume_velocity_m4_s, face_area_m2, face_flux_m3_s, has_faces, cone,
               bin_volume_m3, tube_area_m2, bin_area_ratio, face_area_ratio, c, v, w):
    """The air's fields from the binned sums (after the MPI reduction), written into c (n,),
    v (n,) and, with ``has_faces``, w (n+1,): :func:`bin_averages`, and in a column through
    the cone (``cone``) c over each bin's own volume and w from each face's own area
    (``bin_area_ratio``, ``face_area_ratio``: over the tube's). Without face sums (beads
    larger than a bin) w is left alone and ``face_*`` are ignored.

    Returns
    -------
    float
        The grains' outlet flux q, m/s per unit TUBE area: through the aperture (the last face)
        in a cone column with face sums, else c v̄ of the deepest bin (× its area ratio).
    """
    n = volume_m3.shape[0]
    c_, v_, w_ = bin_averages(volume_m3, volume_velocity_m4_s, face_area_m2, face_flux_m3_s,
                              bin_volume_m3, tube_area_m2)
    for j in range(n):
        c[j] = c_[j] / bin_area_ratio[j] if cone else c_[j]
        v[j] = v_[j]
    if has_faces:
        for f in range(n + 1):
            if cone:
                area = face_area_m2[f]
                v_face = face_flux_m3_s[f] / area if area > 0.0 else 0.0
                w[f] = (1.0 - min(area / (tube_area_m2 * face_area_ratio[f]),
                                  PARTICLE_FRACTION_CAP)) * v_face
            else:
                w[f] = w_[f]
    if cone and has_faces:
        return face_flux_m3_s[n] / tube_area_m2
    if cone:
        return c[n - 1] * v[n - 1] * bin_area_ratio[n - 1]
    return c[n - 1] * v[n - 1]


def face_fluxes(slot, lower_volume_m3, x_m, v_m_s, radius_m, z_top_m, bin_width_m, n_bins):
    """Grain area and grain volume flux through each bin face (planes at depths f h, f = 0..n).

    A bead of radius r whose centre is at distance s from a plane cuts it in a disc of area
    π (r² − s²); Σ_i π (r² − s_i²) v_i is exactly the rate at which grain volume crosses the
    plane, so the bins' grain volumes change by the differences of these fluxes. Uses the slots
    of :func:`bin_particles` (2 r ≤ h: a bead cuts at most the face between its two slots).

    Returns
    -------
    area_m2 : (n_bins+1,) float64
        Σ_i π (r_i² − s_i²) over beads cut by face f, m²  (÷ π R² = grain area fraction c_f).
    flux_m3_s : (n_bins+1,) float64
        Σ_i π (r_i² − s_i²) v_i, downward grain volume flux through face f, m³/s.
    """
    width = n_bins + 3
    area = np.zeros(width)
    flux = np.zeros(width)
    for i in range(slot.shape[0]):
        k = slot[i]
        r = radius_m[i]
        lo = (z_top_m - x_m[i, 2]) - r
        t = min(max(k * bin_width_m - lo, 0.0), 2.0 * r)   # cap height above face k
        cut = math.pi * t * (2.0 * r - t)
        area[k] += cut
        flux[k] += cut * (-v_m_s[i, 2])
    return area[:n_bins + 1].copy(), flux[:n_bins + 1].copy()


def split_to_particles(slot, lower_volume_m3, radius_m, coef_a, coef_b, out_a, out_b):
    """Per-bead sums A_i = Σ_j V_ij a_j and B_i = Σ_j V_ij b_j (transpose of the binning).

    Parameters
    ----------
    slot, lower_volume_m3 : (n,) arrays
        From :func:`bin_particles` on the same positions.
    radius_m : (n,) float64
        Radii, m.
    coef_a, coef_b : (n_bins,) float64
        Per-bin coefficients per unit particle volume (e.g. N/m³ and N·s/m⁴).
    out_a, out_b : (n,) float64
        Outputs (may be the engine's live ``fix property/atom`` vectors); bead parts outside
        the column contribute 0.
    """
    n_bins = coef_a.shape[0]
    pad_a = np.zeros(n_bins + 3)
    pad_b = np.zeros(n_bins + 3)
    pad_a[1:n_bins + 1] = coef_a
    pad_b[1:n_bins + 1] = coef_b
    for i in range(slot.shape[0]):
        k = slot[i]
        r = radius_m[i]
        v_upper = lower_volume_m3[i]
        v_lower = 4.0 * _PI_3 * r * r * r - v_upper
        out_a[i] = v_upper * pad_a[k] + v_lower * pad_a[k + 1]
        out_b[i] = v_upper * pad_b[k] + v_lower * pad_b[k + 1]


def max_two_bins(radius_m, bin_width_m):
    """True when every bead fits in two bins (2 r ≤ h), the condition of :func:`bin_particles`."""
    for i in range(radius_m.shape[0]):
        if 2.0 * radius_m[i] > bin_width_m:
            return False
    return True


def _overlapped_bins(depth, r, inv_h, n_bins):
    """(j0, j1): the first and last bins a bead of radius r at ``depth`` overlaps, clipped to
    the column; j0 > j1 when it overlaps none."""
    j0 = int(math.floor((depth - r) * inv_h))
    j1 = int(math.floor((depth + r) * inv_h))
    if j1 < 0 or j0 >= n_bins:
        return 1, 0
    return max(j0, 0), min(j1, n_bins - 1)


def bin_particles_general(x_m, v_m_s, radius_m, z_top_m, bin_width_m, n_bins):
    """Reference version of :func:`bin_particles` for any radius (a loop over every bin a bead
    overlaps). Same arguments without the outputs; same returns."""
    volume = np.zeros(n_bins)
    momentum = np.zeros(n_bins)
    inv_h = 1.0 / bin_width_m
    for i in range(x_m.shape[0]):
        r = radius_m[i]
        depth = z_top_m - x_m[i, 2]
        lo = depth - r
        j0, j1 = _overlapped_bins(depth, r, inv_h, n_bins)
        v_down = -v_m_s[i, 2]
        below = _cap(j0 * bin_width_m - lo, r)
        for j in range(j0, j1 + 1):
            above = _cap((j + 1) * bin_width_m - lo, r)
            vij = above - below
            volume[j] += vij
            momentum[j] += vij * v_down
            below = above
    return volume, momentum


def split_to_particles_general(x_m, radius_m, z_top_m, bin_width_m, coef_a, coef_b,
                               out_a, out_b):
    """Reference version of :func:`split_to_particles` for any radius."""
    n_bins = coef_a.shape[0]
    inv_h = 1.0 / bin_width_m
    for i in range(x_m.shape[0]):
        r = radius_m[i]
        depth = z_top_m - x_m[i, 2]
        lo = depth - r
        j0, j1 = _overlapped_bins(depth, r, inv_h, n_bins)
        acc_a = 0.0
        acc_b = 0.0
        below = _cap(j0 * bin_width_m - lo, r)
        for j in range(j0, j1 + 1):
            above = _cap((j + 1) * bin_width_m - lo, r)
            vij = above - below
            acc_a += vij * coef_a[j]
            acc_b += vij * coef_b[j]
            below = above
        out_a[i] = acc_a
        out_b[i] = acc_b


_FAST = {"fastmath": True, "boundscheck": False}
JIT_OPTIONS = {
    "_cap": {"inline": "always"},
    "_overlapped_bins": {"inline": "always"},
    "_upper_slot": {"inline": "always"},
    "_lanes_to_bins": {},
    "cap_volume": {},
    "bin_particles": _FAST,
    "bin_particles_and_faces": _FAST,
    "face_fluxes": _FAST,
    "bin_averages": {},
    "bin_fields": {},
    "split_to_particles": _FAST,
    "max_two_bins": {},
    "bin_particles_general": {},
    "split_to_particles_general": {},
}

_BINS2 = "UniTuple(f8[::1], 2)"
_BINS3 = "UniTuple(f8[::1], 3)"
_BINS4 = "UniTuple(f8[::1], 4)"
NATIVE_SIGNATURES = {
    "cap_volume": ("f8(f8, f8)",),
    "bin_particles": (
        _BINS2 + "(f8[:, ::1], f8[:, ::1], f8[::1], f8, f8, intp, intp[::1], f8[::1])",
        _BINS2 + "(f8[:, :], f8[:, :], f8[:], f8, f8, intp, intp[:], f8[:])"),
    "bin_particles_and_faces": (
        _BINS4 + "(f8[:, ::1], f8[:, ::1], f8[::1], f8, f8, intp, intp[::1], f8[::1])",
        _BINS4 + "(f8[:, :], f8[:, :], f8[:], f8, f8, intp, intp[:], f8[:])"),
    "bin_averages": (_BINS3 + "(f8[::1], f8[::1], f8[::1], f8[::1], f8, f8)",
                     _BINS3 + "(f8[:], f8[:], f8[:], f8[:], f8, f8)"),
    "bin_fields": (
        "f8(f8[::1], f8[::1], f8[::1], f8[::1], intp, intp, f8, f8, f8[::1], f8[::1], f8[::1],"
        " f8[::1], f8[::1])",
        "f8(f8[:], f8[:], f8[:], f8[:], intp, intp, f8, f8, f8[:], f8[:], f8[:], f8[:], f8[:])"),
    "face_fluxes": (
        _BINS2 + "(intp[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[::1], f8, f8, intp)",
        _BINS2 + "(intp[:], f8[:], f8[:, :], f8[:, :], f8[:], f8, f8, intp)"),
    "split_to_particles": (
        "void(intp[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1])",
        "void(intp[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:])"),
    "max_two_bins": ("b1(f8[::1], f8)", "b1(f8[:], f8)"),
    "bin_particles_general": (
        _BINS2 + "(f8[:, ::1], f8[:, ::1], f8[::1], f8, f8, intp)",
        _BINS2 + "(f8[:, :], f8[:, :], f8[:], f8, f8, intp)"),
    "split_to_particles_general": (
        "void(f8[:, ::1], f8[::1], f8, f8, f8[::1], f8[::1], f8[::1], f8[::1])",
        "void(f8[:, :], f8[:], f8, f8, f8[:], f8[:], f8[:], f8[:])"),
}
OUTPUT_ARGUMENTS = {
    "bin_particles": (6, 7),
    "bin_fields": (10, 11, 12),
    "bin_particles_and_faces": (6, 7),
    "split_to_particles": (5, 6),
    "split_to_particles_general": (6, 7),
}
