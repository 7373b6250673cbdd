"""warpmoth view: a self-contained page (three.js inlined, no network), served locally and driven in a real browser
(Debian chromium through playwright; skipped without them)."""

import io
import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

import warpmoth
from warpmoth.view import write_viewer

SMALL = {"numerics.nodes": 8, "numerics.steps_per_period": 80}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("viewrun")
    sc = warpmoth.load_scene("hawkmoth", SMALL)
    sim = warpmoth.Simulator(sc, batch=3, params={"kinematics.flap.amplitude_deg": [40.0, 60.0, 80.0]})
    sim.run(periods=1, record_nodes=[0, 2]).save_npz(d / "trajectory.npz")
    return d


def _data(page_text):
    m = re.search(r'<script id="data" type="application/json">(.*?)</script>', page_text, re.S)
    return json.loads(m.group(1))


def test_page_is_self_contained(run_dir, tmp_path):
    page = write_viewer(run_dir, max_frames=30)
    assert page == run_dir / "view.html"
    text = page.read_text()
    assert not re.search(r"<(script|link|img)[^>]*(src|href)=", text.replace('href="data:,"', ""))  # nothing fetched
    assert "Three.js Authors" in text and "var THREE=" in text  # the vendored bundle, inlined
    d = _data(text)
    assert d["frames"] == 27 and d["instances"][0].startswith("instance 0") and len(d["instances"]) == 2
    # 81 records every 3rd: 27 frames; the lift at full resolution, per instance
    assert len(d["lift"]["t_ms"]) == 81 and len(d["lift"]["mN"]) == 2
    assert set(d["fields"]) == {"torsion", "bending_n", "bending_a", "aero_normal"}
    assert d["field_units"] == {"torsion": "mN m", "bending_n": "mN m", "bending_a": "mN m", "aero_normal": "N/m"}


def test_page_refusals(tmp_path):
    plain = tmp_path / "plain"
    plain.mkdir()
    warpmoth.Simulator(warpmoth.load_scene("hawkmoth", SMALL)).run(periods=0.1).save_npz(plain / "trajectory.npz")
    with pytest.raises(warpmoth.SceneError, match="no node data"):
        write_viewer(plain)
    assert not (plain / "view.html").exists()
    with pytest.raises(warpmoth.SceneError, match="neither a run folder"):
        write_viewer(tmp_path)


def _browser():
    pw = pytest.importorskip("playwright.sync_api", reason="playwright-python not installed")
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("no chromium installed (apt-get install -y chromium)")
    return pw, exe


def test_viewer_in_chromium(run_dir):
    pw, exe = _browser()
    from PIL import Image

    proc = subprocess.Popen(
        [sys.executable, "-m", "warpmoth", "view", str(run_dir), "--port", "0", "--max-frames", "60"],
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
        assert url, "the server did not start"
        problems = []
        with pw.sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=exe, args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"]
            )
            try:
                page = browser.new_page(viewport={"width": 1000, "height": 700})
                page.on("console", lambda m: problems.append(m.text) if m.type in ("error", "warning") else None)
                page.on("pageerror", lambda e: problems.append(str(e)))
                page.goto(url)
                page.wait_for_function("window.viewer && window.viewer.ready", timeout=30000)

                def shot(sel):
                    img = Image.open(io.BytesIO(page.locator(sel).screenshot())).convert("RGB")
                    return np.asarray(img, dtype=np.int16)

                a, lift_a = shot("#view"), shot("#lift")
                fg = np.abs(a - a[2, 2]).sum(-1) > 30  # pixels unlike the background
                assert a.std() > 10 and fg.mean() > 0.01  # the moth is drawn
                page.locator("#time").fill("25")  # the slider: another frame, another picture, the cursor moves
                assert page.evaluate("window.viewer.frame") == 25
                b, lift_b = shot("#view"), shot("#lift")
                assert np.abs(a - b).sum(-1).astype(bool).mean() > 0.002
                assert np.abs(lift_a - lift_b).sum(-1).astype(bool).mean() > 0.001
                page.select_option("#field", "bending_a")  # another colouring
                c = shot("#view")
                assert np.abs(b - c).sum(-1).astype(bool).mean() > 0.002
                page.select_option("#field", "aero_normal")  # the aerodynamic force density, in N/m
                assert page.locator("#cbar-title").inner_text().endswith("(N/m)")
                assert np.abs(c - shot("#view")).sum(-1).astype(bool).mean() > 0.002
                page.select_option("#field", "bending_a")
                page.select_option("#instance", "1")  # one instance only, camera on it
                assert np.abs(c - shot("#view")).sum(-1).astype(bool).mean() > 0.002
                box = page.locator("#lift").bounding_box()  # a click on the plot seeks to that time
                page.mouse.click(box["x"] + 60 + 0.5 * (box["width"] - 80), box["y"] + 40)  # the middle: 20 ms
                assert abs(page.evaluate("window.viewer.frame") - 20) <= 1  # 41 frames, 1 ms apart
                page.select_option("#speed", "50")
                page.click("#play")  # playback advances the frames: 0.6 s at x50 = 12 ms of simulation
                page.wait_for_timeout(600)
                page.click("#play")
                assert 24 <= page.evaluate("window.viewer.frame") <= 40 and not page.evaluate("window.viewer.playing")
            finally:
                browser.close()
        assert problems == []
    finally:
        proc.terminate()
        proc.wait(timeout=10)
