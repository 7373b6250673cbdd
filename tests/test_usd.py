"""USD export: stage structure, time samples, geometry equal to the simulation, usd-core validators, preview."""

import numpy as np
import pytest

import warpmoth

pxr = pytest.importorskip("pxr")
from pxr import Usd, UsdGeom  # noqa: E402

from warpmoth.cli import main  # noqa: E402
from warpmoth.usd import export_usd, preview, validate_stage  # noqa: E402


@pytest.fixture(scope="module")
def stage_and_result(tmp_path_factory, hawkmoth):
    sc = hawkmoth.with_overrides(
        {"wing.chord.shape": "uniform", "numerics.nodes": 12, "kinematics.torsion.alpha1": 25.0}
    )
    sim = warpmoth.Simulator(sc, batch=5, params={"kinematics.flap.amplitude_deg": np.linspace(40, 70, 5)})
    res = sim.run(periods=1, record_every=8, record_nodes=[1, 3])
    path = tmp_path_factory.mktemp("usd") / "moth.usda"
    export_usd(res, path, chord_points=4)
    return Usd.Stage.Open(str(path)), res, path, sc


def test_stage_metadata_and_time_range(stage_and_result):
    stage, res, path, sc = stage_and_result
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    fps = stage.GetTimeCodesPerSecond()
    np.testing.assert_allclose(fps, 1.0 / (8 * sim_dt(sc)))
    np.testing.assert_allclose(stage.GetStartTimeCode(), 0.0)
    np.testing.assert_allclose(stage.GetEndTimeCode(), res.time[-1, 1] * fps)
    assert [p.GetName() for p in stage.GetPrimAtPath("/World").GetChildren()] == ["Moth_1", "Moth_3"]
    th = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Moth_3/Thorax"))
    op = th.GetOrderedXformOps()[0]
    assert len(op.GetTimeSamples()) == res.time.shape[0]


def sim_dt(sc):
    return 1.0 / (sc["kinematics.flap.frequency"] * sc["numerics.steps_per_period"])


def test_geometry_equals_simulation(stage_and_result):
    stage, res, path, sc = stage_and_result
    fps = stage.GetTimeCodesPerSecond()
    N, M = sc["numerics.nodes"], 4
    for k, b in enumerate((1, 3)):
        th = UsdGeom.Xformable(stage.GetPrimAtPath(f"/World/Moth_{b}/Thorax"))
        translate = th.GetOrderedXformOps()[0]
        for t in (0, 7, res.time.shape[0] - 1):
            code = res.time[t, b] * fps
            np.testing.assert_allclose(np.array(translate.Get(code)), res.position[t, b], atol=1e-15)
            for w, name in enumerate(("RightWing", "LeftWing")):
                mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/Moth_{b}/{name}"))
                pts = np.array(mesh.GetPointsAttr().Get(code))
                assert pts.shape == (N * M, 3)
                pts = pts.reshape(N, M, 3)
                np.testing.assert_allclose(pts[:, 0], res.node_p[t, k, w], atol=1e-7)  # leading edge (float32 points)
                # tip section orientation: chord direction = side * a axis of the simulated tip frame
                chord = pts[-1, -1] - pts[-1, 0]
                side = -1.0 if w == 0 else 1.0
                np.testing.assert_allclose(
                    chord / np.linalg.norm(chord), side * res.node_R[t, k, w, -1][:, 2], atol=1e-5
                )
        # reaction arrow starts at the wing root and points along the simulated F_j force
        for w, name in enumerate(("RightReaction", "LeftReaction")):
            ar = np.array(UsdGeom.BasisCurves(stage.GetPrimAtPath(f"/World/Moth_{b}/{name}")).GetPointsAttr().Get(code))
            np.testing.assert_allclose(ar[0], res.node_p[t, k, w, 0], atol=1e-7)
            f = res.node_R[t, k, w, 0] @ res.node_lambda[t, k, w, 0, :3]
            d = ar[1] - ar[0]
            np.testing.assert_allclose(d / np.linalg.norm(d), f / np.linalg.norm(f), atol=1e-4)
    # the tip really is twisted relative to the root at mid-stroke
    k, t = 0, 3
    tilt = np.degrees(np.arccos(np.clip(res.node_R[t, k, 0, -1][:, 2] @ res.node_R[t, k, 0, 0][:, 2], -1, 1)))
    assert tilt > 10.0


def test_validators_pass_and_preview(stage_and_result, tmp_path):
    stage, res, path, sc = stage_and_result
    assert validate_stage(path) == []
    png = preview(path, frame=3.0, out=tmp_path / "p.png")
    assert png.stat().st_size > 10_000
    with pytest.raises(warpmoth.SceneError, match="frame = 1000000000.0: must be within"):
        preview(path, frame=1e9, out=tmp_path / "q.png")


def test_cli_usd_and_errors(tmp_path, hawkmoth):
    usd = tmp_path / "a.usdc"
    assert main(
        [
            "run",
            "--periods",
            "0.5",
            "--batch",
            "3",
            "--usd",
            str(usd),
            "--usd-instances",
            "0,2",
            "--fps",
            "1000",
            "--out",
            str(tmp_path / "o"),
            "--quiet",
            "--set",
            "numerics.nodes=8",
        ]
    ) in (None, 0)
    st = Usd.Stage.Open(str(usd))
    assert st.GetTimeCodesPerSecond() == 1000.0 and st.GetPrimAtPath("/World/Moth_2")
    assert main(["run", "--batch", "2", "--usd", str(tmp_path / "b.usda"), "--usd-instances", "0,5", "--quiet"]) == 2
    res = warpmoth.Simulator(hawkmoth).run(periods=0.1)
    with pytest.raises(warpmoth.SceneError, match="record_nodes"):
        export_usd(res, tmp_path / "c.usda")
