"""Textures for the synthetic town: real photographs shipped by scikit-image mixed with procedural
patterns. All functions are deterministic given their ``rng``."""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

# Photographs bundled inside scikit-image (no download): used as wall, ground and poster textures.
PHOTO_NAMES = (
    "brick",
    "gravel",
    "grass",
    "coffee",
    "astronaut",
    "chelsea",
    "rocket",
    "horse",
    "camera",
    "text",
    "moon",
    "coins",
    "page",
    "hubble_deep_field",
    "retina",
    "logo",
)
POSTERS = ("coffee", "astronaut", "chelsea", "rocket", "hubble_deep_field", "retina", "camera", "coins")
WORDS = (
    "CAFE",
    "BAR",
    "HOTEL",
    "PHARMACIE",
    "BOULANGERIE",
    "TABAC",
    "BANK",
    "KIOSK",
    "PIZZA",
    "BOOKS",
    "OPTIC",
    "FLORIST",
    "MARKET",
    "POST",
    "CINEMA",
    "SALON",
    "DELI",
    "TAILOR",
    "GALLERY",
    "HOSTEL",
)


@lru_cache(maxsize=None)
def photo(name: str) -> np.ndarray:
    """A scikit-image photograph as RGB uint8 (grey ones are replicated to 3 channels)."""
    import skimage.data

    img = np.asarray(getattr(skimage.data, name)())
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    if img.ndim == 2:
        if img.dtype != np.uint8:
            img = (255 * (img - img.min()) / max(1e-9, np.ptp(img))).astype(np.uint8)
        img = np.repeat(img[:, :, None], 3, axis=2)
    img = img[:, :, :3]
    if img.dtype != np.uint8:
        img = (255 * np.clip(img, 0, 1)).astype(np.uint8)
    return np.ascontiguousarray(img)


def value_noise(h: int, w: int, rng: np.random.Generator, scales=(4, 16, 64), weights=(0.5, 0.3, 0.2)) -> np.ndarray:
    """Smooth multi-octave noise in [0, 1] (float32), deterministic from ``rng``."""
    out = np.zeros((h, w), np.float32)
    for s, wgt in zip(scales, weights):
        gh, gw = max(2, h // s + 2), max(2, w // s + 2)
        g = rng.random((gh, gw)).astype(np.float32)
        out += wgt * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
    out -= out.min()
    return out / max(1e-6, out.max())


def quilt(
    h: int, w: int, sources, px_per_m: float, rng: np.random.Generator, src_m: float = 1.6, patch_m: float = 0.7
) -> np.ndarray:
    """A texture unique to one surface, quilted from randomly chosen, rotated and flipped patches of
    real photographs (``sources``: names; each photo spans ``src_m`` metres). Every wall gets its own
    arrangement, so two walls made of the same photo never match each other consistently (a shared
    tile would give SfM false, geometrically consistent matches)."""
    p = max(8, int(round(patch_m * px_per_m)))
    step = max(4, int(p * 0.75))
    acc = np.zeros((h + 2 * p, w + 2 * p, 3), np.float32)
    wsum = np.zeros((h + 2 * p, w + 2 * p, 1), np.float32)
    ramp = np.minimum(np.arange(p) + 1, p - np.arange(p)).astype(np.float32)
    win = np.minimum(ramp[:, None], ramp[None, :])
    win = (np.minimum(win, p - step + 1) / (p - step + 1))[..., None]
    srcs = []
    for name in sources:
        img = photo(name)
        s = px_per_m * src_m / img.shape[1]
        srcs.append(
            cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR).astype(np.float32)
        )
    for y in range(-(step // 2), h, step):
        for x in range(-(step // 2), w, step):
            src = srcs[int(rng.integers(len(srcs)))]
            if src.shape[0] <= p or src.shape[1] <= p:
                src = cv2.resize(src, (p + 2, p + 2))
            sy, sx = int(rng.integers(0, src.shape[0] - p)), int(rng.integers(0, src.shape[1] - p))
            patch = np.rot90(src[sy : sy + p, sx : sx + p], int(rng.integers(4)))
            if rng.random() < 0.5:
                patch = patch[:, ::-1]
            patch = patch * rng.uniform(0.85, 1.15)
            y0, x0 = y + step // 2, x + step // 2
            acc[y0 : y0 + p, x0 : x0 + p] += patch * win
            wsum[y0 : y0 + p, x0 : x0 + p] += win
    out = acc[step // 2 : step // 2 + h, step // 2 : step // 2 + w] / np.maximum(
        wsum[step // 2 : step // 2 + h, step // 2 : step // 2 + w], 1e-6
    )
    return np.clip(out, 0, 255).astype(np.uint8)


def tint(img: np.ndarray, color, amount: float) -> np.ndarray:
    """Blend an RGB uint8 image towards ``color`` multiplicatively."""
    c = np.asarray(color, np.float32).reshape(1, 1, 3)
    f = img.astype(np.float32) * ((1 - amount) + amount * c / 255.0 * 1.6)
    return np.clip(f, 0, 255).astype(np.uint8)


def plaster(h, w, rng, color, strength=1.0) -> np.ndarray:
    """Painted plaster: a base colour with stains and grain. ``strength`` < 0.2 gives the weakly
    textured walls that defeat feature matching."""
    n = value_noise(h, w, rng, scales=(3, 12, 48, 160), weights=(0.35, 0.3, 0.2, 0.15))
    grain = rng.normal(0, 1, (h, w)).astype(np.float32)
    base = np.asarray(color, np.float32).reshape(1, 1, 3)
    v = 1.0 + strength * (0.45 * (n[..., None] - 0.5) + 0.06 * grain[..., None])
    return np.clip(base * v, 0, 255).astype(np.uint8)


def weathering(
    tex: np.ndarray, px_per_m: float, rng: np.random.Generator, density: float = 12.0, strength: float = 1.0
) -> np.ndarray:
    """Unique marks on a surface (stains, chips, dirt, patches, a few scribbles), ``density`` per m²:
    they make repeated photo tiles distinguishable, as real walls are, so SIFT matches are unambiguous."""
    h, w = tex.shape[:2]
    out = tex.astype(np.float32)
    area = (h / px_per_m) * (w / px_per_m)
    n = int(rng.poisson(density * area))
    layer = np.zeros((h, w), np.float32)
    if n:
        xs, ys = rng.integers(0, w, n), rng.integers(0, h, n)
        sizes = np.exp(rng.uniform(np.log(0.02), np.log(0.22), n)) * px_per_m
        tones = rng.choice([-1.0, 1.0], n, p=[0.7, 0.3]) * rng.uniform(0.15, 0.45, n)
        angles = rng.uniform(0, 180, n)
        ecc = rng.uniform(0.3, 1.0, n)
        for x, y, sz, tone, ang, e in zip(xs, ys, sizes, tones, angles, ecc):
            ax = (max(1, int(sz)), max(1, int(sz * e)))
            cv2.ellipse(layer, (int(x), int(y)), ax, float(ang), 0, 360, float(tone), -1, cv2.LINE_AA)
    for _ in range(int(rng.poisson(0.3 * area))):  # scribbles and cracks
        pts = np.cumsum(rng.normal(0, 0.12 * px_per_m, (int(rng.integers(3, 9)), 2)), 0) + rng.uniform([0, 0], [w, h])
        cv2.polylines(
            layer, [pts.astype(np.int32)], False, float(-rng.uniform(0.2, 0.5)), max(1, int(0.015 * px_per_m)), cv2.LINE_AA
        )
    layer = cv2.GaussianBlur(layer, (0, 0), max(0.6, 0.01 * px_per_m))
    out *= np.clip(1.0 + strength * layer, 0.2, 2.0)[..., None]
    return np.clip(out, 0, 255).astype(np.uint8)


def wall_material(kind: str, h: int, w: int, px_per_m: float, rng: np.random.Generator) -> np.ndarray:
    """Base wall texture of a facade."""
    color = rng.choice(
        [
            (200, 180, 150),
            (225, 215, 190),
            (180, 120, 90),
            (150, 160, 170),
            (235, 230, 220),
            (190, 170, 200),
            (170, 190, 160),
            (210, 170, 120),
        ]
    )
    if kind == "brick":
        # skimage's brick photo shows ~ 1.6 m of wall
        t = tint(quilt(h, w, ["brick"], px_per_m, rng, src_m=1.6, patch_m=0.8), color, 0.6)
        return weathering(t, px_per_m, rng, density=6.0)
    if kind == "stone":
        t = tint(quilt(h, w, ["gravel", "moon"], px_per_m, rng, src_m=2.0, patch_m=0.6), color, 0.5)
        return weathering(t, px_per_m, rng, density=6.0)
    if kind == "weak":
        return weathering(plaster(h, w, rng, color, strength=0.12), px_per_m, rng, density=0.3, strength=0.3)
    return weathering(plaster(h, w, rng, color, strength=1.0), px_per_m, rng, density=14.0)


def _window(tex, glow, x0, y0, x1, y1, rng, lit_p, px_per_m):
    """Draw one window (frame, panes, glass) and, when lit at night, its glow."""
    frame = int(rng.choice([40, 230, 120, 70]))
    fcol = (frame, frame, frame) if rng.random() < 0.6 else tuple(int(c) for c in rng.integers(30, 200, 3))
    t = max(1, int(0.06 * px_per_m))
    cv2.rectangle(tex, (x0, y0), (x1, y1), fcol, -1)
    gx0, gy0, gx1, gy1 = x0 + t, y0 + t, x1 - t, y1 - t
    if gx1 <= gx0 or gy1 <= gy0:
        return
    gh, gw = gy1 - gy0, gx1 - gx0
    # glass: a sky-ish reflection gradient with a random tilt, sometimes curtains behind it
    ys = np.linspace(0, 1, gh, dtype=np.float32)[:, None]
    xs = np.linspace(0, 1, gw, dtype=np.float32)[None, :]
    a = rng.uniform(-0.8, 0.8)
    g = np.clip(0.25 + 0.5 * (ys + a * xs) / (1 + abs(a)), 0, 1)
    glass = np.stack([60 + 70 * g, 80 + 80 * g, 100 + 90 * g], axis=-1)
    if rng.random() < 0.4:
        curtain = np.asarray(rng.integers(90, 230, 3), np.float32)
        folds = 0.8 + 0.2 * np.sin(xs * rng.uniform(20, 40))
        glass = 0.45 * glass + 0.55 * curtain * folds[..., None]
    tex[gy0:gy1, gx0:gx1] = np.clip(glass, 0, 255).astype(np.uint8)
    # mullions
    cv2.line(tex, ((gx0 + gx1) // 2, gy0), ((gx0 + gx1) // 2, gy1), fcol, t)
    if gh > 1.1 * gw:
        cv2.line(tex, (gx0, gy0 + gh // 3), (gx1, gy0 + gh // 3), fcol, t)
    # sill
    cv2.rectangle(tex, (x0 - t, y1), (x1 + t, min(tex.shape[0] - 1, y1 + 2 * t)), (200, 200, 195), -1)
    if glow is not None and rng.random() < lit_p:
        warm = np.array([255, rng.uniform(170, 220), rng.uniform(90, 150)], np.float32) * rng.uniform(0.45, 1.0)
        if rng.random() < 0.15:
            warm = np.array([150, 190, 255], np.float32) * rng.uniform(0.4, 0.8)  # a TV-blue window
        shade = 0.75 + 0.25 * value_noise(gh, gw, rng, scales=(4, 16), weights=(0.6, 0.4))
        glow[gy0:gy1, gx0:gx1] = np.clip(warm * shade[..., None], 0, 255).astype(np.uint8)
        cv2.line(glow, ((gx0 + gx1) // 2, gy0), ((gx0 + gx1) // 2, gy1), (0, 0, 0), t)


def _sign(tex, glow, x0, y0, x1, y1, rng, lit):
    bg = tuple(int(c) for c in rng.integers(0, 255, 3))
    fg = tuple(255 - c for c in bg) if sum(bg) < 380 else (20, 20, 20)
    cv2.rectangle(tex, (x0, y0), (x1, y1), bg, -1)
    word = f"{rng.choice(WORDS)} {int(rng.integers(1, 100))}" if rng.random() < 0.7 else str(rng.choice(WORDS))
    h, w = y1 - y0, x1 - x0
    scale = 1.0
    (tw, th), _ = cv2.getTextSize(word, cv2.FONT_HERSHEY_DUPLEX, scale, 2)
    scale = min(0.8 * h / th, 0.9 * w / tw)
    thick = max(1, int(scale * 2))
    (tw, th), _ = cv2.getTextSize(word, cv2.FONT_HERSHEY_DUPLEX, scale, thick)
    org = (x0 + (w - tw) // 2, y0 + (h + th) // 2)
    cv2.putText(tex, word, org, cv2.FONT_HERSHEY_DUPLEX, scale, fg, thick, cv2.LINE_AA)
    if glow is not None and lit:
        col = np.array(fg if sum(fg) > 200 else (255, 240, 200), np.float32)
        gl = np.zeros((h, w, 3), np.uint8)
        cv2.putText(
            gl, word, (org[0] - x0, org[1] - y0), cv2.FONT_HERSHEY_DUPLEX, scale, tuple(int(c) for c in col), thick, cv2.LINE_AA
        )
        glow[y0:y1, x0:x1] = np.maximum(glow[y0:y1, x0:x1], gl)
        cv2.rectangle(glow, (x0, y0), (x1, y1), tuple(int(0.35 * c) for c in col), max(1, thick))


def _poster(tex, x0, y0, x1, y1, rng):
    """A poster: a random window of a random photograph (no two posters show the same picture area
    in practice, which would be a repeated planar pattern)."""
    full = photo(str(rng.choice(POSTERS)))
    fh, fw = full.shape[:2]
    ch, cw = int(fh * rng.uniform(0.25, 0.45)), int(fw * rng.uniform(0.25, 0.45))
    cy, cx = int(rng.integers(0, fh - ch)), int(rng.integers(0, fw - cw))
    p = full[cy : cy + ch, cx : cx + cw]
    h, w = y1 - y0, x1 - x0
    ph, pw = p.shape[:2]
    s = max(h / ph, w / pw)
    p = cv2.resize(p, (int(np.ceil(pw * s)), int(np.ceil(ph * s))), interpolation=cv2.INTER_AREA)
    oy, ox = (p.shape[0] - h) // 2, (p.shape[1] - w) // 2
    tex[y0:y1, x0:x1] = p[oy : oy + h, ox : ox + w]


def facade(
    width_m: float,
    height_m: float,
    px_per_m: float,
    rng: np.random.Generator,
    *,
    wall: str = "plaster",
    floor_h: float = 3.0,
    shop: bool = True,
    lit_p: float = 0.35,
    blank: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """A facade texture (albedo, RGB uint8) and its night emission (RGB uint8, mostly black).

    Row 0 of the textures is the top of the wall. ``blank`` gives a windowless weak wall.
    """
    w = max(8, int(round(width_m * px_per_m)))
    h = max(8, int(round(height_m * px_per_m)))
    tex = wall_material("weak" if blank else wall, h, w, px_per_m, rng)
    glow = np.zeros_like(tex)
    if blank:
        return tex, glow
    m = px_per_m
    n_floors = max(1, int(height_m // floor_h))
    win_w = rng.uniform(0.9, 1.5)
    win_h = rng.uniform(1.3, 1.9)
    spacing = win_w + rng.uniform(0.8, 1.8)
    n_cols = max(1, int((width_m - 0.8) // spacing))
    margin = (width_m - n_cols * spacing) / 2 + (spacing - win_w) / 2
    # cornice / string courses
    band = tuple(int(c) for c in np.clip(np.asarray(tex[h // 2, w // 2], int) * 0.8, 0, 255))
    for f in range(1, n_floors):
        y = int(h - f * floor_h * m)
        cv2.rectangle(tex, (0, y - int(0.08 * m)), (w - 1, y + int(0.08 * m)), band, -1)
    for f in range(n_floors):
        y_floor = height_m - f * floor_h  # metres from top of texture to the floor's bottom (top=0)
        if f == 0 and shop:
            # ground floor: door + shop window + sign or poster
            door_x = rng.uniform(0.5, max(0.6, width_m - 1.7))
            x0, x1 = int(door_x * m), int((door_x + 1.2) * m)
            y0, y1 = int((y_floor - 2.3) * m), int(y_floor * m) - 1
            dcol = tuple(int(c) for c in rng.integers(30, 160, 3))
            cv2.rectangle(tex, (x0, y0), (x1, y1), dcol, -1)
            cv2.rectangle(tex, (x0 + int(0.1 * m), y0 + int(0.1 * m)), (x1 - int(0.1 * m), y0 + int(1.0 * m)), (70, 90, 100), -1)
            cv2.circle(tex, (x1 - int(0.2 * m), y0 + int(1.2 * m)), max(1, int(0.05 * m)), (220, 200, 80), -1)
            # shop window on the wider side of the door
            if door_x > width_m / 2:
                sx0, sx1 = 0.4, door_x - 0.4
            else:
                sx0, sx1 = door_x + 1.6, width_m - 0.4
            if sx1 - sx0 > 1.0:
                _window(tex, glow, int(sx0 * m), int((y_floor - 2.2) * m), int(sx1 * m), int((y_floor - 0.5) * m), rng, 0.7, m)
                if rng.random() < 0.8:
                    _sign(
                        tex,
                        glow,
                        int(sx0 * m),
                        int((y_floor - 2.9) * m),
                        int(sx1 * m),
                        int((y_floor - 2.35) * m),
                        rng,
                        rng.random() < 0.6,
                    )
            if rng.random() < 0.5 and door_x > 1.8:
                px0 = 0.3
                _poster(tex, int(px0 * m), int((y_floor - 2.0) * m), int((px0 + 0.8) * m), int((y_floor - 0.8) * m), rng)
            continue
        top = y_floor - floor_h + (floor_h - win_h) * 0.6
        for c in range(n_cols):
            x0 = margin + c * spacing
            if rng.random() < 0.06:
                continue  # a bricked-up window
            _window(tex, glow, int(x0 * m), int(top * m), int((x0 + win_w) * m), int((top + win_h) * m), rng, lit_p, m)
    return tex, glow


def ground(kind: str, size_px: int, px_per_m: float, rng: np.random.Generator, weather: bool = True) -> np.ndarray:
    """A ground texture (``size_px`` square) covering ``size_px / px_per_m`` metres: large enough to
    span a whole plaza or street without repeating, weathered so no two places look alike."""
    if kind == "cobble":
        t = tint(quilt(size_px, size_px, ["brick", "gravel"], px_per_m, rng, src_m=1.2, patch_m=0.9), (150, 140, 130), 0.7)
    elif kind == "asphalt":
        t = tint(quilt(size_px, size_px, ["gravel", "grass"], px_per_m, rng, src_m=1.5, patch_m=0.8), (90, 90, 95), 0.9)
        t = (t.astype(np.float32) * 0.7).astype(np.uint8)
    else:  # grass
        t = quilt(size_px, size_px, ["grass"], px_per_m, rng, src_m=2.0)
    n = value_noise(size_px, size_px, rng, scales=(8, 32, 256), weights=(0.3, 0.3, 0.4))
    t = np.clip(t.astype(np.float32) * (0.8 + 0.4 * n[..., None]), 0, 255).astype(np.uint8)
    return weathering(t, px_per_m, rng, density=8.0) if weather else t


def sky(h: int, w: int, up_y: np.ndarray, rng: np.random.Generator, night: bool) -> np.ndarray:
    """Sky colour (linear RGB float32) for every pixel, from the elevation of its ray
    (``up_y``: sine of the elevation angle, per pixel) plus soft clouds."""
    e = np.clip(up_y, -0.2, 1.0)[..., None]
    if night:
        horizon = np.array([0.012, 0.010, 0.012])  # light pollution
        zenith = np.array([0.001, 0.0015, 0.004])
    else:
        horizon = np.array([0.75, 0.80, 0.88])
        zenith = np.array([0.20, 0.38, 0.80])
    t = np.clip(e / 0.6, 0, 1)
    col = (1 - t) * horizon + t * zenith
    clouds = value_noise(h, w, rng, scales=(16, 64, 200), weights=(0.2, 0.4, 0.4))
    c = np.clip((clouds - 0.55) * 3, 0, 1)[..., None] * (0.6 if not night else 0.3)
    col = col * (1 - c) + c * (horizon * (1.1 if not night else 1.5))
    return col.astype(np.float32)
