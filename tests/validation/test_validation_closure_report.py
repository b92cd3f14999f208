"""validation/closure_report.py: the release-phase page and the campaign page are written,
self-contained, with every section."""
import re
import warnings

import pytest

from validation.closure import ReleaseSettings
from validation.closure_report import write_campaign_report, write_closure_report
from validation.slabs import save_slabs
from validation.synthetic_slabs import synthetic_slabs

FAST = ReleaseSettings(n_bootstrap=300)


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def _self_contained(text):
    assert not re.search(r'(src|href)="(?!data:)', text)
    assert "http://" not in text and "https://" not in text


def test_run_page_has_every_section(tmp_path):
    runs = []
    for seed in (31, 32):
        runs.append(save_slabs(tmp_path / f"r{seed}", synthetic_slabs(seed=seed)).parent)
    out = write_closure_report(runs, tmp_path / "closure.html", FAST)
    text = out.read_text()
    _self_contained(text)
    for section in ("verdict", "summary", "groups", "stability", "form", "settings"):
        assert f'id="{section}"' in text
    assert text.count("data:image/png;base64,") == 3
    assert "identified" in text and "Phase-blind regression" in text
    assert "time stride ×2" in text and "second half of the runs" in text


def test_campaign_page_plots_j_against_the_swept_parameter(tmp_path):
    a = save_slabs(tmp_path / "a", synthetic_slabs(seed=33)).parent
    b = save_slabs(tmp_path / "b", synthetic_slabs(seed=34)).parent
    points = [({"youngs_modulus_pa": 1e7, "cohesion": 0.0}, [a]),
              ({"youngs_modulus_pa": 1e8, "cohesion": 0.0}, [b]),
              ({"youngs_modulus_pa": 1e9, "cohesion": 0.0}, [tmp_path / "absent"])]
    text = write_campaign_report(points, tmp_path / "campaign.html", FAST).read_text()
    _self_contained(text)
    assert 'id="sweep-youngs_modulus_pa"' in text
    assert 'id="sweep-cohesion"' not in text          # a parameter that does not vary
    assert text.count("data:image/png;base64,") == 1
    assert "no slabs file" in text


def test_campaign_page_of_the_plug_form_names_eta_and_its_form(tmp_path):
    """form="plug": the page fits η and says which form; no locality profile (the plug form
    has no deficit), though the section length is swept."""
    import dataclasses

    a = save_slabs(tmp_path / "a", synthetic_slabs(seed=35)).parent
    b = save_slabs(tmp_path / "b", synthetic_slabs(seed=36, section_length_m=0.01,
                                                    n_slabs=20)).parent
    points = [({"geometry.section_length_m": 0.02}, [a]),
              ({"geometry.section_length_m": 0.01}, [b])]
    plug = dataclasses.replace(FAST, form="plug")
    text = write_campaign_report(points, tmp_path / "plug.html", plug).read_text()
    _self_contained(text)
    assert "<title>η across a campaign</title>" in text
    assert "a = η (ḡ_eff − ḡ_eff,ref)" in text and ">η</th>" in text
    assert 'id="locality"' not in text
    assert 'id="sweep-geometry.section_length_m"' in text
