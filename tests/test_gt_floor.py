"""The loop's noise floor (refpose.gt.floor): the errors of refinements started at the true pose, against
poses moved by known amounts, and one refinement from the truth on a textured wall."""

import numpy as np
import pytest

from refpose import io
from refpose.gt.floor import curves, evaluate, from_truth, refine_from_truth
from refpose.poses import Pose
from refpose.refine import RefineConf

TRUTH = {
    "night/a.jpg": Pose.look_at([0, 0, 0], [0, 0, 6], up=(0, -1, 0)),
    "night/b.jpg": Pose.look_at([1, 0, 0], [0, 0, 6], up=(0, -1, 0)),
    "night/c.jpg": Pose.look_at([0, 1, 0], [0, 0, 6], up=(0, -1, 0)),
}


def _moved(pose: Pose, shift=(0, 0, 0), yaw_deg=0.0) -> Pose:
    """``pose`` with its centre moved by ``shift`` (world) and turned by ``yaw_deg`` about its own z axis."""
    a = np.radians(yaw_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return Pose.from_center(Rz @ pose.R, pose.center + np.asarray(shift, float))


def _record(status, pose, effective=None):
    iterations = [{"effective_inliers": 5}, {"effective_inliers": effective}] if effective else []
    return {
        "status": status,
        "reason": "r",
        "pose": pose.to_record(),
        "selected_iteration": 2 if effective else None,
        "iterations": iterations,
    }


def test_the_floor_is_where_the_accepted_refinements_from_the_truth_ended():
    records = {
        "night/a.jpg": _record("accepted", _moved(TRUTH["night/a.jpg"], shift=(0.006, -0.008, 0)), 40),  # 1 cm
        "night/b.jpg": _record("accepted", _moved(TRUTH["night/b.jpg"], yaw_deg=0.1), 30),  # 0.1 deg
        "night/c.jpg": _record("failed", TRUTH["night/c.jpg"]),  # kept its (true) pose: not reached
    }
    refined = {
        "per_query": {
            "night/a.jpg": {"status": "accepted", "error_m_deg": [0.03, 0.05]},
            "night/b.jpg": {"status": "failed", "error_m_deg": [0.5, 2.0]},
            "night/c.jpg": {"status": "accepted", "error_m_deg": [0.02, 0.1]},
        }
    }
    rep = evaluate(records, TRUTH, refined)
    assert rep["n_queries"] == 3 and rep["n_accepted"] == 2 and rep["accepted_fraction"] == pytest.approx(2 / 3)
    a, b = rep["per_query"]["night/a.jpg"], rep["per_query"]["night/b.jpg"]
    assert a["error_m_deg"] == pytest.approx([0.01, 0.0], abs=1e-9)
    assert b["error_m_deg"] == pytest.approx([0.0, 0.1], abs=1e-9)
    assert rep["per_query"]["night/c.jpg"]["error_m_deg"] is None  # failed: no floor, whatever its pose
    assert rep["position_error_median_m"] == pytest.approx(0.005) and rep["position_error_max_m"] == pytest.approx(0.01)
    assert rep["rotation_error_max_deg"] == pytest.approx(0.1)
    # a: 1 cm and 0 deg is within (1 cm, 0.04 deg); b's 0.1 deg is not; c was not accepted
    assert rep["within_0.01m_0.04deg"] == pytest.approx(1 / 3) and rep["within_0.1m_0.5deg"] == pytest.approx(2 / 3)
    assert a["effective_inliers"] == 40 and a["selected_iteration"] == 2
    # only a was accepted in both runs: 3 cm from the initial pose against a 1 cm floor
    assert a["refined_error_m_deg"] == [0.03, 0.05] and a["refined_over_floor"] == [3.0, None]
    assert "refined_over_floor" not in b and rep["refined_over_floor_median"] == [3.0, None]
    c = curves(rep, refined)
    floor_pos, floor_rot = c["from the true poses (the floor)"]
    assert floor_pos == pytest.approx([0.01, 0.0, np.inf], abs=1e-9) and floor_rot[2] == np.inf
    assert c["from the initial poses (refined, accepted)"][0] == [0.03, np.inf, 0.02]


def test_from_truth_replaces_the_initial_pose_and_says_when_there_is_none():
    init = {"query": "night/a.jpg", "camera": {"model": "PINHOLE"}, "pose": None, "source": None, "reason": "no day photo"}
    rec = from_truth(init, TRUTH)
    assert rec["source"] == "truth" and np.allclose(Pose.from_record(rec["pose"]).center, 0) and rec["camera"] == init["camera"]
    missing = from_truth({**init, "query": "night/z.jpg"}, TRUTH)
    assert missing["pose"] is None and "ground_truth/poses.txt" in missing["reason"]


def test_a_refinement_from_the_true_pose_on_an_exact_rendering_stays_there(tmp_path, small_mesh):
    """The 'real' image is the wall rendered at the true pose (darkened, noisy): the floor is what the
    loop itself adds, well under a centimetre. A query without a true pose is skipped, one whose image
    is missing fails, and neither takes the others down."""
    from refpose.cameras import make_camera
    from refpose.render import make_renderer

    cam = make_camera("PINHOLE", 640, 480, [520, 520, 320, 240])
    truth = {"q/wall.jpg": Pose.look_at([0.3, -0.2, 0.0], [0.0, 0.1, 6.0], up=(0, -1, 0)), "q/gone.jpg": Pose.identity()}
    rgb, _ = make_renderer("raycast", small_mesh).render(cam, truth["q/wall.jpg"])
    rng = np.random.default_rng(5)
    io.write_image(tmp_path / "wall.jpg", np.clip(rgb * 0.5 + rng.normal(0, 4, rgb.shape), 0, 255).astype(np.uint8), quality=95)
    camera = {"model": "PINHOLE", "width": 640, "height": 480, "params": [520, 520, 320, 240]}
    inits = [
        {"query": q, "camera": camera, "pose": None, "source": None, "reason": "none"}
        for q in ("q/wall.jpg", "q/gone.jpg", "q/untrue.jpg")
    ]
    images = [tmp_path / "wall.jpg", tmp_path / "gone.jpg", tmp_path / "wall.jpg"]
    records = refine_from_truth(inits, images, truth, small_mesh, RefineConf(renderer="raycast"))
    assert records["q/wall.jpg"]["status"] == "accepted", records["q/wall.jpg"]["reason"]
    assert records["q/wall.jpg"]["initial_source"] == "truth"
    assert records["q/gone.jpg"]["status"] == "failed" and "gone.jpg" in records["q/gone.jpg"]["reason"]
    assert records["q/untrue.jpg"]["status"] == "skipped" and "ground_truth/poses.txt" in records["q/untrue.jpg"]["reason"]
    rep = evaluate(records, truth)
    dpos, drot = rep["per_query"]["q/wall.jpg"]["error_m_deg"]
    assert dpos < 0.01 and drot < 0.05, (dpos, drot)
    assert rep["n_accepted"] == 1 and rep["n_with_true_pose"] == 2
