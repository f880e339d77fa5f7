"""Figures a person can judge at a glance: the refinement's visual verification (the paper's Fig. 5/6).

One JPEG per query, a 2×2 sheet: the real image (brightened for display); the rendering at the
initial pose blended over it; the rendering at the refined pose blended over it; and the matches
between the real image and the rendering at the refined pose, drawn as lines from the real to the
rendered position (lengthened ``gain`` times) and coloured by the direction of that 2D offset on a
colour wheel (legend in the corner): random colours mean a right pose, a region of one colour a pose
error there."""

from __future__ import annotations

import numpy as np


def _display(rgb: np.ndarray) -> np.ndarray:
    """Night images are dark: stretch each image's luminance to its 1–99 % range for display."""
    import cv2

    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB)
    L = lab[..., 0].astype(np.float32)
    lo, hi = np.percentile(L, [1, 99])
    lab[..., 0] = np.clip((L - lo) * 255.0 / max(hi - lo, 1.0), 0, 255).astype(np.uint8)
    return cv2.cvtColor(lab, cv2.COLOR_LAB2RGB)


def direction_colours(offsets: np.ndarray) -> np.ndarray:
    """RGB uint8 colour of each 2D offset: hue from its direction, full saturation."""
    import cv2

    ang = (np.degrees(np.arctan2(offsets[:, 1], offsets[:, 0])) % 360.0) / 2.0  # OpenCV hue: 0..180
    hsv = np.stack([ang, np.full_like(ang, 255), np.full_like(ang, 255)], 1).astype(np.uint8)[None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0]


def colour_wheel(size: int = 90) -> np.ndarray:
    """RGBA legend: the colour of each offset direction (image axes: x right, y down)."""
    r = (size - 1) / 2.0
    y, x = np.mgrid[0:size, 0:size] - r
    rgb = direction_colours(np.stack([x.ravel(), y.ravel()], 1)).reshape(size, size, 3)
    rad = np.hypot(x, y)
    alpha = ((rad <= r) & (rad >= 0.35 * r)).astype(np.uint8) * 255
    return np.dstack([rgb, alpha])


def _panel(img, width):
    import cv2

    h, w = img.shape[:2]
    s = width / w
    return cv2.resize(img, (width, round(h * s)), interpolation=cv2.INTER_AREA), s


def _label(img, text):
    import cv2

    cv2.rectangle(img, (0, 0), (img.shape[1], 26), (0, 0, 0), -1)
    cv2.putText(img, text, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _blend(real_disp, render):
    out = real_disp.astype(np.float32)
    covered = render.any(2)
    out[covered] = 0.5 * out[covered] + 0.5 * render[covered]
    return out.astype(np.uint8)


def refinement_figure(
    real: np.ndarray,
    render_initial: np.ndarray | None,
    render_final: np.ndarray | None,
    matches_real: np.ndarray | None,
    matches_rendered: np.ndarray | None,
    title: str,
    panel_width: int = 720,
    gain: float = 10.0,
) -> np.ndarray:
    """The 2×2 verification sheet (RGB uint8). Match positions are COLMAP pixels of the real image."""
    import cv2

    disp = _display(real)
    blank = np.zeros_like(real)
    tl, s = _panel(disp, panel_width)
    tr, _ = _panel(_blend(disp, render_initial) if render_initial is not None else blank, panel_width)
    bl, _ = _panel(_blend(disp, render_final) if render_final is not None else blank, panel_width)
    br, _ = _panel((cv2.cvtColor(cv2.cvtColor(disp, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB) * 0.6).astype(np.uint8), panel_width)
    n = 0
    if matches_real is not None and len(matches_real):
        off = matches_rendered - matches_real
        col = direction_colours(off)
        p = (matches_real - 0.5) * s
        q = p + gain * off * s
        for a, b, c in zip(p, q, col):
            c = tuple(int(v) for v in c)
            cv2.line(br, (int(round(a[0])), int(round(a[1]))), (int(round(b[0])), int(round(b[1]))), c, 1, cv2.LINE_AA)
            cv2.circle(br, (int(round(a[0])), int(round(a[1]))), 2, c, -1, cv2.LINE_AA)
        n = len(matches_real)
    wheel = colour_wheel()
    h, w = wheel.shape[:2]
    y0, x0 = br.shape[0] - h - 6, br.shape[1] - w - 6
    roi = br[y0 : y0 + h, x0 : x0 + w].astype(np.float32)
    a = wheel[..., 3:4].astype(np.float32) / 255.0
    br[y0 : y0 + h, x0 : x0 + w] = (a * wheel[..., :3] + (1 - a) * roi).astype(np.uint8)
    _label(tl, f"{title}: real image (contrast stretched)")
    _label(tr, "rendering at the initial pose" if render_initial is not None else "no rendering at the initial pose")
    _label(bl, "rendering at the refined pose" if render_final is not None else "not refined (failed)")
    _label(
        br,
        f"{n} matches at the refined pose: offset real->rendered x{gain:g}, colour = direction"
        if matches_real is not None
        else "no refined pose: no verification matches",
    )
    return np.vstack([np.hstack([tl, tr]), np.hstack([bl, br])])
