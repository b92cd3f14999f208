"""Real LIGGGHTS section runs on tiny systems: packing, discharge, jamming, determinism, decks.

Tiny on purpose (CI budget): 1–3 mm sections, E = 1e6 Pa (dt ×3.2 against the default 1e7;
at these stresses, < 50 Pa, the overlap stays < 0.2 % of d, so packing and discharge are
insensitive to it — see dem/config.py). Larger systems: benchmarks/dem.py, examples/.
"""
import csv
import json
import math
import subprocess

import meshio
import numpy as np
import pytest

from dem.config import config_from_mapping
from dem.deck import build_deck
from dem.launcher import launch_section

pytestmark = [pytest.mark.engine, pytest.mark.slow]

SOFT = {"youngs_modulus_pa": 1e6, "wall_youngs_modulus_pa": 1e6}


def tiny(section_m=3e-3, aperture_m=1.5e-3, flow_s=0.025, seed=12345, **extra):
    tables = {"material": dict(SOFT), "geometry": {"section_length_m": section_m, "aperture_m": aperture_m,
                                                   "headroom_m": 2e-3},
              "protocol": {"flow_s": flow_s, "static_s": 4e-3, "seed": seed},
              "output": {"snapshot_interval_s": 0.01, "flow_sample_interval_s": 1e-3}}
    for table, values in extra.items():
        tables.setdefault(table, {}).update(values)
    return config_from_mapping(tables, load_extensions=False)


def beverloo_q_m_s(aperture_m, d_m=175e-6, phi=0.58, c=0.58, k=1.5, rho=2500.0, R=1.5e-3):
    """Beverloo: F_m = C ρ φ √g (D − k d)^{5/2}; q = F_m / (ρ π R²)."""
    w = c * rho * phi * math.sqrt(9.81) * max(aperture_m - k * d_m, 0.0) ** 2.5
    return w / (rho * math.pi * R ** 2)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("packings")


@pytest.fixture(scope="module")
def wide(tmp_path_factory, cache):
    """3 mm section, δ = 1.5 mm ≈ 8.6 d: plugged 4 ms, then 25 ms of flow."""
    run_dir = tmp_path_factory.mktemp("wide")
    cfg = tiny()
    return cfg, run_dir, launch_section(cfg, run_dir, cache_dir=cache)


def test_packing_fraction(wide):
    _, _, s = wide
    phi = s["settled"]["packing_fraction"]
    # measured over 5 seeds (12345, 1–4): φ = 0.5738–0.5775, mean 0.5760, sd 0.0014; a poured
    # μ = 0.4 bed sits between random loose (0.55) and random close (0.64) packing. ±8 sd:
    assert 0.565 <= phi <= 0.587, phi
    assert s["settled"]["n_beads"] > 0.9 * s["n_beads_requested"]
    assert s["settled_bulk_vrms_m_s"] < 2e-3                # the settle criterion (dem/run.py)
    assert s["settled_z_max_m"] < build_deck(wide[0]).settle_ceiling_m


def test_plugged_holds_open_flows_beverloo(wide):
    cfg, run_dir, s = wide
    out = s["outlet"]
    assert out["mass_out_while_plugged_kg"] == 0.0
    q = out["mean_q_m_s"]
    q_bev = beverloo_q_m_s(cfg.geometry.aperture_m)
    # measured over 5 seeds: q / q_Beverloo(C = 0.58, k = 1.5) = 1.162–1.212, mean 1.181, sd
    # 0.020 (the 25 ms window holds ≈ 1.3k outflowing beads: ≈ 3 % counting noise). The 18 %
    # above Beverloo is within its constants' spread (C 0.55–0.65, k 1.4–1.6 give ±15 %) and
    # is this model's; ±6 sd around the mean:
    assert 1.06 * q_bev < q < 1.30 * q_bev, (q / q_bev, q, q_bev)
    # recycling keeps N constant: the count at the end of the flow is the count before it
    assert s["n_beads_end"] == s["settled"]["n_beads"] == s["n_beads_requested"]
    # base load of a short column (3 mm ≈ λ): most, but not all, of the weight
    ratio = s["settled"]["apparent_mass_ratio"]
    # measured over 5 seeds: 0.934–0.965, mean 0.956, sd 0.012 (Janssen with K_J ≈ 0.6, μ_w = 0.4,
    # H ≈ 3 mm gives 0.77 when fully mobilised; a plugged, poured bed is not: the wall carries
    # only a few %). Mean − 6 sd; above 1 only by the noise of the mesh load (≈ 2 %):
    assert 0.88 < ratio < 1.02, ratio


def test_run_directory_outputs(wide):
    cfg, run_dir, s = wide
    assert (run_dir / "deck.liggghts").read_text() == build_deck(cfg).text()
    assert "ERROR" not in (run_dir / "log.liggghts").read_text()
    rows = list(csv.DictReader(open(run_dir / "outlet_flow.csv")))
    assert list(rows[0]) == ["time_s", "mass_out_kg", "mass_flow_kg_s", "q_m_s", "base_load_n"]
    m = np.array([float(r["mass_out_kg"]) for r in rows])
    assert np.all(np.diff(m) >= 0) and m[-1] > 0
    pvd = (run_dir / "particles.pvd").read_text()
    files = [f.split('"')[0] for f in pvd.split('file="')[1:]]
    assert len(files) >= 3
    snap = meshio.read(run_dir / files[-1])
    assert len(snap.points) == s["settled"]["n_beads"]
    assert set(snap.point_data) >= {"id", "radius_m", "velocity_m_s"}
    assert json.loads((run_dir / "summary.json").read_text())["outlet"]["mean_q_m_s"] == pytest.approx(
        s["outlet"]["mean_q_m_s"])
    assert not list(run_dir.glob(".*tmp*"))


def test_deck_with_binary_gives_same_bed(wide, tmp_path):
    cfg, run_dir, _ = wide
    deck = build_deck(cfg)
    deck.write(tmp_path)
    (tmp_path / "deck_settle.liggghts").write_text(deck.text(stop_after_settle=True))
    subprocess.run(["liggghts", "-in", "deck_settle.liggghts", "-log", "log.liggghts", "-screen", "screen.txt"],
                   cwd=tmp_path, check=True, timeout=300)
    dump = np.loadtxt(tmp_path / "settled.dump", skiprows=9)
    ref = np.load(run_dir / "settled.npz")
    assert np.array_equal(dump[:, 0].astype(int), ref["ids"])
    # the same settle decision (same number of chunks) …
    log = (tmp_path / "log.liggghts").read_text()
    settle_steps = wide[2]["settle_steps"]
    assert f"settle stopped at step {settle_steps + 1} " in log
    # … and the same bed: measured max deviation 5e-9 m (3e-5 d); not bitwise (the library in
    # a Python process and the binary differ in the last bits somewhere), so allow 1e-3 d
    assert np.allclose(dump[:, 3:6], ref["positions_m"], rtol=0, atol=1.75e-7)


def test_cached_start_is_the_same_bed(wide, cache, tmp_path):
    cfg, run_dir, _ = wide
    again = config_from_mapping({**cfg.to_mapping(), "protocol": {**cfg.to_mapping()["protocol"], "flow_s": 0.0}},
                                load_extensions=False)
    s = launch_section(again, tmp_path, cache_dir=cache)
    assert s["from_cache"]
    a, b = np.load(run_dir / "settled.npz"), np.load(tmp_path / "settled.npz")
    assert np.array_equal(a["positions_m"], b["positions_m"])


def test_small_aperture_jams(wide, tmp_path, cache):
    """δ ≈ 2.5 d jams where δ ≈ 8.6 d (the `wide` run) flows; the aperture series against
    Beverloo's (D − k d)^{5/2} is in benchmarks/dem.py (too long for CI)."""
    _, _, s_wide = wide
    q_wide = s_wide["outlet"]["mean_q_m_s"]
    small = tiny(section_m=1.5e-3, aperture_m=0.44e-3, flow_s=0.015,
                 geometry={"allow_small_aperture": True})
    s_small = launch_section(small, tmp_path / "small", cache_dir=cache)
    q_small = s_small["outlet"]["mean_q_m_s"]
    assert q_small < 0.05 * q_wide, (q_small, q_wide)   # jammed (a few beads may escape first)
    assert s_small["outlet"]["mass_out_total_kg"] < 0.02 * s_wide["outlet"]["mass_out_total_kg"]


def test_same_seed_same_result(tmp_path):
    """Two independent worker processes, same config and seed: bit-identical beds and flow."""
    cfg = tiny(section_m=1e-3, flow_s=0.003, protocol={"static_s": 1e-3, "settle_min_s": 0.01})
    runs = []
    for name in ("a", "b"):
        s = launch_section(cfg, tmp_path / name, use_cache=False, hook_paths=["dem.hooks:StageRecorder"])
        runs.append((np.load(tmp_path / name / "settled.npz"), s))
    # the hook contract: commands issued (its variable works), start once, stage_started for
    # static then flow, after_steps every interval_steps steps of each stage, finish merged
    rec = runs[0][1]["StageRecorder"]
    assert [st for st, _ in rec["stage_starts"]] == ["static", "flow"]
    assert rec["stage_starts"][1][1] == pytest.approx(runs[0][1]["outlet_open_time_s"])
    steps = np.array([c[0] for c in rec["calls"]])
    assert steps[0] - rec["started_at"][0] == 100 and np.all(np.diff(steps) > 0)
    assert all(c[2] == runs[0][1]["settled"]["n_beads"] for c in rec["calls"])
    static_steps = build_deck(cfg).static_steps
    assert len(steps) == static_steps // 100 + build_deck(cfg).flow_steps // 100
    assert np.array_equal(runs[0][0]["positions_m"], runs[1][0]["positions_m"])
    assert runs[0][1]["outlet"]["mass_out_total_kg"] == runs[1][1]["outlet"]["mass_out_total_kg"]
    # and the seed matters: the insertion differs
    other = build_deck(tiny(section_m=1e-3, seed=777)).fill
    assert other != build_deck(cfg).fill


def test_janssen_screening_with_sliding_wall(tmp_path):
    """Narrow (R = 0.75 mm), flat-bottomed 4 mm (5.6 R) column. Poured and settled, the base
    carries ≳ its weight (wall friction not mobilised); sliding the tube wall up at 1 mm/s
    mobilises it and the base load drops to the Janssen value. K_J from the single height."""
    from dem.janssen import janssen_length_from_ratio

    cfg = config_from_mapping({
        "material": dict(SOFT),
        "geometry": {"tube_radius_m": 0.75e-3, "section_length_m": 4e-3, "aperture_m": 0.5e-3,
                     "allow_small_aperture": True, "cone_half_angle_deg": 90.0, "headroom_m": 2e-3},
        "protocol": {"flow_s": 0.0, "static_s": 10e-3, "wall_shear_m_s": 1e-3},
        "output": {"snapshot_interval_s": 0.0}}, load_extensions=False)
    s = launch_section(cfg, tmp_path, use_cache=False)
    st = s["settled"]
    loads = np.array([float(r["base_load_n"]) for r in csv.DictReader(open(tmp_path / "outlet_flow.csv"))])
    # before sliding: ≈ the full weight (wall friction not mobilised); measured over 5 seeds
    # 0.909–1.004 of it, mean 0.936, sd 0.04 (0.909 at this seed): mean − 2 sd
    assert loads[1] > 0.85 * st["bed_weight_n"]
    ratio = st["apparent_mass_ratio"]                        # end of the sliding stage
    # measured over 5 seeds (12345, 1–4): ratio 0.313–0.386, mean 0.336, sd 0.029; K_J
    # 0.511–0.656, mean 0.608, sd 0.056 (one bed in five packs looser at the wall). Screened
    # (Janssen at H = 5.6 R, λ ≈ 1.5 mm); the bounds are mean ± 3.5 sd, inside the granular
    # K_J ≈ 0.4–0.8 of glass beads:
    assert 0.23 < ratio < 0.44, ratio
    lam = janssen_length_from_ratio(ratio, st["column_length_m"])
    K = cfg.geometry.tube_radius_m / (2 * cfg.material.friction_wall * lam)
    assert 0.41 < K < 0.80, K
    print(f"apparent mass ratio {ratio:.3f}, lambda = {lam * 1e3:.2f} mm, K_J = {K:.2f}")


def test_cohesive_section_packs_dry_then_holds_and_flows(tmp_path):
    """Regression for "Lost atoms" with sjkr: a 1 mm section at E = 1e6 with k = 3e4 J/m³
    (δ_eq ≈ 0.07 R*, inside the limit dem/config.py enforces) fills and settles at k = 0, switches
    cohesion on, holds while plugged and discharges; its packing is shared by another strength."""
    coh = lambda k: {"cohesion_bead_j_m3": k, "cohesion_wall_j_m3": k}  # noqa: E731
    # drop_gap 0.3 mm: beads count as out when they wrap below it, ≈ 6 ms after opening
    cfg = tiny(section_m=1e-3, flow_s=0.01, material=coh(3e4), geometry={"drop_gap_m": 0.3e-3},
               protocol={"static_s": 1e-3, "settle_min_s": 0.01}, output={"snapshot_interval_s": 0.0})
    deck = build_deck(cfg)
    assert deck.fill[0].endswith("cohesionEnergyDensity peratomtypepair 2 0 0 0 0")
    assert deck.cohesion_on[0].endswith("peratomtypepair 2 30000 30000 30000 30000")
    s = launch_section(cfg, tmp_path / "a", cache_dir=tmp_path / "cache")
    assert s["settled"]["n_beads"] == s["n_beads_requested"]      # nothing lost
    assert s["outlet"]["mass_out_while_plugged_kg"] == 0.0 and s["outlet"]["mass_out_total_kg"] > 0
    other = tiny(section_m=1e-3, flow_s=0.0, material=coh(1e4), geometry={"drop_gap_m": 0.3e-3},
                 protocol={"static_s": 1e-3, "settle_min_s": 0.01}, output={"snapshot_interval_s": 0.0})
    assert other.packing_key() == cfg.packing_key()
    assert launch_section(other, tmp_path / "b", cache_dir=tmp_path / "cache")["from_cache"]
    dry = tiny(section_m=1e-3, geometry={"drop_gap_m": 0.3e-3}, protocol={"static_s": 1e-3, "settle_min_s": 0.01})
    assert dry.packing_key() != cfg.packing_key()                 # sjkr in the pair style or not
