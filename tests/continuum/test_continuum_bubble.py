"""Physics of the front-frame bubble model (continuum/bubble.py, SPEC §4–5).

Conservation, both jump conditions, the analytic diffusion limit, observed convergence
order, mesh and boundary independence, and the damping/amplification trends.
"""
import math

import numpy as np
import pytest

from continuum import bubble
from continuum.bubble import run_bubble, run_bubble_batch
from continuum.params import BubbleParams
from continuum.validate import ParameterError

SHORT = dict(duration_s=10e-3, snapshot_times_s=(0.0, 5e-3, 10e-3), transient_s=3e-3)


@pytest.fixture(scope="module")
def paper_run():
    return run_bubble(BubbleParams())


def test_grain_deficit_is_conserved(paper_run):
    deficit = paper_run.deficit_integral_m
    assert deficit[0] > 0.0
    assert np.max(np.abs(deficit - deficit[0])) / deficit[0] <= 1e-8
    # independent check from the stored profiles: ∫(c_max − c) dξ at every snapshot
    dxi = paper_run.params.mesh_m
    for c in paper_run.particle_fraction:
        assert np.sum(paper_run.params.c_max - c) * dxi == pytest.approx(deficit[0], rel=1e-8)


def test_air_jump_condition_holds_at_every_step(paper_run):
    # the residual the kernel records after every step, relative to v⁺
    assert paper_run.jump_residual_rel.size == paper_run.time_s.size
    assert np.max(np.abs(paper_run.jump_residual_rel[1:])) < 1e-9
    # and the physical content, recomputed from the profiles with an independent
    # estimate (quadratic least-squares fits over 6 nodes on each side of the front):
    # (K/η_a)(∂p/∂ξ|₊ − ∂p/∂ξ|₋) = v⁺, i.e. the total volume flux is continuous
    prm = paper_run.params
    nf = prm.n_cells_above
    xi = paper_run.xi_node_m
    for k in range(1, len(paper_run.snapshot_times_s)):
        p = paper_run.pressure_pa[k]
        above = np.polyfit(xi[nf - 5:nf + 1], p[nf - 5:nf + 1], 2)
        below = np.polyfit(xi[nf:nf + 6], p[nf:nf + 6], 2)
        grad_above = np.polyval(np.polyder(above), 0.0)
        grad_below = np.polyval(np.polyder(below), 0.0)
        v_plus = bubble.front_state(paper_run.particle_fraction[k],
                                    paper_run.grain_velocity_m_s[k], nf,
                                    bubble.SCHEME_CODES[prm.advection_scheme])[1]
        flux_jump = prm.permeability_m2 / prm.air_viscosity_pa_s * (grad_above - grad_below)
        assert flux_jump == pytest.approx(v_plus, rel=0.03)


def test_grain_jump_condition_sets_the_front_velocity(paper_run):
    prm = paper_run.params
    nf = prm.n_cells_above
    scheme = bubble.SCHEME_CODES[prm.advection_scheme]
    for k, t in enumerate(paper_run.snapshot_times_s):
        c_plus, v_plus = bubble.front_state(paper_run.particle_fraction[k],
                                            paper_run.grain_velocity_m_s[k], nf, scheme)
        v_bf = np.interp(t, paper_run.time_s, paper_run.front_velocity_m_s)
        # (v⁺ − v_bf) c⁺ = −v_bf c_max
        assert (v_plus - v_bf) * c_plus == pytest.approx(-v_bf * prm.c_max, rel=1e-6)
        # static packing below the front, exactly
        assert np.all(paper_run.particle_fraction[k][nf:] == prm.c_max)
        assert np.all(paper_run.grain_velocity_m_s[k][nf:] == 0.0)
    # the front position is the time integral of v_bf (explicit Euler: left sums)
    z = np.concatenate(([0.0], np.cumsum(paper_run.front_velocity_m_s[:-1]
                                         * np.diff(paper_run.time_s))))
    assert np.allclose(z, paper_run.front_z_m, rtol=1e-9, atol=1e-12)
    assert paper_run.front_velocity_m_s[0] == pytest.approx(-3e-3 * 0.629 / 1e-3, rel=1e-3)


def test_static_pressure_matches_the_heat_kernel():
    # v ≡ 0 (J = 0, no grain motion): ∂p/∂t = D ∂²p/∂ξ² (SPEC §4.6). A Gaussian dip
    # centred ON the front node, so the front treatment is part of what is tested.
    n, nf, dxi = 700, 350, 2e-3
    K, eta, gamma, p0, c_max = 20e-12, 1.85e-5, 1.4, 1e5, 0.63
    D = gamma * p0 * K / ((1.0 - c_max) * eta)
    sigma0, amp, t_end = 0.03, -600.0, 20e-3
    xi = (np.arange(n + 1) - nf) * dxi
    p_init = p0 + amp * np.exp(-xi ** 2 / (2 * sigma0 ** 2))
    p_init[0] = p_init[-1] = p0
    c_init = np.full(n, c_max)
    c_init[:nf] = c_max - 1e-6           # a bubble in name only: c⁺ < c_max, v⁺ = 0
    v_init = np.zeros(n)
    snaps = np.array([t_end])
    sc, sv, sp = np.empty((1, n)), np.empty((1, n)), np.empty((1, n + 1))
    hist = np.empty((20000, bubble.N_HIST))
    rows, status = bubble.integrate_bubble(c_init, v_init, p_init, nf, dxi, t_end, snaps,
                                           0.0, K, c_max, gamma, p0, eta, 9.81, 2500.0,
                                           False, True, 0.8, bubble.SCHEME_CODES["second_order"],
                                           sc, sv, sp, hist)
    assert status == 0
    assert np.all(sv == 0.0)
    sigma2 = sigma0 ** 2 + 2.0 * D * t_end
    exact = p0 + amp * math.sqrt(sigma0 ** 2 / sigma2) * np.exp(-xi ** 2 / (2 * sigma2))
    err = np.max(np.abs(sp[0] - exact)) / abs(amp * math.sqrt(sigma0 ** 2 / sigma2))
    assert err < 0.01
    # the front node obeys the same diffusion as its neighbours
    assert abs(sp[0][nf] - exact[nf]) / abs(exact[nf] - p0) < 0.01


def _outputs(result):
    s = result.summary()
    return np.array([s["distance_m"], s["pressure_min_final_pa"], s["front_speed_final_m_s"],
                     s["velocity_ratio"]])


def test_observed_order_in_time_is_one():
    # explicit Euler: halving the safety factor halves dt and the error
    runs = run_bubble_batch([BubbleParams(**SHORT)])  # warm the parallel kernel
    del runs
    f = [_outputs(run_bubble(BubbleParams(safety_factor=s, **SHORT))) for s in (0.8, 0.4, 0.2)]
    order = np.log2(np.abs(f[0] - f[1]) / np.abs(f[1] - f[2]))
    assert np.all((order > 0.8) & (order < 1.2)), order
    # and the time-step error at the default step is negligible
    assert np.all(np.abs(f[0] - f[2]) / np.abs(f[2]) < 1e-3)


# meshes that divide a 1.0 m + 0.5 m domain (the order test's own, shorter runs)
ORDER_DOMAIN = dict(domain_length_m=1.5, domain_above_front_m=1.0, **SHORT)


@pytest.mark.parametrize("scheme, lo, hi", [("second_order", 1.6, 2.6), ("upwind_cv", 0.8, 1.3)])
def test_observed_order_in_space(scheme, lo, hi):
    # 2.5 / 1.25 / 0.625 mm: the default scheme is second order (limited κ = 1/3 faces,
    # centred p, second-order front); with upwind c and v the error is first order
    keys = ("distance_m", "pressure_min_final_pa")
    f = [run_bubble(BubbleParams(mesh_m=m, advection_scheme=scheme, **ORDER_DOMAIN)).summary()
         for m in (2.5e-3, 1.25e-3, 6.25e-4)]
    f = np.array([[s[k] for k in keys] for s in f])
    order = np.log2(np.abs(f[0] - f[1]) / np.abs(f[1] - f[2]))
    assert np.all((order > lo) & (order < hi)), order


def _far_field_deficit(result):
    """max |c_max − c| more than 0.4 m above the front at the last snapshot."""
    far = result.xi_cell_m < -0.4
    return float(np.max(np.abs(result.params.c_max - result.particle_fraction[-1][far])))


@pytest.mark.slow
def test_mesh_convergence_of_the_amplification():
    # The paper's run, ΔA_p/Δz at 2 / 1 / 0.5 / 0.25 mm. Only a scheme with upwind c and v
    # runs at every mesh (the J closure grows short waves as √k, see continuum/bubble.py;
    # upwind's numerical grain diffusion w dξ/2 keeps the round-off from growing), so it
    # gives the mesh-converged value: first order, Richardson-extrapolated. Measured
    # (2026-12): 117.77, 115.28, 114.11, 113.57 Pa/m, order 1.1, limit 113.1 Pa/m.
    meshes = (2e-3, 1e-3, 5e-4, 2.5e-4)
    runs = [run_bubble(BubbleParams(mesh_m=m, advection_scheme="upwind_cv")) for m in meshes]
    table = np.array([r.amplification_pa_per_m for r in runs])
    # far above the bubble (> 0.4 m above the front) only the initial tail is left:
    # sech(0.4/0.05)·1e-3 ≈ 7e-7 — the finest upwind run has grown nothing there
    assert _far_field_deficit(runs[-1]) < 1e-6
    assert np.all(np.diff(table) < 0.0), table                # monotone approach
    d1, d2 = table[1] - table[2], table[2] - table[3]
    order = math.log2(d1 / d2)
    assert 0.8 < order < 1.4, table
    converged = table[3] - d2 / (d1 / d2 - 1.0)
    # the default (second-order) scheme at the paper's 2 mm, and at 1 mm: within 1 %
    # of the converged value (the requirement is 3 %; measured 0.01 % and 0.2 %)
    for mesh in (2e-3, 1e-3):
        amp = run_bubble(BubbleParams(mesh_m=mesh)).amplification_pa_per_m
        assert amp == pytest.approx(converged, rel=0.01), (mesh, amp, converged)
    # the J closure's short-wave growth (σ² = i k c J g, bubble.py): the second-order
    # scheme's dissipation ∝ dξ³ no longer holds the round-off at 0.5 mm (measured far-field
    # deficit 7e-3, ten times the bubble's own), which is why the table uses upwind c, v
    spoiled = run_bubble(BubbleParams(mesh_m=5e-4))
    assert _far_field_deficit(spoiled) > 1e-4
    # the former scheme (everything upwind) is ≈ 10 % off at 2 mm: the error this fixes
    old = run_bubble(BubbleParams(advection_scheme="first_order")).amplification_pa_per_m
    assert (converged - old) / converged > 0.08


def test_paper_run_at_1mm_close_to_2mm(paper_run):
    fine = run_bubble(BubbleParams(mesh_m=1e-3))
    a, b = paper_run.summary(), fine.summary()
    for key in ("distance_m", "front_speed_final_m_s", "pressure_min_final_pa",
                "velocity_ratio", "deficit_ratio", "amplification_pa_per_m"):
        assert a[key] == pytest.approx(b[key], rel=0.005), key


def test_results_do_not_depend_on_the_domain_or_the_tail_cutoff(paper_run):
    ref = paper_run.summary()
    variants = [
        BubbleParams(domain_length_m=2.0, domain_above_front_m=1.3),   # both ends moved
        BubbleParams(domain_length_m=1.4, domain_above_front_m=1.1),   # less room below
        BubbleParams(domain_length_m=2.0, domain_above_front_m=1.5, tail_cutoff=1e-11),
    ]
    for prm in variants:
        s = run_bubble(prm).summary()
        for key in ("amplification_pa_per_m", "distance_m", "pressure_min_final_pa",
                    "velocity_ratio", "deficit_ratio", "front_speed_final_m_s"):
            assert s[key] == pytest.approx(ref[key], rel=1e-3), (prm, key)


def _run_hard_cut(prm, level):
    """Run ``prm`` from its initial profiles with the tail cut hard at ``level`` of the
    peak (c = c_max, v = 0, δp = 0 above the cut): returns the kernel's (rows, status)."""
    c0, v0, p0 = bubble.initial_profiles(prm)
    cut = (prm.c_max - c0) < level * prm.deficit_amplitude
    cut[prm.n_cells_above:] = False
    c0 = np.where(cut, prm.c_max, c0)
    v0 = np.where(cut, 0.0, v0)
    n = prm.n_cells
    snaps = np.asarray(prm.snapshot_times_s)
    sc, sv = np.empty((snaps.size, n)), np.empty((snaps.size, n))
    sp = np.empty((snaps.size, n + 1))
    hist = np.empty((60_000, bubble.N_HIST))
    rows, status = bubble.integrate_bubble(
        c0, v0, p0, prm.n_cells_above, prm.mesh_m, prm.duration_s, snaps, prm.J,
        prm.permeability_m2, prm.c_max, prm.gamma, prm.p0_pa, prm.air_viscosity_pa_s,
        prm.gravity_m_s2, prm.grain_density_kg_m3, False, True, prm.safety_factor,
        bubble.SCHEME_CODES[prm.advection_scheme], sc, sv, sp, hist)
    return hist[:rows], status


def test_a_truncated_tail_is_the_known_trap():
    # Cutting the 1/cosh tail hard at 1 % (0.26 m above the front) puts a step in the
    # packing; the J closure grows it (short waves fastest) on its way down to the front,
    # and the run stops being the bubble's: with the second-order scheme the step's
    # growth overtakes the bubble (deficit > 10 δc) and the run fails before 27 ms (the
    # former upwind scheme degenerated at 26 ms). This is why the default tail is tapered
    # smoothly to zero at 1e-7 and the domain is checked to hold it.
    prm = BubbleParams()
    hist, status = _run_hard_cut(prm, 1e-2)
    assert status != bubble._OK
    assert hist[-1, bubble.H_TIME] < prm.duration_s
    assert hist[-1, bubble.H_DEFMAX] > 10.0 * prm.deficit_amplitude
    # before the step arrives the run is still the untruncated one
    early = BubbleParams(duration_s=12e-3, snapshot_times_s=(0.0, 12e-3), transient_s=4e-3)
    hist, status = _run_hard_cut(early, 1e-2)
    assert status == bubble._OK
    reference = run_bubble(early)
    assert hist[-1, bubble.H_FRONT_Z] == pytest.approx(reference.front_z_m[-1], rel=1e-3)


def test_zero_J_damps(paper_run):
    s = run_bubble(BubbleParams(J=0.0)).summary()
    assert s["amplification_pa_per_m"] < 0.0
    # nothing accelerates: max v never exceeds its start, and falls as the front eats
    # the peak
    s_run = run_bubble(BubbleParams(J=0.0))
    assert np.max(s_run.velocity_max_m_s) <= s_run.velocity_max_m_s[0] * (1.0 + 1e-9)
    assert s["velocity_ratio"] < 1.0 and s["velocity_ratio_final"] < 1.0
    assert paper_run.summary()["amplification_pa_per_m"] > 0.0     # J = 450 amplifies


def test_amplification_grows_with_J_and_falls_with_K():
    base = BubbleParams()
    js = np.linspace(0.0, 500.0, 11)
    ks = np.linspace(0.5, 4.0, 8) * 20e-12
    by_j = run_bubble_batch([base.replace(J=float(j)) for j in js])
    by_k = run_bubble_batch([base.replace(permeability_m2=float(k)) for k in ks])
    amp_j = np.array([r.amplification_pa_per_m for r in by_j])
    amp_k = np.array([r.amplification_pa_per_m for r in by_k])
    assert np.all(np.diff(amp_j) > 0.0), amp_j
    assert np.all(np.diff(amp_k) < 0.0), amp_k
    assert amp_j[0] < 0.0 < amp_j[-1]
    assert amp_k[0] > 0.0 > amp_k[-1]
    speeds = np.array([abs(r.front_velocity_m_s[-1]) for r in by_j])
    assert np.all(np.diff(speeds) > 0.0)


def test_batch_reproduces_single_runs():
    prms = [BubbleParams(J=300.0, **SHORT), BubbleParams(c_max=0.61, **SHORT)]
    batch = run_bubble_batch(prms)
    for prm, res in zip(prms, batch):
        single = run_bubble(prm)
        assert np.array_equal(single.front_z_m, res.front_z_m)
        assert np.array_equal(single.pressure_pa, res.pressure_pa)


def test_batch_returns_input_order_whatever_the_run_lengths():
    # K sets the step count, so the batch runs these longest first (K = 40e-12 first);
    # two share a c_max and so their initial profiles
    prms = [BubbleParams(permeability_m2=k, c_max=c, **SHORT)
            for k, c in ((10e-12, 0.63), (40e-12, 0.61), (20e-12, 0.63))]
    batch = run_bubble_batch(prms)
    for prm, res in zip(prms, batch):
        assert res.params == prm
        single = run_bubble(prm)
        assert np.array_equal(single.front_z_m, res.front_z_m)
        assert np.array_equal(single.pressure_pa, res.pressure_pa)
        assert res.amplification_pa_per_m == single.amplification_pa_per_m


def test_batch_refuses_mixed_grids():
    with pytest.raises(ParameterError, match="mesh_m"):
        run_bubble_batch([BubbleParams(), BubbleParams(mesh_m=1e-3)])


def test_result_dict_has_the_documented_keys(paper_run):
    d = paper_run.to_dict()
    assert set(d) == {"params", "summary", "snapshots", "series"}
    assert len(d["snapshots"]["pressure_pa"]) == 5
    assert len(d["snapshots"]["pressure_pa"][0]) == 701
    assert len(d["series"]["time_s"]) <= 1001
    assert d["series"]["time_s"][-1] == pytest.approx(27e-3)


def test_paper_run_regression(paper_run):
    # stored outputs of the default run (2026-12, the second-order scheme), at physical
    # tolerance: a change here means the model or a default changed — say so in the log
    s = paper_run.summary()
    stored = {"amplification_pa_per_m": 113.127, "velocity_ratio": 6.98483,
              "deficit_ratio": 1.08139, "distance_m": 0.316287,
              "front_speed_final_m_s": 12.0889, "pressure_min_final_pa": -411.397}
    for key, value in stored.items():
        assert s[key] == pytest.approx(value, rel=1e-4), key
    assert s["n_steps"] == pytest.approx(7281, abs=5)


def test_amplification_definitions_on_known_curves():
    t = np.linspace(0.0, 0.027, 500)
    s = 10.0 * t                                     # front rises at 10 m/s
    rising = 300.0 + 50.0 * s                        # |A_p| grows by 50 Pa/m
    for definition in ("fit", "secant", "max_slope", "max_abs_slope"):
        assert bubble.amplification(t, s, rising, 9e-3, definition, 0.01) == \
            pytest.approx(50.0, rel=1e-6)
    falling = 300.0 - 80.0 * s
    assert bubble.amplification(t, s, falling, 9e-3, "fit", 0.01) == pytest.approx(-80.0)
    assert bubble.amplification(t, s, falling, 9e-3, "max_slope", 0.01) == pytest.approx(-80.0)
    assert bubble.amplification(t, s, falling, 9e-3, "max_abs_slope", 0.01) == pytest.approx(80.0)
    # a transient before the cut does not count
    bumped = rising + np.where(t < 5e-3, 200.0 * (5e-3 - t) / 5e-3, 0.0)
    assert bubble.amplification(t, s, bumped, 9e-3, "fit", 0.01) == pytest.approx(50.0)
    # a front that hardly moves after the cut: undefined, not a number
    assert math.isnan(bubble.amplification(t, 1e-3 * s, rising, 9e-3, "fit", 0.01))


def test_amplitude_ratios_can_show_damping(paper_run):
    # max after the transient / initial and final / initial (t = 0 no longer counts, so a
    # depression that shrinks reads < 1): at the defaults |A_p| falls from the initial
    # 600 Pa (the paper's amplitude, not a state of the model) to ≈ 410 Pa
    s = paper_run.summary()
    assert s["pressure_ratio_final"] == pytest.approx(
        s["pressure_min_final_pa"] / s["pressure_min_initial_pa"], rel=1e-12)
    assert s["pressure_ratio_final"] <= s["pressure_ratio"] < 1.0
    late = paper_run.time_s >= paper_run.params.transient_s
    assert s["velocity_ratio"] == pytest.approx(
        np.max(paper_run.velocity_max_m_s[late]) / paper_run.velocity_max_m_s[0], rel=1e-12)
    assert s["velocity_ratio"] > 1.0                   # the grains do accelerate
    # where the maxima are reached lies within the distance travelled
    for key in ("velocity_max_distance_m", "pressure_max_distance_m", "deficit_max_distance_m"):
        assert 0.0 < s[key] <= s["distance_m"] + 1e-12, key
