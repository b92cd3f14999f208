"""validation/report.py: one self-contained HTML per run, checked in a real headless browser."""
import re
import shutil
import subprocess

import numpy as np
import pytest

from continuum.fields import save_fields
from validation.report import SECTIONS, write_report
from validation.synthetic import SyntheticParams, synthetic_fields

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _browser(tmp_path, url, *extra):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={tmp_path / 'chromium-profile'}",
           "--window-size=1280,2000", *extra, url]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    # one report (a read-only artifact) serves both checks: building it is the slow part
    run = tmp_path_factory.mktemp("report") / "run"
    save_fields(run, synthetic_fields(SyntheticParams(sigma_c=1e-3, sigma_v_m_s=1e-3,
                                                      sigma_p_pa=1.0, seed=7)))
    html_path, md_path = write_report(run)
    return run, html_path, md_path


def test_report_has_every_section_and_no_external_resource(report):
    run, html_path, md_path = report
    assert html_path == run / "report.html" and md_path == run / "report.md"
    text = html_path.read_text()
    for section in SECTIONS:
        assert f"id='{section}'" in text, section
    # every image is embedded; nothing is fetched from anywhere
    srcs = re.findall(r"""src\s*=\s*["']([^"']*)""", text)
    assert len(srcs) >= 7 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert not re.search(r"""(href|src)\s*=\s*["'](?!data:)""", text)
    assert "url(" not in text and "@import" not in text and "<script" not in text
    # the SPEC §2 table carries scales and the front speeds their regime number
    assert "1.25 m tube (experiment)" in text and "short section, L = 20 mm" in text
    assert "L·v_sound/D" in text
    md = md_path.read_text()
    assert "J = " in md and "blockage front" in md and "Paper observations" in md


@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is installed in CI")
def test_report_loads_offline_in_headless_chromium(report, tmp_path):
    run, html_path, _ = report
    url = html_path.resolve().as_uri()
    dom = _browser(tmp_path, url, "--dump-dom")
    assert dom.returncode == 0, dom.stderr[-2000:]
    for section in SECTIONS:
        assert f'id="{section}"' in dom.stdout, section
    # the browser decoded every embedded figure (a broken data URI has no natural size)
    shot = tmp_path / "shot.png"
    out = _browser(tmp_path, url, f"--screenshot={shot}")
    assert out.returncode == 0, out.stderr[-2000:]
    assert shot.is_file() and shot.stat().st_size > 50_000
    assert "ERR_FILE_NOT_FOUND" not in out.stderr and "net::ERR" not in out.stderr
    from matplotlib.image import imread
    img = imread(shot)
    assert img.shape[0] == 2000 and img.shape[1] == 1280
    assert np.std(img[..., :3]) > 0.05          # a page with figures, not a blank one
