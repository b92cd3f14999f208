"""Deck generation and geometry without the engine: commands as data, meshes as numbers."""
import math

import meshio
import numpy as np
import pytest

from dem.config import config_from_mapping
from dem.deck import bead_count, build_deck, section_layout
from dem.geometry import cone_frustum_mesh, cone_height_m, cone_volume_m3, disc_mesh


def _cfg(**tables):
    return config_from_mapping(tables, load_extensions=False)


def test_deck_commands_as_data():
    cfg = _cfg(material={"cohesion_bead_j_m3": 1e5, "cohesion_wall_j_m3": 5e4})
    deck = build_deck(cfg)
    physics = "\n".join(deck.physics)
    assert "pair_style gran model hertz tangential history cohesion sjkr rolling_friction epsd2" in physics
    assert "cohesionEnergyDensity peratomtypepair 2 100000 50000 50000 50000" in physics
    assert f"timestep {cfg.timestep_s:.10g}" in physics
    assert "zcylinder 0.0015" in physics
    assert "thermo_modify lost error norm no flush yes" in physics
    assert "boundary f f p" in deck.header          # periodic z: the recycling feed
    fill = "\n".join(deck.fill)
    assert fill.count("particletemplate/sphere") == 5
    assert "particledistribution/discrete/numberbased" in fill
    assert f"particles_in_region {deck.n_beads}" in fill
    assert deck.open[0] == "unfix meshwall"
    text = deck.text()
    assert text.index("label settle_loop") < text.index("unfix meshwall") < text.rindex("run ")
    # no cohesion → the model is left out (same physics, whitelisted speed)
    assert "cohesion" not in "\n".join(build_deck(_cfg()).physics)
    assert "soft_particles yes" in build_deck(_cfg(material={"youngs_modulus_pa": 1e6})).physics


def test_dense_preparation_deck():
    """Dense: the fill and first settle loop at the reduced friction (no rolling friction)
    and restitution, the material's re-issued, then the same settle loop again from its first
    check; poured: one loop, nothing re-issued."""
    poured = build_deck(_cfg())
    assert poured.settle_finish == ()
    assert not any("coefficientFriction" in c for c in poured.fill)
    assert "\n".join(poured.settle_loop_text()).count("label ") == 2
    deck = build_deck(_cfg(protocol={"preparation": "dense", "preparation_friction": 0.15}))
    reduced = "\n".join(deck.fill[:3])
    assert "coefficientFriction peratomtypepair 2 0.15 0.15 0.15 0.15" in reduced
    assert "coefficientRollingFriction peratomtypepair 2 0 0 0 0" in reduced
    assert "coefficientRestitution peratomtypepair 2 0.5 0.5 0.5 0.5" in reduced
    assert sorted(deck.settle_finish) == sorted(c for c in deck.physics
                                                   if c.startswith(("fix m3 ", "fix m4 ", "fix m5 ")))
    assert "coefficientFriction peratomtypepair 2 0.4 0.4 0.4 0.4" in deck.settle_finish[0]
    loop = deck.settle_loop_text()
    i_restore = loop.index(deck.settle_finish[0])
    assert loop.index("label first_done") < i_restore < loop.index("label settle_loop")
    assert f">= {deck.settle_min_checks} " in loop[3] and '"${settle_i} >= 1 ' in loop[loop.index("label settle_loop") + 2]
    text = deck.text()
    assert text.index("label first_loop") < text.index("label settle_done") < text.index("unfix meshwall")
    # without rolling friction only the sliding friction is reduced and restored
    none = build_deck(_cfg(material={"rolling_model": "none"},
                           protocol={"preparation": "dense", "preparation_restitution": 0.9}))
    assert len(none.settle_finish) == 1 and "coefficientRollingFriction" not in "\n".join(none.fill)


def test_staged_settle_deck():
    """protocol.settle_rayleigh_fraction: fill and first loop at that dt (chunks of the same
    simulated time), the run's dt back, the loop again; fill_velocity_m_s in the insertion."""
    cfg = _cfg(protocol={"settle_rayleigh_fraction": 0.5, "fill_velocity_m_s": 0.4})
    deck = build_deck(cfg)
    assert deck.fill[0] == f"timestep {0.5 * cfg.rayleigh_time_s:.10g}"
    assert deck.settle_finish == (f"timestep {cfg.timestep_s:.10g}",)
    assert deck.settle_first_chunk_steps * cfg.settle_timestep_s == pytest.approx(
        deck.settle_chunk_steps * cfg.timestep_s, rel=2e-3)
    assert abs(deck.settle_min_checks - build_deck(_cfg()).settle_min_checks) <= 1   # rounding
    assert "vel constant 0.0 0.0 -0.4 region fillreg" in "\n".join(deck.fill)
    loop = deck.settle_loop_text()
    assert f"run {deck.settle_first_chunk_steps}" in loop and f"run {deck.settle_chunk_steps}" in loop
    assert loop.index("label first_done") < loop.index(deck.settle_finish[0]) < loop.index("label settle_loop")
    # both, with a dense preparation: the friction and the dt come back together
    both = build_deck(_cfg(protocol={"settle_rayleigh_fraction": 0.5, "preparation": "dense"}))
    assert both.settle_finish[-1].startswith("timestep ") and len(both.settle_finish) == 4
    # the default deck is the unstaged one, with the legacy insertion speed
    plain = build_deck(_cfg())
    assert plain.settle_finish == () and "vel constant 0.0 0.0 -0.1 region" in "\n".join(plain.fill)
    assert not any(c.startswith("timestep") for c in plain.fill)


def test_seed_changes_only_seeds():
    a = build_deck(_cfg(protocol={"seed": 1})).text()
    b = build_deck(_cfg(protocol={"seed": 2})).text()
    diff = [(x, y) for x, y in zip(a.splitlines(), b.splitlines()) if x != y]
    assert diff and all("particle" in x or "insert/pack" in x for x, _ in diff)
    assert build_deck(_cfg(protocol={"seed": 1})).text() == a


def test_layout_and_bead_count():
    cfg = _cfg()
    lay = section_layout(cfg)
    h = (1.5e-3 - 0.75e-3) / math.tan(math.radians(30))
    assert lay.z_cone_top_m == pytest.approx(h)
    assert lay.z_section_top_m == pytest.approx(h + 20e-3)
    assert lay.z_box_top_m >= lay.z_section_top_m + cfg.geometry.headroom_m
    assert lay.z_box_bottom_m == -cfg.geometry.drop_gap_m
    # ≈ 1,600 beads per mm of tube at c = 0.63 (SPEC §6) → ≈ 1,500/mm at 0.6: 20 mm ≈ 30k
    n = bead_count(cfg)
    per_mm = 0.6 * math.pi * 1.5e-3 ** 2 * 1e-3 / cfg.material.mean_volume_m3
    assert n == pytest.approx(per_mm * (20 + cone_volume_m3(1.5e-3, 1.5e-3, 30) / (math.pi * 1.5e-3 ** 2) / 1e-3), abs=1)
    assert 25_000 < n < 35_000


def test_cone_mesh_geometry(tmp_path):
    R, delta, theta = 1.5e-3, 1.0e-3, 30.0
    pts, tri = cone_frustum_mesh(R, delta, theta, n_segments=64)
    radius = np.hypot(pts[:, 0], pts[:, 1])
    assert radius.min() == pytest.approx(delta / 2) and radius.max() == pytest.approx(R)
    assert pts[:, 2].max() == pytest.approx(cone_height_m(R, delta, theta))
    # every vertex lies on the cone r = δ/2 + z tan θ
    assert np.allclose(radius, delta / 2 + pts[:, 2] * math.tan(math.radians(theta)))
    # normals point towards the axis (the beads' side) and upward
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    normal = np.cross(b - a, c - a)
    centre = (a + b + c) / 3
    assert np.all(np.einsum("ij,ij->i", normal[:, :2], centre[:, :2]) < 0)
    assert np.all(normal[:, 2] > 0)
    # flat plate at 90°
    assert cone_height_m(R, delta, 90.0) == 0.0
    dpts, dtri = disc_mesh(1e-3)
    area = 0.5 * np.linalg.norm(np.cross(dpts[dtri[:, 1]] - dpts[dtri[:, 0]], dpts[dtri[:, 2]] - dpts[dtri[:, 0]]), axis=1).sum()
    assert area == pytest.approx(math.pi * 1e-6, rel=0.01)


def test_deck_written_with_meshes(tmp_path):
    deck = build_deck(_cfg())
    path = deck.write(tmp_path)
    assert path.read_text() == deck.text()
    cone = meshio.read(tmp_path / "cone.stl")
    assert np.hypot(cone.points[:, 0], cone.points[:, 1]).max() == pytest.approx(1.5e-3, rel=1e-5)
    assert (tmp_path / "plug.stl").exists()
    assert not list(tmp_path.glob(".*tmp*"))


def test_window_shift_balances_slabs_and_keeps_the_period():
    """MPI balance (Deck.balance_shift_m): the periodic window moves, its period does not,
    and the equal slabs then hold equal loads, within the range that keeps walls and bed in."""
    from dem.deck import balanced_window_shift, slab_counts

    rng = np.random.default_rng(1)
    z = rng.uniform(0.0, 10.0, 4000)                    # a "bed" on [0, 10] in a box [-2, 13]
    s = balanced_window_shift(z, -2.0, 13.0, 2, -1.0, 1.5)
    assert s == pytest.approx(np.median(z) - 5.5, abs=0.01)      # the cut at the median
    n = slab_counts(z, -2.0 + s, 15.0, 2)
    assert abs(n[0] - n[1]) <= 20 and n.sum() == z.size
    assert balanced_window_shift(z, -2.0, 13.0, 2, 0.2, 1.5) == 0.0       # 0, the serial window, is always allowed
    assert balanced_window_shift(z, -2.0, 13.0, 2, -2.0, -0.8) == pytest.approx(-0.8)   # clipped
    assert balanced_window_shift(z, -2.0, 13.0, 1, -1.0, 1.5) == 0.0                    # one rank
    # weights: beads below z = 1 costing 3 each move the cut down
    w = 1.0 + 2.0 * (z < 1.0)
    assert balanced_window_shift(z, -2.0, 13.0, 2, -1.0, 1.5, w) < s
    # positions wrap into the window as LIGGGHTS would
    assert list(slab_counts([13.5, -2.5], -2.0, 15.0, 2)) == [1, 1]


def test_tighten_unshifted_is_the_serial_deck():
    """One rank never shifts: the same commands, so serial runs stay bit for bit."""
    deck = build_deck(_cfg())
    assert deck.tighten_shifted(0.0) == list(deck.tighten)
    shifted = deck.tighten_shifted(2.5e-4)
    assert shifted[:-1] == [*deck.tighten[:-1], "variable box_hi equal v_box_top+0.00025"]
    lo = deck.layout.z_box_bottom_m + 2.5e-4
    assert shifted[-1] == f"change_box all z final {lo:.10g} ${{box_hi}} units box"
    assert deck.balance_shift_m(np.linspace(0.0, 0.02, 100), 1) == 0.0
    # the allowed range keeps the walls (plug, arch zone) and the air column inside the window
    keep_lo, keep_hi, margin = deck.window_keep_m
    assert keep_lo < min(deck.layout.plug_z_m, deck.arch_zone[1]) and keep_hi > deck.layout.z_section_top_m
    z = np.random.default_rng(2).uniform(0.0, deck.layout.z_section_top_m, 3000)
    s = deck.balance_shift_m(z, 2)
    assert keep_hi - deck.box_top_m(z.max()) <= s <= keep_lo - deck.layout.z_box_bottom_m
