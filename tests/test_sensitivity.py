"""The sensitivity grid (refpose.sensitivity): exact start errors, seeded draws, success after the first
and the last iteration from hand-made refinement results, a failing start recorded, the summary rates."""

import numpy as np
import pytest

from refpose import sensitivity as S
from refpose.poses import Pose, axis_angle_to_rotmat
from refpose.refine.loop import RefineResult

REF = Pose.from_Rt(axis_angle_to_rotmat([0.3, 1.0, -0.2], 0.7), [1.0, -2.0, 4.0])


def _angle_deg(Ra, Rb):
    return np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))


def test_cell_names_round_trip_and_the_grid():
    assert S.cell_name(10, 2.5) == "r10_p2.5" and S.parse_cell("r10_p2.5") == (10.0, 2.5)
    conf = S.SensitivityConf()
    assert len(S.cells(conf)) == 25 and S.cells(conf)[0] == "r0_p0" and S.cells(conf)[-1] == "r30_p10"
    with pytest.raises(ValueError, match="not a sensitivity cell"):
        S.parse_cell("x1_y2")


def test_starts_are_exactly_the_cell_errors_in_seeded_directions():
    rng = S.cell_rng("query/night/0001.jpg", "r20_p5", 0)
    poses = S.starts(REF, 20, 5, 8, rng)
    assert len(poses) == 8
    for p in poses:  # independent of refpose.poses.pose_difference: centre distance and trace formula
        assert np.linalg.norm(p.center - REF.center) == pytest.approx(5.0)
        assert _angle_deg(REF.R, p.R) == pytest.approx(20.0)
    centres = np.array([p.center for p in poses])
    assert np.ptp(centres, axis=0).max() > 1.0  # different directions
    again = S.starts(REF, 20, 5, 8, S.cell_rng("query/night/0001.jpg", "r20_p5", 0))
    assert all(np.allclose(a.matrix, b.matrix) for a, b in zip(poses, again))
    other = S.starts(REF, 20, 5, 8, S.cell_rng("query/night/0002.jpg", "r20_p5", 0))
    assert not np.allclose(poses[0].matrix, other[0].matrix)
    assert S.starts(REF, 0, 0, 8, rng) == [REF]  # no error: one start, directions do not matter


def test_queries_are_chosen_by_the_seed():
    names = [f"query/night/{i:04d}.jpg" for i in range(24)]
    conf = S.SensitivityConf(queries=4, seed=3)
    chosen = S.choose_queries(names, conf)
    assert len(chosen) == 4 and chosen == sorted(chosen) and set(chosen) <= set(names)
    assert S.choose_queries(reversed(names), conf) == chosen
    assert S.choose_queries(names[:3], conf) == names[:3]


class FakeRefiner:
    """Converges to REF (1 cm and 0.05° off) from starts within 3 m; iteration 1 gets there only from
    within 1 m; raises from a start 7 m or more away; fails (too few inliers) otherwise."""

    class conf:
        min_effective_inliers = 10

    def extractor(self, image):
        return "features"

    def refine(self, image, camera, start, real=None, verify=True):
        assert real == "features" and verify is False
        d = np.linalg.norm(start.center - REF.center)
        if d >= 7:
            raise RuntimeError("renderer lost")
        near = Pose.from_center(axis_angle_to_rotmat([0, 0, 1], np.radians(0.05)) @ REF.R, REF.center + [0.01, 0, 0])
        it1 = near if d < 1 else start
        res = RefineResult("accepted" if d < 3 else "failed", "r", start, near if d < 3 else start)
        res.iterations = [{"pose": it1.to_record(center=False), "effective_inliers": 50 if d < 3 else 5}, {}]
        return res


def test_a_cell_from_hand_made_results_and_the_summary():
    conf = S.SensitivityConf(rotations_deg=(0, 10), positions_m=(0, 2, 8), trials=4)
    recs = [S.run_cell(FakeRefiner(), None, None, REF, "q/a.jpg", c, conf) for c in S.cells(conf)]
    by = {r["cell"]: r for r in recs}
    assert by["r0_p0"]["success_first"] == by["r0_p0"]["success_last"] == 1.0 and len(by["r0_p0"]["trials"]) == 1
    assert by["r10_p2"]["success_first"] == 0.0 and by["r10_p2"]["success_last"] == 1.0
    assert by["r0_p8"]["success_last"] == 0.0 and all("renderer lost" in t["reason"] for t in by["r0_p8"]["trials"])
    t = by["r10_p2"]["trials"][0]
    assert t["last_position_m"] == pytest.approx(0.01) and t["last_rotation_deg"] == pytest.approx(0.05)
    assert t["start_position_m"] == pytest.approx(2.0) and t["start_rotation_deg"] == pytest.approx(10.0)
    s = S.summary(recs, conf)
    # after the last: r0_p0 1 start ok, r0_p2 4 ok, r10_p0 4 ok, r10_p2 4 ok; r*_p8 8 failed
    assert s["success_last"] == [[1.0, 1.0, 0.0], [1.0, 1.0, 0.0]]
    assert s["within_5m_10deg"]["last"] == 1.0 and s["within_10m_30deg"]["last"] == pytest.approx(13 / 21)
    assert s["within_5m_10deg"]["first"] == pytest.approx(5 / 13)  # r0_p0 and r10_p0 only
    table = S.table(recs + [S.no_reference("q/b.jpg", "r0_p0", "its refinement failed")])
    assert len(table) == 21 + 1 and set(table["status"]) == {"accepted", "failed", "no_reference"}


def test_heatmaps_are_drawn(tmp_path):
    conf = S.SensitivityConf(rotations_deg=(0, 10), positions_m=(0, 2), trials=2)
    recs = [S.run_cell(FakeRefiner(), None, None, REF, "q/a.jpg", c, conf) for c in S.cells(conf)]
    S.heatmaps(S.summary(recs, conf), tmp_path / "s.png", "test")
    assert (tmp_path / "s.png").stat().st_size > 10_000


def test_a_start_stops_on_the_grids_threshold_or_on_refines():
    from refpose.refine import RefineConf

    refine = RefineConf(stop_position_m=0.002, stop_rotation_deg=0.02, num_iterations=5)
    grid = S.SensitivityConf()
    assert (grid.stop_position_m, grid.stop_rotation_deg) == (0.05, 0.2)  # a fifth of the success thresholds
    assert grid.stop_position_m == grid.success_position_m / 5 and grid.stop_rotation_deg == grid.success_rotation_deg / 5
    own = S.start_conf(refine, grid)
    assert (own.stop_position_m, own.stop_rotation_deg, own.num_iterations) == (0.05, 0.2, 5)
    assert S.start_conf(refine, S.SensitivityConf(stop_position_m=None, stop_rotation_deg=None)) == refine
    assert S.start_conf(refine, S.SensitivityConf.from_conf({"stop_rotation_deg": None})).stop_rotation_deg == 0.02
    # the job's params: a new threshold re-runs the cells, a new cells_per_job does not
    assert "stop_position_m" in S.cell_settings({"stop_position_m": 0.05, "cells_per_job": 25})
