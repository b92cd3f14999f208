"""Is the closure local? The non-local deficit and the locality profile on slab columns
integrated with a known closure (validation/synthetic_slabs.py): a local one, and one whose
deficit is averaged over ℓ = 4 mm, each in sections of 10 and 20 mm."""
import math

import numpy as np
import pytest

from validation.closure import ReleaseSettings, locality_profile, nonlocal_deficit
from validation.synthetic_slabs import synthetic_slabs

FAST = ReleaseSettings(n_bootstrap=300)
LENGTHS = (0.0, 2e-3, 4e-3, 8e-3, 1.0)


def test_nonlocal_deficit_by_hand_and_in_its_limits():
    z = np.array([[0.0, 1e-3, 2e-3, 3e-3]])
    d = np.array([[1.0, 0.0, 0.0, 5.0]])
    usable = np.array([[True, True, True, False]])
    out = nonlocal_deficit(d, z, usable, 1e-3)
    e = math.exp(-1.0)
    assert out[0, 1] == pytest.approx(e / (1 + 2 * e), rel=1e-12)
    assert out[0, 0] == pytest.approx(1 / (1 + e + e * e), rel=1e-12)
    assert np.isnan(out[0, 3])                      # not usable: no value, and not averaged
    rng = np.random.default_rng(0)
    z = np.sort(rng.uniform(0, 8e-3, (50, 12)), axis=1)
    d = rng.normal(0, 1e-3, (50, 12))
    usable = rng.random((50, 12)) > 0.2
    d[~usable & (rng.random((50, 12)) > 0.5)] = np.nan
    ok = usable & np.isfinite(d)
    local = nonlocal_deficit(d, z, usable, 1e-9)
    np.testing.assert_allclose(local[ok], d[ok], rtol=1e-12)
    assert np.all(np.isnan(local[~ok]))
    block = nonlocal_deficit(d, z, usable, 1e3)
    mean = np.array([d[i, ok[i]].mean() if ok[i].any() else np.nan for i in range(50)])
    # weights 1 − O(Δz/ℓ) = 1 − 8e-6 at most, on deficits of 1e-3
    np.testing.assert_allclose(block[ok], np.broadcast_to(mean[:, None], d.shape)[ok],
                               rtol=0, atol=2e-8)


def _groups(ell):
    return [("10 mm", [synthetic_slabs(section_length_m=0.010, n_slabs=20,
                                       deficit_length_m=ell, seed=1)]),
            ("20 mm", [synthetic_slabs(section_length_m=0.020, n_slabs=40,
                                       deficit_length_m=ell, seed=2)])]


def test_a_non_local_closure_is_found_and_its_j_recovered():
    prof = locality_profile(_groups(4e-3), LENGTHS, FAST)
    best = prof.best_fit
    assert best.deficit_length_m == 4e-3
    for g in best.groups:
        assert g.j_closure == pytest.approx(450.0, rel=0.05)
        assert g.j_ci[0] < 450.0 < g.j_ci[1]
    assert best.across_groups.p_value > 0.05
    # the local closure on the same columns: J depends on the section, as in the DEM
    local = prof.rows[0]
    assert local.deficit_length_m == 0.0
    assert local.across_groups.p_value < 1e-3
    assert local.r2_cv < best.r2_cv - 0.3


def test_a_local_closure_is_found_local():
    prof = locality_profile(_groups(0.0), LENGTHS, FAST)
    best = prof.best_fit
    assert best.deficit_length_m == 0.0
    for g in best.groups:
        assert g.j_closure == pytest.approx(450.0, rel=0.05)
    # averaging the deficit of a local closure is visibly worse
    assert all(r.r2_cv < best.r2_cv - 0.3 for r in prof.rows[1:])


def test_campaign_page_shows_locality_power_law_and_tables(tmp_path):
    from validation.closure import campaign_closure
    from validation.closure_report import write_campaign_report
    from validation.slabs import save_slabs
    points = []
    for (label, runs) in _groups(4e-3):
        length = float(label.split()[0]) * 1e-3
        d = tmp_path / label.replace(" ", "")
        save_slabs(d, runs[0])
        points.append(({"geometry.section_length_m": length}, [d]))
    out = write_campaign_report(points, tmp_path / "closure.html", FAST)
    page = out.read_text()
    assert 'id="locality"' in page and "Best held-out R² at ℓ = 4 mm" in page
    assert 'id="stability"' in page and 'id="runs"' in page
    # a power law along a star axis: J = 450 at x = 1 and 150 at x = 9 (other parameter at
    # its base value), β = −1/2; the off-axis point is left out
    star = []
    for j, x, other, seed in ((450.0, 1.0, 0, 31), (260.0, 3.0, 0, 32), (150.0, 9.0, 0, 33),
                              (450.0, 1.0, 1, 34)):
        d = tmp_path / f"star{seed}"
        save_slabs(d, synthetic_slabs(j_closure=j, seed=seed, n_cycles=4))
        star.append(({"x": x, "other": other}, [d]))
    camp = campaign_closure(star, FAST)
    assert [row[0] for row in camp.table("x")] == [1.0, 3.0, 9.0]
    law = camp.power_law("x", 81.0)
    assert law.exponent == pytest.approx(-0.5, abs=0.05)
    assert law.j_target_ci[0] < 450.0 / 9 < law.j_target_ci[1]


def test_campaign_figure_takes_a_categorical_parameter(tmp_path):
    from validation.closure import campaign_closure
    from validation.closure_report import campaign_figure
    from validation.slabs import save_slabs
    pts = []
    for prep, seed in (("dense", 41), ("poured", 42)):
        d = tmp_path / prep
        save_slabs(d, synthetic_slabs(seed=seed, n_cycles=4))
        pts.append(({"protocol.preparation": prep}, [d]))
    camp = campaign_closure(pts, FAST)
    assert [r[0] for r in camp.table("protocol.preparation")] == ["dense", "poured"]
    assert len(campaign_figure(camp, "protocol.preparation")) > 1000
