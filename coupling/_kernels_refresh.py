"""Source of the fused per-refresh kernel of coupling/hook.py, free of numba (SPEC §4, §6).

What the air hook does at every refresh after the beads are binned, in ONE compiled call: the
air substeps (:func:`coupling._kernels_air.column_step`), the bins' pressure gradients, the
force coefficients and their split to the beads — the interpreter then does no per-bin or
per-substep work. Composed of the same kernels the hook called one by one, so the numbers
are the same, bit for bit (tests/coupling/test_coupling_native.py). Compiled by
coupling/native.py like the other kernel sources; ``KERNEL_IMPORTS`` names the kernels it
calls from the other source modules, which the JIT copy takes from their JIT copies.
"""
from __future__ import annotations

from coupling._kernels_air import (cell_gradients, column_step, end_pressures,
                                   force_coefficients, COLUMN_STEP_ARGUMENTS,
                                   COLUMN_STEP_ARGUMENTS_ANY)
from coupling._kernels_binning import (bin_fields, bin_particles_and_faces, split_to_particles,
                                       split_to_particles_general)


def refresh(dt_s, substeps, bot_p_pa, c, grain_velocity_m_s, w_in_m_s, has_w, bin_area_ratio,
            face_area_ratio, k_fixed_m2, c_floor, grain_diameter_m, k_scale, h_m, eta_pa_s,
            n_exp, p_ref_pa, rho_ref_kg_m3, top_kind, top_p_pa, bot_kind, n_iter,
            phi, k_bin_m2, w_face_m_s, velocity_m_s, mass_kg_m2, p_pa, flux_kg_m2_s,
            gradient_pa_m, x_m, radius_m, slot, lower_volume_m3, two_bins, z_top_m,
            out_a, out_b):
    """``substeps.shape[1]`` air steps of ``dt_s``, then the per-bead force fields.

    Parameters
    ----------
    dt_s : float
        Length of one substep, s.
    substeps : (3, n_sub) float64
        Row 0 (input): the bottom end's pressure in each substep, Pa. Rows 1 and 2 (output):
        after each substep the top face's air mass flux, kg/(m² s), and the top end's
        pressure, Pa (the recorder's top volume flux). n_sub = 0: only the force fields.
    bot_p_pa : float
        The bottom end's pressure after the last substep, Pa (the gradient's).
    c … flux_kg_m2_s
        As :func:`coupling._kernels_air.column_step` (the column's state, written).
    gradient_pa_m : (n,) float64
        Output: ∂p/∂z per bin after the last substep, Pa/m (z down).
    x_m, radius_m, slot, lower_volume_m3, two_bins, z_top_m
        The beads: with ``two_bins`` the split by the binning's slots
        (:func:`split_to_particles`), else by their positions (:func:`split_to_particles_general`).
    out_a, out_b : (n_beads,) float64
        Output: each bead's explicit force a (N, z up: −A_i) and drag coefficient b (N·s/m).

    Returns
    -------
    float
        The smallest air mass after the last substep done, kg/m²; ≤ 0: that substep failed,
        nothing after it was done (the caller raises).
    """
    n_sub = substeps.shape[1]
    smallest = 1.0
    for s in range(n_sub):
        smallest = column_step(dt_s, substeps[0, s], c, grain_velocity_m_s, w_in_m_s, has_w,
                               bin_area_ratio, face_area_ratio, k_fixed_m2, c_floor,
                               grain_diameter_m, k_scale, h_m, eta_pa_s, n_exp, p_ref_pa,
                               rho_ref_kg_m3, top_kind, top_p_pa, bot_kind, n_iter, phi,
                               k_bin_m2, w_face_m_s, velocity_m_s, mass_kg_m2, p_pa,
                               flux_kg_m2_s)
        if not smallest > 0.0:
            return smallest
        p_top, _ = end_pressures(p_pa, w_face_m_s, k_bin_m2, h_m, eta_pa_s, top_kind, top_p_pa,
                                 bot_kind, substeps[0, s])
        substeps[1, s] = flux_kg_m2_s[0]
        substeps[2, s] = p_top
    p_top, p_bot = end_pressures(p_pa, w_face_m_s, k_bin_m2, h_m, eta_pa_s, top_kind, top_p_pa,
                                 bot_kind, bot_p_pa)
    cell_gradients(p_pa, p_top, p_bot, h_m, gradient_pa_m)
    a, b = force_coefficients(c, grain_velocity_m_s, gradient_pa_m, k_bin_m2, eta_pa_s, c_floor)
    for j in range(a.shape[0]):
        a[j] = -a[j]                    # LIGGGHTS z up: F_z = −A − B v_z, a_up = −A
    if two_bins:
        split_to_particles(slot, lower_volume_m3, radius_m, a, b, out_a, out_b)
    else:
        split_to_particles_general(x_m, radius_m, z_top_m, h_m, a, b, out_a, out_b)
    return smallest


def bin_and_refresh(bead_velocity_m_s, cone, bin_volume_m3, tube_area_m2, outlet_q_m_s,
                    dt_s, substeps, bot_p_pa, c, grain_velocity_m_s, w_in_m_s, has_w,
                    bin_area_ratio, face_area_ratio, k_fixed_m2, c_floor, grain_diameter_m,
                    k_scale, h_m, eta_pa_s, n_exp, p_ref_pa, rho_ref_kg_m3, top_kind, top_p_pa,
                    bot_kind, n_iter, phi, k_bin_m2, w_face_m_s, velocity_m_s, mass_kg_m2, p_pa,
                    flux_kg_m2_s, gradient_pa_m, x_m, radius_m, slot, lower_volume_m3, two_bins,
                    z_top_m, out_a, out_b):
    """A whole refresh of a one-rank run in one call: bin the beads into the bins' fields
    (:func:`coupling._kernels_binning.bin_particles_and_faces`, then ``bin_fields`` into ``c``,
    ``grain_velocity_m_s`` and ``w_in_m_s``), then :func:`refresh`. One call instead of three
    from the interpreter, and no array handed back to it (the AOT extension boxes a returned
    array through a pickled dtype). The same kernels in the same order, so the numbers are
    those of the separate calls, bit for bit.

    Parameters
    ----------
    bead_velocity_m_s : (n_beads, 3) float64
        The beads' velocities, m/s (z up), as the binning takes them.
    cone, bin_volume_m3, tube_area_m2
        As :func:`coupling._kernels_binning.bin_fields` (its ratios are the column's).
    outlet_q_m_s : (1,) float64
        Output: the grains' outlet flux that ``bin_fields`` returns, m/s.
    dt_s … out_b
        As :func:`refresh`; ``two_bins`` must be 1 (every bead within two bins: the binning
        that has face sums).

    Returns
    -------
    float
        As :func:`refresh`.
    """
    n_bins = c.shape[0]
    volume, momentum, area, flux = bin_particles_and_faces(x_m, bead_velocity_m_s, radius_m,
                                                           z_top_m, h_m, n_bins, slot,
                                                           lower_volume_m3)
    outlet_q_m_s[0] = bin_fields(volume, momentum, area, flux, 1, cone, bin_volume_m3,
                                 tube_area_m2, bin_area_ratio, face_area_ratio, c,
                                 grain_velocity_m_s, w_in_m_s)
    return refresh(dt_s, substeps, bot_p_pa, c, grain_velocity_m_s, w_in_m_s, has_w,
                   bin_area_ratio, face_area_ratio, k_fixed_m2, c_floor, grain_diameter_m,
                   k_scale, h_m, eta_pa_s, n_exp, p_ref_pa, rho_ref_kg_m3, top_kind, top_p_pa,
                   bot_kind, n_iter, phi, k_bin_m2, w_face_m_s, velocity_m_s, mass_kg_m2, p_pa,
                   flux_kg_m2_s, gradient_pa_m, x_m, radius_m, slot, lower_volume_m3, two_bins,
                   z_top_m, out_a, out_b)


KERNEL_IMPORTS = {name: "coupling._kernels_air" for name in
                  ("cell_gradients", "column_step", "end_pressures", "force_coefficients")}
KERNEL_IMPORTS.update({name: "coupling._kernels_binning" for name in
                       ("bin_fields", "bin_particles_and_faces", "split_to_particles",
                        "split_to_particles_general")})

JIT_OPTIONS = {"refresh": {}, "bin_and_refresh": {}}

# (dt_s, substeps, bot_p_pa, column_step's arguments from c, gradient, x, r, slot, lower,
# two_bins, z_top, out_a, out_b); the second variant takes any strides (LIGGGHTS' implicit fix:
# out_a is the z column of its (n, 3) field)
_REFRESH = ("f8, f8[:, ::1], f8, " + COLUMN_STEP_ARGUMENTS
            + ", f8[::1], f8[:, ::1], f8[::1], intp[::1], f8[::1], intp, f8, f8[::1], f8[::1]")
_REFRESH_ANY = ("f8, f8[:, :], f8, " + COLUMN_STEP_ARGUMENTS_ANY
                + ", f8[:], f8[:, :], f8[:], intp[:], f8[:], intp, f8, f8[:], f8[:]")
# bin_and_refresh: the bead velocities, cone, V_bin, tube area, the outlet flux's cell, then
# refresh's arguments; the second variant, like refresh's, takes LIGGGHTS' implicit fix's
# strided field
NATIVE_SIGNATURES = {
    "refresh": ("f8(" + _REFRESH + ")", "f8(" + _REFRESH_ANY + ")"),
    "bin_and_refresh": ("f8(f8[:, ::1], intp, f8, f8, f8[::1], " + _REFRESH + ")",
                        "f8(f8[:, :], intp, f8, f8, f8[:], " + _REFRESH_ANY + ")")}
# substeps (rows 1, 2), the column's arrays, the gradient, the two force fields
_REFRESH_OUTPUTS = (1,) + tuple(range(22, 30)) + (36, 37)
# and in bin_and_refresh: the outlet flux, the bins' c, v̄ and w, the beads' slots and splits
OUTPUT_ARGUMENTS = {"refresh": _REFRESH_OUTPUTS,
                    "bin_and_refresh": ((4, 8, 9, 10, 37, 38)
                                        + tuple(5 + i for i in _REFRESH_OUTPUTS))}
