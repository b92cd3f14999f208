"""validation/continuum_fit.py: the bubble model runs with the measured J, c_max and K."""
import numpy as np
import pytest

from continuum.relations import carman_kozeny_permeability, regime_number
from validation.closure import extract_closure
from validation.continuum_fit import compare_with_continuum, dem_permeability
from validation.fronts import detect_fronts
from validation.synthetic import SyntheticParams, synthetic_fields


def test_permeability_prefers_the_coupling_then_carman_kozeny_with_scale():
    f = synthetic_fields(SyntheticParams())
    k, src = dem_permeability(f, 0.6)
    assert k == pytest.approx(float(carman_kozeny_permeability(0.6))) and "Carman" in src
    scaled = f.replace(extra={"permeability_scale": np.float64(0.01)})
    assert dem_permeability(scaled, 0.6)[0] == pytest.approx(0.01 * k)
    coupled = f.replace(summary={"air": {"permeability_bed_m2": 3.0e-13}})
    assert dem_permeability(coupled, 0.6) == (3.0e-13, "coupling (summary.json "
                                                         "permeability_bed_m2)")


def test_comparison_runs_the_model_with_the_measured_parameters():
    f = synthetic_fields(SyntheticParams(sigma_c=1e-3, sigma_v_m_s=1e-3, sigma_p_pa=1.0))
    fronts = detect_fronts(f)
    closure = extract_closure(f, fronts=fronts)
    cmp_ = compare_with_continuum(f, closure, fronts, duration_s=8e-3)
    assert cmp_.error == ""
    assert cmp_.bubble.params.J == pytest.approx(closure.j_closure)
    assert cmp_.bubble.params.c_max == pytest.approx(closure.c_max)
    assert cmp_.bubble.params.permeability_m2 == pytest.approx(cmp_.permeability_m2)
    assert np.isfinite(cmp_.predicted_blockage_speed_m_s) and cmp_.predicted_blockage_speed_m_s > 0
    assert cmp_.regime_number_section == pytest.approx(
        float(regime_number(0.02, cmp_.c_mean, cmp_.permeability_m2)))
    assert cmp_.dem_blockage_speed_m_s == pytest.approx(25.0, rel=0.05)
    # the constructed dip deepens as the wave rises: DEM-side amplification is positive
    assert cmp_.dem_amplification_pa_per_m > 0
    assert "Eulerian" in cmp_.j_source
    # a run's release-phase J, when given, is the J the model runs with (c_max stays)
    quoted = compare_with_continuum(f, closure, fronts, duration_s=8e-3,
                                    release_j=(2.0 * closure.j_closure, (1.0, 900.0), "slabs"))
    assert quoted.bubble.params.J == pytest.approx(2.0 * closure.j_closure)
    assert quoted.j_closure == quoted.j_model == pytest.approx(2.0 * closure.j_closure)
    assert quoted.j_source == "slabs" and quoted.bubble.params.c_max == closure.c_max


def test_unusable_j_is_reported_not_raised():
    f = synthetic_fields(SyntheticParams())
    cmp_ = compare_with_continuum(f, None, detect_fronts(f))
    assert "J" in cmp_.error and np.isnan(cmp_.predicted_blockage_speed_m_s)
