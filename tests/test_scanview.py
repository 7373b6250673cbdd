"""warpmoth view SCAN_STORE: the scan page (metric over two parameters), designs simulated on demand by the local
server (the RUN_DIR player's JSON), driven in chromium through playwright (skipped without them)."""

import io
import json
import re
import subprocess
import sys
import urllib.error
import urllib.request

import numpy as np
import pytest

from warpmoth.cli import main
from warpmoth.scan import ScanSpec, run_scan
from warpmoth.scanview import DesignRunner, scan_page_data, write_scan_viewer
from warpmoth.scene import SceneError

pytest.importorskip("xarray")
pytest.importorskip("zarr")

PHASE, ALPHA = "kinematics.torsion.phase_deg", "kinematics.torsion.alpha1"
SPEC = {
    "scene": "hawkmoth",
    "periods": 1,
    "batch": 3,
    "overrides": {"thorax.mode": "tethered", "numerics.nodes": 6, "numerics.steps_per_period": 20},
    "parameters": {PHASE: {"values": [60.0, 90.0, 120.0]}, ALPHA: {"min": 10.0, "max": 20.0, "count": 2}},
}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("scanview") / "s.zarr"
    run_scan(ScanSpec.from_dict(SPEC), path)
    return path


def test_scan_page_and_design_runs(store):
    d = scan_page_data(store)
    assert d["designs"] == 6 and set(d["parameters"]) == {PHASE, ALPHA} and d["metrics"]
    assert sorted(set(d["parameters"][PHASE])) == [60.0, 90.0, 120.0]
    page = write_scan_viewer(store)
    assert page == store.parent / "s.zarr.view.html" and '"designs": 6' in page.read_text()
    runner = DesignRunner(store)
    j = runner.data(4)
    # the design's parameters on the base scene, one instance with node data: the RUN_DIR player's document
    assert j["instances"] == ["design 4"] and j["nodes"] == 6 and "aero_normal" in j["fields"]
    assert f"phase_deg = {d['parameters'][PHASE][4]:.4g}" in j["title"]
    assert runner.data(4) is j  # cached
    with pytest.raises(SceneError, match="design 6"):
        runner.data(6)


def test_cli_view_of_a_scan_store_no_serve(store, tmp_path, capsys):
    out = tmp_path / "scan.html"
    assert main(["view", str(store), "--out", str(out), "--no-serve"]) in (None, 0)
    assert "wrote" in capsys.readouterr().out and '"designs": 6' in out.read_text()
    assert main(["view", str(store), "--out", str(tmp_path / "scan.png"), "--no-serve"]) == 2
    assert "extension must be .html" in capsys.readouterr().err


def test_scan_viewer_in_chromium(store):
    from test_view import _browser

    pw, exe = _browser()
    from PIL import Image

    proc = subprocess.Popen(
        [sys.executable, "-m", "warpmoth", "view", str(store), "--port", "0", "--periods", "0.5"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        url = None
        for line in proc.stdout:
            m = re.search(r"serving (http://\S+)", line)
            if m:
                url = m.group(1)
                break
        assert url and url.endswith("s.zarr.view.html"), "the server did not start"
        base = url.rsplit("/", 1)[0]
        with urllib.request.urlopen(f"{base}/design/1.json", timeout=120) as r:  # the endpoint answers the JSON
            assert json.load(r)["frames"] >= 2
        with pytest.raises(urllib.error.HTTPError, match="404"):  # no such design
            urllib.request.urlopen(f"{base}/design/99.json", timeout=30)
        problems = []
        with pw.sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=exe, args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"]
            )
            try:
                page = browser.new_page(viewport={"width": 1200, "height": 700})
                page.on("console", lambda m: problems.append(m.text) if m.type in ("error", "warning") else None)
                page.on("pageerror", lambda e: problems.append(str(e)))
                page.goto(url)
                page.wait_for_function("window.scan && window.scan.ready", timeout=30000)
                pts = page.evaluate("window.scan.points")
                assert len(pts) == 6
                sc = np.asarray(Image.open(io.BytesIO(page.locator("#scatter").screenshot())).convert("RGB"), int)
                assert (np.abs(sc - 255).sum(-1) > 60).mean() > 0.01  # the designs are drawn
                x, y, i = pts[3]
                box = page.locator("#scatter").bounding_box()
                page.mouse.click(box["x"] + x * box["width"] / 428, box["y"] + y * box["height"] / 400)
                assert page.evaluate("window.scan.loaded") == i
                page.wait_for_function("!window.scan.loading", timeout=120000)
                frame = page.frame_locator("#player")
                page.wait_for_function(
                    "document.getElementById('player').contentWindow.viewer?.ready === true", timeout=60000
                )
                assert page.evaluate("document.getElementById('player').contentWindow.viewer.frame") == 0
                a = np.asarray(Image.open(io.BytesIO(frame.locator("#view").screenshot())).convert("RGB"), int)
                fg = np.abs(a - a[2, 2]).sum(-1) > 30
                assert a.std() > 10 and fg.mean() > 0.01  # the moth of that design is drawn
                title = page.evaluate("document.getElementById('player').contentDocument.title")
                assert title.startswith(f"design {i}:")
                page.select_option("#metric", index=1)  # another metric, other axes: redrawn
                page.select_option("#x", ALPHA)
                assert len(page.evaluate("window.scan.points")) == 6
            finally:
                browser.close()
        assert problems == []
    finally:
        proc.terminate()
        proc.wait(timeout=30)
