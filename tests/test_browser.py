"""The HTML reports opened in a real browser (headless Chromium over the DevTools protocol,
tests/cdp.py): every image loads, no request leaves the file, no console error, and the page
is not blank. Skipped where no Chromium is installed (.ci/run installs the Debian package
``chromium-headless-shell``)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from cdp import find_browser, open_page

from hil import Experiment, load_experiment
from hil.results.report import write_report
from hil.running.inprocess import run_experiment
from hil.running.sweep import run_sweep

BROWSER = find_browser()
pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(BROWSER is None, reason="no Chromium (apt install chromium-headless-shell)")]


def check_page(page) -> None:
    rep = open_page(page, BROWSER)
    assert rep.errors == [], rep.errors
    # the page itself and its inline images: nothing fetched from elsewhere
    assert rep.requests and all(u.startswith(("file:", "data:")) for u in rep.requests), rep.requests
    assert rep.images, "no image on the page"
    for img in rep.images:
        assert img["complete"] and img["width"] > 0 and img["height"] > 0, img
    from PIL import Image
    shot = np.asarray(Image.open(io.BytesIO(rep.screenshot)).convert("L"), dtype=float)
    assert shot.shape[0] > 100 and shot.std() > 5.0        # not blank: text and figures drawn
    return rep


@pytest.mark.slow
def test_run_report_in_a_browser(tmp_path):
    run = run_experiment(load_experiment("hgo_fig3_4").truncated(0.6), tmp_path / "run", figures=True)
    rep = check_page(write_report(run.out_dir))
    assert len(rep.images) >= 5 and "hgo_fig3_4" in rep.title


@pytest.mark.slow
def test_sweep_report_in_a_browser(tmp_path):
    d = load_experiment("hgo_theta").truncated(0.3).to_dict()
    d["sweep"] = {"grid": {"target.estimator_options.hgo.theta": [20.0, 40.0]}}
    d["metrics"]["windows"] = {"w": [0.2, 0.3]}
    run_sweep(Experiment.from_dict(d), tmp_path, figures=True, log=lambda *a: None)
    check_page(write_report(tmp_path))
