"""Coupled DEM + air through dem's real run path (LIGGGHTS): the [air] table builds the hook,
the fields file honours the contract, the bin force balance holds in the engine's own arrays,
and opening the outlet makes the pressure drop (SPEC §2: suction while the grains flow)."""
import numpy as np
import pandas as pd
import pytest

from validation.sections import config_from_mapping


@pytest.mark.engine
@pytest.mark.slow
def test_coupled_section_writes_fields_and_pressure_drops(tmp_path):
    from validation.sections import run_section

    cfg = config_from_mapping({
        "geometry": {"section_length_m": 3e-3},
        "protocol": {"static_s": 1e-4, "flow_s": 6e-4, "settle_min_s": 0.004,
                     "settle_check_s": 1e-3, "settle_velocity_m_s": 0.02},
        "output": {"snapshot_interval_s": 0.0},
        "air": {"permeability_scale": 0.01, "sample_interval_s": 2e-5,
                "probe_depths_m": [0.001, 0.002]},
    })
    summary = run_section(cfg, tmp_path / "run", cache_dir=tmp_path / "cache")
    air = summary["air"]
    assert air["n_refresh"] > 500                       # N = 1: refreshed every step
    assert air["coupling_interval"]["ok"]
    f = np.load(tmp_path / "run" / "fields.npz")
    nt, nz = f["particle_fraction"].shape
    assert f["z_m"].shape == (nz,) and f["time_s"].shape == (nt,)
    for key in ("grain_velocity_m_s", "pressure_pa"):
        assert f[key].shape == (nt, nz)
    assert f["air_flux_m_s"].shape == (nt, nz + 1)
    assert float(f["bin_width_m"]) * nz == pytest.approx(float(f["section_length_m"]))
    for key in ("p0_pa", "tube_radius_m", "grain_density_kg_m3", "outlet_z_m",
                "outlet_open_time_s"):
        assert f[key].shape == ()
    np.testing.assert_allclose(f["probe_z_m"], [0.001, 0.002])
    t_open = float(f["outlet_open_time_s"])
    assert t_open == pytest.approx(summary["outlet_open_time_s"], abs=2e-6)
    c = f["particle_fraction"]
    assert 0.45 < np.median(c[0]) < 0.66
    # after opening, the grains move down and the air pressure in the lower half drops
    after = f["time_s"] > t_open + 3e-4
    assert np.mean(f["grain_velocity_m_s"][after][:, nz // 2:]) > 0
    assert np.min(f["pressure_pa"][after]) < f["p0_pa"] - 1.0
    probes = pd.read_csv(tmp_path / "run" / "probes.csv")
    assert list(probes.columns) == ["time_s", "p_P1_pa", "p_P2_pa", "c_slice_S1", "q_air_top_m_s",
                                    "outlet_mass_flow_kg_s", "q_m_s"]
    assert len(probes) == nt


@pytest.mark.engine
@pytest.mark.slow
def test_compiled_force_moves_the_beads_as_liggghts_implicit_fix(tmp_path, monkeypatch):
    """The air force through the compiled linear force (dem/callback.py, with the deck's
    gravity folded in) and through LIGGGHTS' own couple/cfd/force/implicit plus fix gravity
    are the same arithmetic, the weight added at another point of each bead's force sum: a
    coupled run of an opening section gives the same binned fields and pressures to round-off
    (measured: c and v̄ bit-identical, p within 1e-15 relative)."""
    from validation.sections import run_section

    cfg = config_from_mapping({
        "geometry": {"section_length_m": 3e-3},
        "protocol": {"static_s": 5e-5, "flow_s": 3e-4, "settle_min_s": 0.004,
                     "settle_check_s": 1e-3, "settle_velocity_m_s": 0.02},
        "output": {"snapshot_interval_s": 0.0},
        "air": {"permeability_scale": 0.01, "sample_interval_s": 2e-5},
    })
    fields = {}
    for native in ("1", "0"):
        monkeypatch.setenv("GRANPIPE_NATIVE", native)
        summary = run_section(cfg, tmp_path / f"run{native}", cache_dir=tmp_path / "cache")
        assert summary["air"]["force_fix"] == ("compiled linear force (fix external)"
                                               if native == "1" else "couple/cfd/force/implicit")
        fields[native] = np.load(tmp_path / f"run{native}" / "fields.npz")
    a, b = fields["1"], fields["0"]
    assert np.min(a["pressure_pa"]) < float(a["p0_pa"]) - 1.0      # the air did act
    assert np.max(a["grain_velocity_m_s"]) > 1e-3                   # and the grains moved
    for key in ("particle_fraction", "grain_velocity_m_s", "pressure_pa"):
        np.testing.assert_allclose(a[key], b[key], rtol=1e-12, atol=0.0)
