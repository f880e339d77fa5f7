"""Figures a person can judge at a glance.

* ``refinement_figure``: the refinement's visual verification (the paper's Fig. 5/6). One JPEG per
  query, a 2×2 sheet: the real image (brightened for display); the rendering at the initial pose
  blended over it; the rendering at the refined pose blended over it; and the matches between the
  real image and the rendering at the refined pose, drawn as lines from the real to the rendered
  position (lengthened ``gain`` times) and coloured by the direction of that 2D offset on a colour
  wheel (legend in the corner): random colours mean a right pose, a region of one colour a pose
  error there.
* ``intensity_difference``: rendering minus real image after histogram equalisation, on a diverging
  colour map (the paper's Fig. 9): little structure at a right pose, doubled edges at a wrong one.
* ``baseline_sheet``: one row per pose under review (the refined pose, the baselines'), each with the
  blended rendering + coloured offsets and the intensity difference at that pose.
* ``cumulative_plot``: the cumulative distributions of position and rotation differences between
  methods (the paper's Fig. 4/7), a PNG written with matplotlib's Agg canvas (no pyplot state)."""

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


def _draw_offsets(panel, matches_real, matches_rendered, scale, gain):
    """Draw, in place on ``panel`` (a view of the real image resized by ``scale``), each match as a
    line from its real to its rendered position, the offset lengthened ``gain`` times, coloured by
    its direction, with a dot at the real position; and the colour wheel legend in the bottom right
    corner (drawn also without matches). Match positions are COLMAP pixels of the real image (pixel
    centre at +0.5). Returns the number of matches drawn."""
    import cv2

    n = 0
    if matches_real is not None and len(matches_real):
        off = matches_rendered - matches_real
        col = direction_colours(off)
        p = (matches_real - 0.5) * scale
        q = p + gain * off * scale
        for a, b, c in zip(p, q, col):
            c = tuple(int(v) for v in c)
            cv2.line(panel, (int(round(a[0])), int(round(a[1]))), (int(round(b[0])), int(round(b[1]))), c, 1, cv2.LINE_AA)
            cv2.circle(panel, (int(round(a[0])), int(round(a[1]))), 2, c, -1, cv2.LINE_AA)
        n = len(matches_real)
    wheel = colour_wheel()
    h, w = wheel.shape[:2]
    y0, x0 = panel.shape[0] - h - 6, panel.shape[1] - w - 6
    roi = panel[y0 : y0 + h, x0 : x0 + w].astype(np.float32)
    a = wheel[..., 3:4].astype(np.float32) / 255.0
    panel[y0 : y0 + h, x0 : x0 + w] = (a * wheel[..., :3] + (1 - a) * roi).astype(np.uint8)
    return n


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
    n = _draw_offsets(br, matches_real, matches_rendered, s, gain)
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


def intensity_difference(real_rgb: np.ndarray, render_rgb: np.ndarray, full_scale: float = 255.0) -> np.ndarray:
    """The paper's Fig. 9 (RGB uint8, the real image's size): rendering minus real image, both in
    grayscale and histogram-equalised, on a diverging colour map: white where they agree, red where
    the rendering is brighter, blue where it is darker (saturated at ``full_scale`` of the 0..255
    equalised range); dark grey where nothing is rendered. At a right pose the difference shows
    little structure; a wrong pose shows doubled edges (a red and a blue copy of each edge).

    Both images are equalised over the same pixels, those the rendering covers (``render.any(2)``),
    not over the whole frame: the rendering's empty background (black, often a large part of a
    night query's sky) and the real image's pixels there would otherwise take a share of each
    histogram that differs between the two images, shift the equalised intensities of the covered
    part and leave an offset in the difference that is no pose error. Over the same pixels, both
    equalised images have the same (near uniform) distribution there, which removes the exposure
    and contrast gap between a night photo and a day-textured rendering."""
    import cv2

    if real_rgb.shape[:2] != render_rgb.shape[:2]:
        raise ValueError(
            f"real image {real_rgb.shape[1]}x{real_rgb.shape[0]} and rendering {render_rgb.shape[1]}x{render_rgb.shape[0]} differ in size"
        )
    covered = render_rgb.any(2)
    out = np.full(real_rgb.shape[:2] + (3,), 48, np.uint8)
    if not covered.any():
        return out
    real_g = cv2.cvtColor(np.ascontiguousarray(real_rgb), cv2.COLOR_RGB2GRAY)[covered]
    render_g = cv2.cvtColor(np.ascontiguousarray(render_rgb), cv2.COLOR_RGB2GRAY)[covered]
    # cv2.equalizeHist over the covered pixels only: equalise them as a one-row image
    real_eq = cv2.equalizeHist(real_g[None])[0].astype(np.float32)
    render_eq = cv2.equalizeHist(render_g[None])[0].astype(np.float32)
    t = np.clip((render_eq - real_eq) / full_scale, -1.0, 1.0)
    fade = 255.0 * (1.0 - np.abs(t))  # the colour's other two channels: 255 at t=0 (white), 0 at |t|=1
    rgb = np.stack(
        [np.where(t > 0, 255.0, fade), fade, np.where(t < 0, 255.0, fade)],
        1,
    )
    out[covered] = np.round(rgb).astype(np.uint8)
    return out


def baseline_sheet(real: np.ndarray, rows: list[dict], title: str, panel_width: int = 480, gain: float = 10.0) -> np.ndarray:
    """The registration baselines' review sheet (RGB uint8): a title bar, then one row per pose under
    review. Each row is a dict ``{"label", "render" (RGB, the real image's size, or None), "matches_real",
    "matches_rendered" ((N, 2) COLMAP pixels of the real image, or None), "note"}``; its columns: the
    rendering at that pose blended over the contrast-stretched real image with the matches' offsets
    (real->rendered, ``gain`` times, coloured by direction, legend in the corner), and the
    ``intensity_difference`` at that pose. A row without a rendering (the method found no pose for this
    query) shows the real image dimmed, labelled "<label>: no pose (<note>)", and a black difference panel.
    All panels are ``panel_width`` wide with the real image's aspect ratio."""
    disp = _display(real)
    out_rows = []
    for row in rows:
        label, note, render = row["label"], row.get("note", ""), row.get("render")
        if render is None:
            left, _ = _panel((disp.astype(np.float32) * 0.35).astype(np.uint8), panel_width)
            _label(left, f"{label}: no pose ({note})" if note else f"{label}: no pose")
            right = _label(np.zeros_like(left), f"{label}: no pose, no intensity difference")
        else:
            if render.shape[:2] != real.shape[:2]:
                raise ValueError(
                    f"{label}: rendering {render.shape[1]}x{render.shape[0]} is not the real image's size {real.shape[1]}x{real.shape[0]}"
                )
            left, s = _panel(_blend(disp, render), panel_width)
            n = _draw_offsets(left, row.get("matches_real"), row.get("matches_rendered"), s, gain)
            text = f"{label}: {n} matches, offset x{gain:g}" if row.get("matches_real") is not None else f"{label}: no matches"
            _label(left, f"{text}; {note}" if note else text)
            right, _ = _panel(intensity_difference(real, render), panel_width)
            _label(right, f"{label}: rendering - real, equalised (red +, blue -)")
        out_rows.append(np.hstack([left, right]))
    sheet = np.vstack(out_rows) if out_rows else np.zeros((0, 2 * panel_width, 3), np.uint8)
    bar = np.zeros((34, sheet.shape[1], 3), np.uint8)
    _title(bar, title)
    return np.vstack([bar, sheet])


def _title(bar, text):
    import cv2

    cv2.putText(bar, text, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 1, cv2.LINE_AA)
    return bar


POSITION_FLOOR_M = 1e-4
ROTATION_FLOOR_DEG = 1e-3


def cumulative_fraction(values, grid) -> np.ndarray:
    """The fraction of ALL ``values`` that are <= each ``grid`` value; NaN and inf values (no pose)
    never count, so a method that failed half the queries tops out at 0.5. No values: all zeros."""
    v = np.asarray(values, dtype=np.float64).ravel()
    g = np.asarray(grid, dtype=np.float64)
    if v.size == 0:
        return np.zeros(g.shape)
    finite = np.sort(v[np.isfinite(v)])
    return np.searchsorted(finite, g, side="right") / v.size


def cumulative_plot(curves: dict, path, title: str, thresholds=None) -> dict:
    """The paper's Fig. 4/7: writes a PNG at ``path`` with two axes, the cumulative fraction of queries
    against the position difference (m) and against the rotation difference (deg), both on log axes,
    one step curve per label. ``curves``: ``{label: (position_differences_m, rotation_differences_deg)}``,
    one value per query; NaN / inf (no pose) count as never reached (see ``cumulative_fraction``);
    values below 1e-4 m / 1e-3 deg (0 included) are drawn at that floor. ``thresholds``: (m, deg) pairs,
    drawn as vertical dotted lines. Returns ``{label: {"n": queries, "n_finite": queries with both
    differences finite}}``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2, sharey=True)
    floors = (POSITION_FLOOR_M, ROTATION_FLOOR_DEG)
    data = {}
    arrays = {}
    for label, (pos, rot) in curves.items():
        pos, rot = np.asarray(pos, np.float64).ravel(), np.asarray(rot, np.float64).ravel()
        if pos.size != rot.size:
            raise ValueError(f"{label}: {pos.size} position but {rot.size} rotation differences")
        data[label] = {"n": int(pos.size), "n_finite": int((np.isfinite(pos) & np.isfinite(rot)).sum())}
        arrays[label] = (pos, rot)
    for k, (ax, floor) in enumerate(zip(axes, floors)):
        marks = [t[k] for t in thresholds or []]
        finite = [np.maximum(a[k][np.isfinite(a[k])], floor) for a in arrays.values()]
        top = max([floor * 10] + [v.max() for v in finite if v.size] + marks) * 2
        for label, (pos, rot) in arrays.items():
            v = (pos, rot)[k]
            v = np.where(np.isfinite(v), np.maximum(v, floor), v)  # NaN / inf stay: never reached
            grid = np.concatenate([[floor], np.sort(v[np.isfinite(v)]), [top]])
            d = data[label]
            failed = d["n"] - int(np.isfinite(v).sum())
            name = f"{label} (n={d['n']}" + (f", {failed} without a pose)" if failed else ")")
            ax.step(grid, cumulative_fraction(v, grid), where="post", label=name, lw=1.6)
        for m in marks:
            ax.axvline(m, color="0.3", ls=":", lw=1.2)
            ax.text(m, 1.01, f"{m:g}", ha="center", va="bottom", fontsize=8, color="0.3", transform=ax.get_xaxis_transform())
        ax.set_xscale("log")
        ax.set_xlim(floor * 0.8, top)
        ax.set_ylim(0, 1.02)
        ax.grid(True, which="major", alpha=0.3)
        ax.grid(True, which="minor", alpha=0.1)
    axes[0].set_xlabel(f"position difference [m] (values < {POSITION_FLOOR_M:g} m drawn at {POSITION_FLOOR_M:g})")
    axes[1].set_xlabel(f"rotation difference [deg] (values < {ROTATION_FLOOR_DEG:g}° drawn at {ROTATION_FLOOR_DEG:g})")
    axes[0].set_ylabel("fraction of queries")
    axes[0].legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, format="png", dpi=110)
    return data


def calibration_plot(points: dict, path, title: str, multiples=(1, 3)) -> None:
    """Log-log scatter of the true error (y) against an uncertainty estimate (x), one colour per estimate,
    position and rotation side by side, with the lines y = k·x for ``multiples``: a point below the line
    y = k·x is a query whose true error the estimate times k bounds. ``points``: ``{label: (estimate_m,
    true_m, estimate_deg, true_deg)}`` (arrays, one value per query; non-finite values are left out;
    values below the floors are drawn at them)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    for k, (ax, floor, unit) in enumerate(zip(axes, (POSITION_FLOOR_M, ROTATION_FLOOR_DEG), ("m", "deg"))):
        lo, hi = np.inf, 0.0
        for label, arrays in points.items():
            x, y = np.asarray(arrays[2 * k], float), np.asarray(arrays[2 * k + 1], float)
            ok = np.isfinite(x) & np.isfinite(y)
            x, y = np.maximum(x[ok], floor), np.maximum(y[ok], floor)
            if x.size:
                lo, hi = min(lo, x.min(), y.min()), max(hi, x.max(), y.max())
                ax.scatter(x, y, s=14, alpha=0.75, label=f"{label} (n={x.size})")
        if hi > 0:
            span = np.array([lo / 2, hi * 2])
            for m in multiples:
                ax.plot(span, m * span, color="0.3", ls="-" if m == 1 else ":", lw=1)
                x = span[0] * 1.5  # each label on its line near the lower left, where the lines are apart
                ax.text(x, m * x * 1.15, f"true = {m:g}× estimate", fontsize=7, color="0.3", ha="left", va="bottom", clip_on=True)
            ax.set_xlim(*span)
            ax.set_ylim(*span)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.grid(True, which="major", alpha=0.3)
        what = "position" if k == 0 else "rotation"
        ax.set_xlabel(f"estimated {what} uncertainty [{unit}]")
        ax.set_ylabel(f"true {what} error [{unit}]")
    axes[0].legend(loc="upper left", fontsize=7)
    fig.suptitle(title)
    fig.savefig(path, format="png", dpi=110)


def texture_figure(
    photo: np.ndarray, vertex_colours: np.ndarray, textured: np.ndarray, name: str, width: int = 640
) -> np.ndarray:
    """One day view three ways, side by side: its photo, the mesh rendered at its pose with the vertex
    colours, and with the texture (rule mesh_texture); below, the middle of each at full resolution."""
    h, w = photo.shape[:2]
    y0, x0 = h // 2 - h // 8, w // 2 - w // 6
    rows = []
    for crop in (False, True):
        panels = []
        for img, text in ((photo, f"photo {name}"), (vertex_colours, "mesh, vertex colours"), (textured, "mesh, texture")):
            img = img[y0 : y0 + h // 4, x0 : x0 + w // 3] if crop else img
            p, _ = _panel(np.ascontiguousarray(img), width)
            panels.append(_label(p, text + (" (middle, full resolution)" if crop else "")))
        rows.append(np.concatenate(panels, 1))
    return np.concatenate(rows, 0)


def mesh_error_map(samples: dict, path, title: str, tolerance_m: float = 0.10, cell_m: float = 1.0) -> None:
    """Where a mesh is wrong and what it misses, against the true surface (rule gt_mesh), in three panels:
    a plan view (x, y; z up) of the share of the mesh's samples farther than ``tolerance_m`` from the true
    surface, per ``cell_m`` cell; the same of the true surface that two database images see and the mesh
    misses by more than ``tolerance_m``; and, per 0.5 m of height, the share of the mesh's samples beyond
    the tolerance (surface floating above the roofs shows at the buildings' height and above).
    ``samples``: :func:`refpose.gt.mesh.evaluate`'s (``mesh``, ``accuracy``, ``true``, ``distance``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    S, acc = np.asarray(samples["mesh"], float), np.asarray(samples["accuracy"], float)
    T, dist = np.asarray(samples["true"], float), np.asarray(samples["distance"], float)
    both = np.concatenate([S[:, :2], T[:, :2]]) if len(T) else S[:, :2]
    lo = np.floor(both.min(0) / cell_m) * cell_m
    hi = np.ceil(both.max(0) / cell_m) * cell_m + cell_m
    edges = [np.arange(lo[k], hi[k] + cell_m / 2, cell_m) for k in (0, 1)]

    def share_map(X, bad):
        n, _, _ = np.histogram2d(X[:, 0], X[:, 1], bins=edges)
        b, _, _ = np.histogram2d(X[:, 0], X[:, 1], bins=edges, weights=bad.astype(float))
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, b / n, np.nan).T  # rows: y

    fig = Figure(figsize=(15, 5.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3, width_ratios=[1, 1, 0.7])
    cm = f"{tolerance_m * 100:g} cm"
    panels = (
        (S, acc > tolerance_m, f"mesh farther than {cm} from the true surface: {np.mean(acc > tolerance_m):.1%}"),
        (
            T,
            dist > tolerance_m,
            f"seen true surface the mesh misses by {cm}: {np.mean(dist > tolerance_m):.1%}" if len(T) else "no true surface seen",
        ),
    )
    for ax, (X, bad, label) in zip(axes[:2], panels):
        ax.set_facecolor("0.85")  # no samples
        if len(X):
            im = ax.imshow(
                share_map(X, bad),
                origin="lower",
                extent=(lo[0], hi[0], lo[1], hi[1]),
                cmap="magma_r",
                vmin=0,
                vmax=1,
                interpolation="nearest",
            )
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(label, fontsize=10)
    if len(S) or len(T):
        fig.colorbar(im, ax=axes[:2], shrink=0.8, label=f"share of the {cell_m:g} m cell's samples (grey: none)")
    ax = axes[2]
    z = S[:, 2]
    edges_z = np.arange(np.floor(z.min()), np.ceil(z.max()) + 0.5, 0.5)
    n, _ = np.histogram(z, edges_z)
    b, _ = np.histogram(z[acc > tolerance_m], edges_z)
    mid = (edges_z[:-1] + edges_z[1:]) / 2
    keep = n > 0
    ax.barh(
        mid[keep],
        (n / n.sum())[keep] / max((n / n.sum()).max(), 1e-12),
        height=0.45,
        color="0.8",
        label="the mesh's area (largest = 1)",
    )
    ax.barh(mid[keep], (b / np.maximum(n, 1))[keep], height=0.25, color="#c0392b", label=f"share beyond {cm}")
    ax.set_xlim(0, 1)
    ax.set_xlabel("share")
    ax.set_ylabel("height z [m]")
    ax.set_title("the mesh by height (0.5 m bins)", fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    fig.suptitle(title)
    fig.savefig(path, format="png", dpi=100)
