"""The figures: the refinement sheet (and its offsets helper), the intensity difference, the
baselines' sheet and the cumulative plots."""

import hashlib

import numpy as np
import pytest

from refpose.figures import (
    _draw_offsets,
    baseline_sheet,
    cumulative_fraction,
    cumulative_plot,
    direction_colours,
    intensity_difference,
    refinement_figure,
)

WHITE, BLUE, RED, GREY = (255, 255, 255), (0, 0, 255), (255, 0, 0), (48, 48, 48)


def _hue(pixels):
    """OpenCV hue (0..180) and value of RGB pixels; an anti-aliased line on black keeps its hue, not its value."""
    import cv2

    hsv = cv2.cvtColor(np.ascontiguousarray(pixels, np.uint8).reshape(1, -1, 3), cv2.COLOR_RGB2HSV)[0]
    return hsv[:, 0].astype(int), hsv[:, 2].astype(int)


def _fixed_inputs():
    rng = np.random.default_rng(0)
    real = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    r0 = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    r0[:30] = 0
    r1 = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    r1[:, :20] = 0
    mr = rng.uniform(0, 160, (25, 2)) * [1, 0.75]
    md = mr + rng.normal(0, 2, (25, 2))
    return real, r0, r1, mr, md


def test_refinement_figure_unchanged_by_the_offsets_refactor():
    """sha256 of refinement_figure's output for these inputs, computed with the code before
    _draw_offsets was factored out of it (commit fe0f12a) under opencv 5.1.0 and numpy in this venv;
    anti-aliased drawing may differ in another OpenCV, hence the skip (the hue test below still runs)."""
    import cv2

    if cv2.__version__ != "5.1.0":
        pytest.skip(f"checksum taken with opencv 5.1.0, this is {cv2.__version__}")
    real, r0, r1, mr, md = _fixed_inputs()
    fig = refinement_figure(real, r0, r1, mr, md, "q", panel_width=200, gain=5.0)
    assert fig.shape == (300, 400, 3)
    assert hashlib.sha256(fig.tobytes()).hexdigest() == "fd7c97ecf3d566fdd926e5dd0786bcde62ab0f048e89048f8d18dfa902df701f"


def test_refinement_figure_draws_an_offset_along_its_line_in_its_direction_colour():
    real = np.zeros((150, 200, 3), np.uint8)  # panel_width 400: scale 2
    mr = np.array([[50.5, 40.5]])  # COLMAP pixel centre of pixel (50, 40): panel pixel (100, 80)
    md = mr + [3.0, 0.0]  # offset right: hue 0, red; x5 gain x2 scale: to panel x 130
    fig = refinement_figure(real, None, None, mr, md, "q", panel_width=400, gain=5.0)
    br = fig[300:, 400:]  # the bottom right panel: the matches
    assert tuple(direction_colours(md - mr)[0]) == RED
    line = br[80, 104:129]  # past the dot (radius 2) at x 100, up to the end at x 130
    hue, value = _hue(line)
    assert (value > 200).all() and (np.minimum(hue, 180 - hue) <= 1).all()  # red: hue 0
    assert (line[:, 1:] == 0).all()
    assert (br[77, 104:129] == 0).all() and (br[83, 104:129] == 0).all()  # an anti-aliased 1 px line on row 80
    assert (br[80, 133:140] == 0).all()  # it ends at x 130


def test_draw_offsets_counts_and_colours_a_downward_offset():
    panel = np.zeros((200, 300, 3), np.uint8)
    mr = np.array([[20.5, 10.5]])
    n = _draw_offsets(panel, mr, mr + [0.0, 4.0], 1.0, 10.0)  # down: image y axis, hue 90°
    assert n == 1
    colour = direction_colours(np.array([[0.0, 1.0]]))[0]
    assert colour[1] == 255 and colour[2] == 0  # yellow-green
    hue, value = _hue(panel[14:49, 20])  # from the dot at y 10 to the end at y 10 + 40
    assert (value > 200).all() and (np.abs(hue - _hue(colour)[0][0]) <= 1).all()
    assert not panel[14:49, 16].any() and not panel[14:49, 24].any()  # along x 20 only
    assert panel[190:195, 200:295].any()  # the colour wheel legend, bottom right
    assert _draw_offsets(np.zeros((200, 300, 3), np.uint8), None, None, 1.0, 10.0) == 0


def _texture(h=60, w=100, seed=0):
    return np.random.default_rng(seed).integers(1, 256, (h, w, 3), dtype=np.uint8)


def test_intensity_difference_of_identical_images_is_white():
    img = _texture()
    diff = intensity_difference(img, img)
    assert diff.shape == img.shape and diff.dtype == np.uint8
    assert (diff == WHITE).all()


def test_intensity_difference_equalises_over_the_rendered_pixels_only():
    real = _texture()
    render = real.copy()
    render[:, :40] = 0  # not rendered: the real image there must not shift the equalisation
    diff = intensity_difference(real, render)
    assert (diff[:, :40] == GREY).all()
    assert (diff[:, 40:] == WHITE).all()


def test_intensity_difference_signs_a_shifted_edge():
    real = np.full((40, 100, 3), 30, np.uint8)
    real[:, 50:] = 200
    later = np.full_like(real, 30)
    later[:, 55:] = 200  # the rendering's edge 5 px right: darker than the real image in 50..54
    diff = intensity_difference(real, later)
    assert tuple(diff[20, 52]) == BLUE
    assert tuple(diff[20, 20]) == WHITE and tuple(diff[20, 80]) == WHITE
    earlier = np.full_like(real, 30)
    earlier[:, 45:] = 200  # 5 px left: brighter in 45..49
    diff = intensity_difference(real, earlier)
    assert tuple(diff[20, 47]) == RED
    with pytest.raises(ValueError):
        intensity_difference(real, earlier[:, :50])


def test_baseline_sheet_rows_and_a_failed_baseline():
    real = _texture(300, 400)  # panel_width 240: 180 px tall panels
    shifted = np.roll(real, 4, axis=1)
    pts = np.array([[100.5, 100.5], [200.5, 150.5]])
    rows = [
        {"label": "refined", "render": real, "matches_real": pts, "matches_rendered": pts + 0.3, "note": "ok"},
        {"label": "sift", "render": shifted, "matches_real": None, "matches_rendered": None, "note": ""},
        {"label": "learned", "render": None, "matches_real": None, "matches_rendered": None, "note": "12 inliers"},
    ]
    sheet = baseline_sheet(real, rows, "q1", panel_width=240)
    bar, ph = 34, 180
    assert sheet.shape == (bar + 3 * ph, 480, 3) and sheet.dtype == np.uint8
    failed = sheet[bar + 2 * ph :]
    assert (failed[26:, 240:] == 0).all()  # its difference panel: black below the label bar
    assert failed[26:, :240].max() <= 0.35 * 255 + 1  # the real image, dimmed
    assert failed[26:, :240].any()
    assert (sheet[bar + 26 : bar + ph, 240:] == WHITE).sum() > 0.9 * 3 * (ph - 26) * 240  # refined: identical
    with pytest.raises(ValueError):
        baseline_sheet(real, [{"label": "x", "render": real[:10], "note": ""}], "q1")


def test_cumulative_fraction_counts_non_finite_values_as_never_reached():
    values = [0.1, 0.2, np.nan, np.inf]
    grid = [0.05, 0.1, 0.15, 0.2, 1e9]
    assert np.allclose(cumulative_fraction(values, grid), [0.0, 0.25, 0.25, 0.5, 0.5])
    assert np.allclose(cumulative_fraction([], [1.0, 2.0]), [0.0, 0.0])


def test_cumulative_plot_writes_a_png(tmp_path):
    from matplotlib.image import imread

    rng = np.random.default_rng(0)
    pos = rng.lognormal(-2, 1, 20)
    pos[:3] = 0.0  # must not break the log axis
    failed = np.full(10, np.nan)
    failed[:4] = [0.1, 0.2, 0.3, 0.4]
    curves = {"refined": (pos, rng.lognormal(-1, 1, 20)), "learned": (failed, np.where(np.isnan(failed), np.nan, 1.0))}
    path = tmp_path / "cumulative.png"
    data = cumulative_plot(curves, path, "test", thresholds=[(0.25, 2.0), (0.5, 5.0)])
    assert data == {"refined": {"n": 20, "n_finite": 20}, "learned": {"n": 10, "n_finite": 4}}
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = imread(path)
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert img[..., :3].std() > 0.05  # not a blank page
    with pytest.raises(ValueError):
        cumulative_plot({"x": (np.zeros(3), np.zeros(2))}, tmp_path / "bad.png", "bad")
