"""validation/slabs.py: the slabs file round-trips, and a damaged one is refused by name."""
import numpy as np
import pytest

from validation.slabs import (SlabsError, lagrangian_deficit, load_slabs, merge_slabs,
                              save_slabs, subsample_slabs)
from validation.synthetic_slabs import synthetic_slabs


@pytest.fixture(scope="module")
def slabs():
    return synthetic_slabs(seed=1)


def test_round_trip(tmp_path, slabs):
    path = save_slabs(tmp_path / "run", slabs)
    assert path.name == "slabs.npz"
    back = load_slabs(tmp_path / "run")
    for name in ("time_s", "depth_m", "velocity_m_s", "air_force_n", "count", "mass_kg",
                 "reference_fraction", "outlet_pressure_pa"):
        np.testing.assert_array_equal(getattr(back, name), getattr(slabs, name))
    assert back.outlet_open_time_s == slabs.outlet_open_time_s
    assert back.extra["synthetic_j_closure"] == 450.0
    assert back.source == str(path)


def test_truncated_file_is_refused_naming_it(tmp_path, slabs):
    path = save_slabs(tmp_path / "run", slabs)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(ValueError, match="slabs.npz") as err:
        load_slabs(path)
    assert isinstance(err.value, SlabsError)
    assert "\n" not in str(err.value)


def test_garbage_and_missing_keys_are_refused(tmp_path, slabs):
    bad = tmp_path / "bad" / "slabs.npz"
    bad.parent.mkdir()
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(SlabsError, match="corrupt or truncated"):
        load_slabs(bad.parent)
    partial = tmp_path / "partial.npz"
    np.savez(partial, time_s=slabs.time_s)
    with pytest.raises(SlabsError, match="slab_depth_m"):
        load_slabs(partial)
    with pytest.raises(SlabsError, match="no slabs file"):
        load_slabs(tmp_path / "nowhere")


def test_contract_is_checked(slabs):
    with pytest.raises(SlabsError, match="slab_velocity_m_s"):
        slabs.replace(velocity_m_s=slabs.velocity_m_s[:, :-1])
    with pytest.raises(SlabsError, match="strictly increasing"):
        slabs.replace(time_s=slabs.time_s[::-1].copy())


def test_deficit_from_spacing_is_exact_for_a_uniform_stretch(slabs):
    # stretching every spacing by 1 % gives c_max − c = c_ref (1 − 1/1.01)
    depth = np.vstack([slabs.depth_m[0], slabs.depth_m[0] * 1.01])
    d = lagrangian_deficit(slabs, depth, np.array([0, 0]))
    np.testing.assert_allclose(d[1, 1:-1], slabs.reference_fraction[1:-1] * (1 - 1 / 1.01))
    assert np.all(np.isnan(d[:, [0, -1]]))


def test_merge_and_subsample_keep_the_physics(slabs):
    merged = merge_slabs(slabs, 2)
    assert merged.ns == slabs.ns // 2
    np.testing.assert_allclose(merged.mass_kg.sum(), slabs.mass_kg[: 2 * merged.ns].sum())
    # merged centroid = volume-weighted centroid of the pair
    w = slabs.volume_m3[:2]
    np.testing.assert_allclose(merged.depth_m[:, 0],
                               (slabs.depth_m[:, :2] * w).sum(axis=1) / w.sum())
    sub = subsample_slabs(slabs, 2)
    assert sub.nt == (slabs.nt + 1) // 2
    with pytest.raises(SlabsError):
        merge_slabs(slabs, slabs.ns)
