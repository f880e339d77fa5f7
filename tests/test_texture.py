"""The mesh texture (refpose.mvs.texture): baked from a photo, a rendering at the photo's pose gives the
photo back; occluded texels keep the vertex colours; the atlas packs squares without overlap; the files
read back and are refused with the file named when broken."""

import numpy as np
import pycolmap
import pytest

from refpose.errors import InputError
from refpose.mvs.conf import TextureConf
from refpose.mvs.texture import bake, exposure_gains, pack, read_textured_mesh, write_textured_mesh
from refpose.poses import Pose
from refpose.render import PyrenderRenderer, RaycastRenderer, make_renderer

W, H, FOCAL = 160, 120, 100.0
IDENTITY = Pose(np.array([1.0, 0, 0, 0]), np.zeros(3))


def _camera():
    return pycolmap.Camera(model="PINHOLE", width=W, height=H, params=[FOCAL, FOCAL, W / 2, H / 2])


def _grid_plane(z, half=4.0, n=12):
    """A plane at z-depth ``z`` facing the camera, |x|, |y| < ``half``, cut into 2 n² triangles."""
    xs = np.linspace(-half, half, n + 1)
    X, Y = np.meshgrid(xs, xs)
    V = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1)
    k = np.arange(n * (n + 1)).reshape(n, n + 1)[:, :n].ravel()
    F = np.concatenate([np.stack([k, k + 1, k + n + 1], 1), np.stack([k + 1, k + n + 2, k + n + 1], 1)])
    return V, F[:, ::-1].copy()  # facing the camera (pyrender culls back faces)


def _photo(rng):
    """High-frequency content: 3-pixel checks of random colours, which vertex colours 0.67 m apart
    (17 pixels at 4 m) cannot hold."""
    checks = rng.integers(0, 256, (H // 3 + 1, W // 3 + 1, 3), dtype=np.uint8)
    return np.repeat(np.repeat(checks, 3, 0), 3, 1)[:H, :W].copy()


def _vertex_colours(V, photo):
    """The photo's colours at the vertices' pixels (what fusion gives a vertex), grey outside it."""
    u = np.round(V[:, 0] / V[:, 2] * FOCAL + W / 2 - 0.5).astype(int)
    v = np.round(V[:, 1] / V[:, 2] * FOCAL + H / 2 - 0.5).astype(int)
    C = np.full((len(V), 3), 0.5)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    C[inside] = photo[v[inside], u[inside]] / 255.0
    return C


def test_a_rendering_at_the_photos_pose_gives_the_photo_back():
    rng = np.random.default_rng(0)
    photo = _photo(rng)
    V, F = _grid_plane(4.0)
    C = _vertex_colours(V, photo)
    # 1 pixel is 4 cm on the plane: texels of 1 cm
    atlas, uv, rep = bake(
        V, F, C, [("photo", _camera(), IDENTITY)], lambda name: photo, TextureConf(texel_m=0.01, texture_visibility_stride=1)
    )
    cen = V[F].mean(1)
    in_view = (np.abs(cen[:, 0] / cen[:, 2] * FOCAL) < W / 2) & (np.abs(cen[:, 1] / cen[:, 2] * FOCAL) < H / 2)
    assert rep["faces_seen"] >= in_view.sum() and rep["texels_occluded"] == 0
    textured, depth = RaycastRenderer(V, F, C, texture=(uv, atlas)).render(_camera(), IDENTITY)
    plain, _ = RaycastRenderer(V, F, C).render(_camera(), IDENTITY)
    assert np.isfinite(depth).all()
    inner = (slice(2, -2), slice(2, -2))  # the border pixels' texels lie beside the photo
    err = np.abs(textured[inner].astype(int) - photo[inner]).mean()
    base = np.abs(plain[inner].astype(int) - photo[inner]).mean()
    # bilinear texels at a quarter pixel reproduce 3-pixel checks up to their edges' blur
    assert err < 12, err
    assert base > 50 and err < base / 5, (err, base)


def test_pyrender_draws_the_texture_as_the_ray_caster_does():
    rng = np.random.default_rng(1)
    photo = _photo(rng)
    V, F = _grid_plane(4.0)
    C = np.full((len(V), 3), 0.5)
    atlas, uv, _ = bake(
        V, F, C, [("photo", _camera(), IDENTITY)], lambda name: photo, TextureConf(texel_m=0.01, texture_visibility_stride=1)
    )
    pose = IDENTITY
    gl = PyrenderRenderer(V, F, C, texture=(uv, atlas))
    try:
        a, da = gl.render(_camera(), pose)
    finally:
        gl.close()
    b, db = RaycastRenderer(V, F, C, texture=(uv, atlas)).render(_camera(), pose)
    both = np.isfinite(da) & np.isfinite(db)
    assert both.mean() > 0.95
    assert np.abs(a[both].astype(int) - b[both]).mean() < 4
    # the image is not upside down: rows agree better with their own than with the flipped rendering
    assert np.abs(a.astype(int) - b).mean() < np.abs(a[::-1].astype(int) - b).mean() / 4


def test_occluded_texels_take_the_vertex_colours():
    """A blue wall behind a white board that the view sees in its middle: the wall's texels behind the
    board are green (its vertex colours), not the board's white."""
    back_V = np.array([[-4, -3, 6], [4, -3, 6], [4, 3, 6], [-4, 3, 6.0]])
    board_V = np.array([[-0.5, -0.5, 2], [0.5, -0.5, 2], [0.5, 0.5, 2], [-0.5, 0.5, 2.0]])
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    V = np.concatenate([back_V, board_V])
    F = np.concatenate([quad, quad + 4])
    C = np.concatenate([np.tile([0.0, 1.0, 0.0], (4, 1)), np.ones((4, 3))])
    photo = np.zeros((H, W, 3), np.uint8)
    photo[..., 2] = 230  # below SATURATED: a clipped pixel colours nothing
    x0, x1 = int(W / 2 - FOCAL * 0.25), int(W / 2 + FOCAL * 0.25)
    y0, y1 = int(H / 2 - FOCAL * 0.25), int(H / 2 + FOCAL * 0.25)
    photo[y0:y1, x0:x1] = 230  # the board, 1 m wide at 2 m
    atlas, uv, rep = bake(
        V, F, C, [("photo", _camera(), IDENTITY)], lambda name: photo, TextureConf(texel_m=0.05, texture_visibility_stride=1)
    )
    assert rep["texels_occluded"] > 0
    wall_only = RaycastRenderer(back_V, quad, C[:4], texture=(uv[:2], atlas)).render(_camera(), IDENTITY)[0]
    centre = wall_only[H // 2 - 3 : H // 2 + 3, W // 2 - 3 : W // 2 + 3].reshape(-1, 3).astype(int)
    outer = wall_only[H // 2 - 3 : H // 2 + 3, 25:35].reshape(-1, 3).astype(int)  # left of the board, on the wall
    assert (centre[:, 1] > 200).all() and (centre[:, 0] < 60).all()  # green: the vertex colours
    assert (outer[:, 2] > 200).all() and (outer[:, 1] < 60).all()  # blue: the photo


def test_the_atlas_holds_every_square_once():
    sizes = np.random.default_rng(2).integers(2, 30, 500)
    origin, width, height = pack(sizes, 4096)
    assert width <= 4096 and height <= width
    cover = np.zeros((height, width), np.int64)
    for (x, y), s in zip(origin, sizes):
        cover[y : y + s, x : x + s] += 1
    assert cover.max() == 1 and cover.sum() == int((sizes**2).sum())
    assert pack(sizes, 16) is None


def _written(tmp_path):
    V, F = _grid_plane(4.0, n=2)
    C = np.random.default_rng(3).random((len(V), 3))
    uv = np.random.default_rng(4).random((len(F), 3, 2)).astype(np.float32)
    atlas = np.random.default_rng(5).integers(0, 256, (8, 16, 3), dtype=np.uint8)
    write_textured_mesh(tmp_path / "textured.ply", tmp_path / "texture.png", V, F, C, uv, atlas)
    return V, F, C, uv, atlas


def test_the_textured_mesh_reads_back_and_open3d_reads_its_geometry(tmp_path):
    import open3d as o3d

    V, F, C, uv, atlas = _written(tmp_path)
    V2, F2, C2, uv2, atlas2 = read_textured_mesh(tmp_path / "textured.ply")
    np.testing.assert_allclose(V2, V, atol=1e-6)
    np.testing.assert_array_equal(F2, F)
    np.testing.assert_allclose(C2, C, atol=1 / 255)
    np.testing.assert_array_equal(uv2, uv)
    np.testing.assert_array_equal(atlas2, atlas)
    m = o3d.io.read_triangle_mesh(str(tmp_path / "textured.ply"))
    np.testing.assert_array_equal(np.asarray(m.triangles), F)
    np.testing.assert_allclose(np.asarray(m.vertices), V, atol=1e-6)
    # the renderers take it by its header
    assert make_renderer("raycast", tmp_path / "textured.ply").texture is not None


@pytest.mark.parametrize("damage", ["truncate", "no_texture", "header"])
def test_a_broken_textured_mesh_is_an_input_error_naming_the_file(tmp_path, damage):
    _written(tmp_path)
    p = tmp_path / "textured.ply"
    if damage == "truncate":
        p.write_bytes(p.read_bytes()[:-10])
    elif damage == "no_texture":
        (tmp_path / "texture.png").unlink()
    else:
        p.write_bytes(p.read_bytes().replace(b"property float z", b"property double z"))
    with pytest.raises(InputError) as e:
        read_textured_mesh(p)
    assert str(tmp_path) in str(e.value)


def test_views_of_different_exposure_meet_without_a_step():
    """Two views of one grey wall, the second exposed at 0.6 × the first: each colours the part nearer
    to it, and the exposure gains, solved from the faces both see, make the parts agree."""
    rng = np.random.default_rng(6)
    V, F = _grid_plane(4.0, half=3.0)
    C = np.full((len(V), 3), 120 / 255)
    bright = np.clip(150 + rng.normal(0, 15, (H, W, 3)), 0, 255).astype(np.uint8)
    dark = (bright * 0.6).astype(np.uint8)
    left = Pose(np.array([1.0, 0, 0, 0]), np.array([1.5, 0, 0]))  # camera centre at x = −1.5
    # at x = 1.5 and 1 m nearer: it sees the wall larger, so it colours what it sees (x > −0.9 m)
    right = Pose(np.array([1.0, 0, 0, 0]), np.array([-1.5, 0, -1.0]))
    photos = {"left": bright, "right": dark}
    views = [("left", _camera(), left), ("right", _camera(), right)]
    atlas, uv, rep = bake(V, F, C, views, photos.__getitem__, TextureConf(texel_m=0.02, texture_visibility_stride=1))
    assert set(rep["exposure_gains"]) == {"left", "right"}
    ratio = np.array(rep["exposure_gains"]["right"]) / rep["exposure_gains"]["left"]
    np.testing.assert_allclose(ratio, 1 / 0.6, rtol=0.03)
    img = RaycastRenderer(V, F, C, texture=(uv, atlas)).render(_camera(), IDENTITY)[0].astype(float)
    a, b = img[:, 15:50].mean(), img[:, 70:-15].mean()  # x < −0.9 m from the left view, x > −0.4 m from the right
    assert abs(a - b) < 0.03 * a, (a, b)


def test_exposure_gains_solve_a_known_set_of_exposures():
    """Faces of known colours seen by overlapping views whose photos are scaled by known exposures
    (and a few faces seen wrongly): the gains undo the exposures up to one common factor."""
    rng = np.random.default_rng(7)
    n_faces, n_views = 3000, 6
    colour = rng.uniform(40, 200, (n_faces, 3))
    exposure = np.array([1.0, 0.7, 1.3, 0.9, 1.6, 0.8])
    samples = []
    for v in range(n_views):
        faces = np.arange(v * 400, v * 400 + 900) % n_faces  # each view overlaps the next
        m = colour[faces] * exposure[v] * rng.normal(1, 0.02, (len(faces), 3))
        m[:20] = rng.uniform(10, 250, (20, 3))  # seen wrongly (an occluder, a reflection)
        samples.append((v, faces, m.astype(np.float32)))
    gains = exposure_gains(samples, n_views + 1)  # the last view has no samples
    product = gains[:n_views] * exposure[:, None]  # = the common factor for every view
    np.testing.assert_allclose(product / product.mean(0), 1, atol=0.02)
    np.testing.assert_array_equal(gains[n_views], 1.0)


@pytest.mark.parametrize("backend", ["raycast", "pyrender"])
def test_faces_without_texture_coordinates_take_their_vertex_colours(backend):
    """A mesh of textured and untextured faces (NaN coordinates: a coarse tile among textured ones,
    refpose.render.tiles): the left half of the plane shows the atlas's colour, the right half the
    vertex colour."""
    from refpose.render import BACKENDS

    V, F = _grid_plane(4.0)
    C = np.tile([[0.0, 0.0, 1.0]], (len(V), 1))  # blue vertices
    atlas = np.zeros((8, 8, 3), np.uint8)
    atlas[:] = (255, 0, 0)  # a red atlas
    uv = np.full((len(F), 3, 2), 0.5, np.float32)
    right = V[F].mean(1)[:, 0] > 0
    uv[right] = np.nan
    r = BACKENDS[backend](V, F, C, texture=(uv, atlas))
    try:
        rgb, depth = r.render(_camera(), IDENTITY)
    finally:
        if hasattr(r, "close"):
            r.close()
    assert np.isfinite(depth[:, 20:140]).all()
    assert (rgb[:, 20:70] == (255, 0, 0)).all() and (rgb[:, 90:140] == (0, 0, 255)).all()


def test_a_face_goes_to_the_view_with_most_pixels_times_its_weight():
    """Two views of a plane: A 4 m away sees each face with 4× the pixels of B, 8 m away and to the side.
    Alike, A colours what both see; with B weighted 10× above A, B does, and A keeps what only A sees."""
    from refpose.mvs.texture import face_views

    V, F = _grid_plane(4.0, half=6.0, n=24)
    A, B = IDENTITY, Pose(np.array([1.0, 0, 0, 0]), np.array([-5.0, 0.0, 4.0]))
    cam = _camera()
    cen = V[F].mean(1)

    def sees(pose):  # the face's centre inside the view, a pixel's margin
        c = cen - pose.center
        return (np.abs(c[:, 0] / c[:, 2] * FOCAL) < W / 2 - 1) & (np.abs(c[:, 1] / c[:, 2] * FOCAL) < H / 2 - 1)

    def touches(pose):  # any vertex of the face within two pixels of the view
        c = V[F] - pose.center
        u, v = c[..., 0] / c[..., 2] * FOCAL, c[..., 1] / c[..., 2] * FOCAL
        return ((np.abs(u) < W / 2 + 2) & (np.abs(v) < H / 2 + 2)).any(1)

    both, only_a = sees(A) & sees(B), sees(A) & ~touches(B)
    assert both.sum() > 20 and only_a.sum() > 20
    alike = face_views(V, F, [(cam, A), (cam, B)], 1)
    assert (alike.best[both] == 0).all() and (alike.best[only_a] == 0).all()
    weighted = face_views(V, F, [(cam, A), (cam, B)], 1, weights=[0.1, 1.0])
    assert (weighted.best[both] == 1).all() and (weighted.best[only_a] == 0).all()
    # the count is the chosen view's pixels, unweighted: B's alone where B wins, A's (weight 0.1) where only A sees
    count_b = face_views(V, F, [(cam, B)], 1).count[:, 0]
    count_w, count = weighted.count[:, 0], alike.count[:, 0]
    assert (count_w[both] == count_b[both]).all() and (count_w[only_a] == count[only_a]).all()
    # the two best views, best first, with their scores; a face only A sees has no second view
    two = face_views(V, F, [(cam, A), (cam, B)], 1, weights=[0.1, 1.0], k=2)
    assert (two.view[both] == [1, 0]).all() and (two.view[only_a] == [0, -1]).all()
    assert np.allclose(two.score[both, 0], count_b[both]) and np.allclose(two.score[both, 1], 0.1 * count[both])
    assert (two.count[only_a, 1] == 0).all() and (two.score[:, 0] >= two.score[:, 1]).all()
    with pytest.raises(ValueError, match="one weight > 0 per view"):
        face_views(V, F, [(cam, A), (cam, B)], 1, weights=[0.0, 1.0])
    # the ray casting on the job's threads (rule mesh_texture passes its `threads`): the same views
    one = face_views(V, F, [(cam, A), (cam, B)], 1, weights=[0.1, 1.0], k=2, threads=1)
    assert np.array_equal(one.view, two.view) and np.array_equal(one.count, two.count)


def test_blended_texels_are_the_score_weighted_mean_of_the_best_views():
    """Two photos at one pose, one reddish and one bluish, weights 3 and 1 (their channels at 0 leave the
    exposure gains at 1): alone, the better view colours the plane; blended, each texel is (3 A + B) / 4."""
    V, F = _grid_plane(4.0)
    C = np.full((len(V), 3), 0.5)
    a = np.zeros((H, W, 3), np.uint8)
    a[..., 0], a[..., 2] = 200, 40
    b = a[..., ::-1].copy()  # (40, 0, 200)
    photos = {"a": a, "b": b}
    views = [("a", _camera(), IDENTITY), ("b", _camera(), IDENTITY)]
    inner = (slice(10, -10), slice(10, -10))
    for k, want in ((1, (200, 0, 40)), (2, (160, 0, 80))):
        conf = TextureConf(texel_m=0.02, texture_visibility_stride=1, texture_blend_views=k)
        atlas, uv, rep = bake(V, F, C, views, photos.get, conf, weights=[3.0, 1.0])
        assert rep["blend_views"] == k and rep["exposure_gain_range"] == [1.0, 1.0]
        rgb = RaycastRenderer(V, F, C, texture=(uv, atlas)).render(_camera(), IDENTITY)[0]
        assert (np.abs(rgb[inner].astype(int) - want) <= 1).all(), (
            k,
            rgb[inner].reshape(-1, 3).min(0),
            rgb[inner].reshape(-1, 3).max(0),
        )


def test_a_texel_hidden_from_the_best_view_takes_the_second_views_colour():
    """The wall and board of the occlusion test, seen also by a view 1.5 m to the right, whose photo is
    red and weighted half as much: the wall behind the board in the first view takes the second view's
    red, not the vertex colours' green, once two views are blended; where both see the wall, both
    colours mix."""
    back_V = np.array([[-4, -3, 6], [4, -3, 6], [4, 3, 6], [-4, 3, 6.0]])
    board_V = np.array([[-0.5, -0.5, 2], [0.5, -0.5, 2], [0.5, 0.5, 2], [-0.5, 0.5, 2.0]])
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    V, F = np.concatenate([back_V, board_V]), np.concatenate([quad, quad + 4])
    C = np.concatenate([np.tile([0.0, 1.0, 0.0], (4, 1)), np.ones((4, 3))])
    blue = np.zeros((H, W, 3), np.uint8)
    blue[..., 2] = 230
    x0, x1 = int(W / 2 - FOCAL * 0.25), int(W / 2 + FOCAL * 0.25)
    y0, y1 = int(H / 2 - FOCAL * 0.25), int(H / 2 + FOCAL * 0.25)
    blue[y0:y1, x0:x1] = 230
    red = np.zeros((H, W, 3), np.uint8)
    red[..., 0] = 230
    right = Pose(np.array([1.0, 0, 0, 0]), np.array([-1.5, 0.0, 0.0]))  # centre at x = 1.5 m
    views = [("front", _camera(), IDENTITY), ("right", _camera(), right)]
    photos = {"front": blue, "right": red}
    seen = {}
    for k in (1, 2):
        conf = TextureConf(texel_m=0.05, texture_visibility_stride=1, texture_blend_views=k)
        atlas, uv, rep = bake(V, F, C, views, photos.get, conf, weights=[1.0, 0.5])  # the front view is the best
        wall = RaycastRenderer(back_V, quad, C[:4], texture=(uv[:2], atlas)).render(_camera(), IDENTITY)[0]
        seen[k] = (wall[H // 2 - 3 : H // 2 + 3, W // 2 - 3 : W // 2 + 3].reshape(-1, 3).astype(int), rep["texels_occluded"])
        outer = wall[H // 2 - 3 : H // 2 + 3, 125:135].reshape(-1, 3).astype(int)  # right of the board: both views see it
        if k == 2:
            assert (outer[:, 0] > 40).all() and (outer[:, 2] > 100).all() and (outer[:, 1] < 10).all()
    centre_1, occluded_1 = seen[1]
    centre_2, occluded_2 = seen[2]
    assert (centre_1[:, 1] > 200).all() and (centre_1[:, 0] < 60).all()  # green: the vertex colours
    assert (centre_2[:, 0] > 200).all() and (centre_2[:, 1] < 20).all() and (centre_2[:, 2] < 20).all()  # the right view's red
    assert occluded_1 > 50 and occluded_2 < occluded_1 / 10, (occluded_1, occluded_2)


def test_a_view_with_fewer_observations_gets_a_larger_pose_sigma_and_a_smaller_weight():
    """First order, with the points held fixed: the centre's σ grows as 1/√n with the observations
    (200 against 20: √10 = 3.2); an image with 3 observations has none."""
    from refpose.cameras import make_camera
    from refpose.mvs.texture import MIN_VIEW_WEIGHT, view_pose_sigmas, view_weights

    rng = np.random.default_rng(1)
    X = np.stack([rng.uniform(-3, 3, 200), rng.uniform(-2, 2, 200), rng.uniform(8, 12, 200)], 1)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(make_camera("PINHOLE", 800, 600, [600, 600, 400, 300], camera_id=1))
    counts = {"many": 200, "few": 20, "none": 3}
    for i, (name, n) in enumerate(counts.items(), 1):
        uv = X[:n, :2] / X[:n, 2:] * 600 + [400, 300] + rng.normal(0, 0.5, (n, 2))
        pts = pycolmap.Point2DList([pycolmap.Point2D(p) for p in uv])
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, points2D=pts, camera_id=1, image_id=i), IDENTITY.to_rigid3d())
    for j in range(200):
        els = [pycolmap.TrackElement(i, j) for i, (name, n) in enumerate(counts.items(), 1) if j < n]
        rec.add_point3D(X[j], pycolmap.Track(els), np.zeros(3, np.uint8))
    s = view_pose_sigmas(rec, list(counts))
    assert 2.0 < s["few"] / s["many"] < 5.0, s
    # against Gauss–Newton by hand: at the identity pose the centre is −t, and ∂u/∂(ω, t) = P·[−[X]×, I]
    for name in ("many", "few"):
        n = counts[name]
        J, r = [], []
        for j in range(n):
            x, y, z = X[j]
            P = 600.0 / z * np.array([[1.0, 0, -x / z], [0, 1.0, -y / z]])
            skew = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
            J.append(np.hstack([-P @ skew, P]))
            r.append(rec.images[list(counts).index(name) + 1].points2D[j].xy - (X[j, :2] / z * 600 + [400, 300]))
        J, r = np.vstack(J), np.concatenate(r)
        sigma_px2 = np.sum(r**2) / (2 * n - 6)
        expected = np.sqrt(np.trace(np.linalg.inv(J.T @ J)[3:, 3:]) * sigma_px2)
        # pycolmap's refinement weighs the residuals (Cauchy loss, 1 px), and 200 draws give the spread
        assert abs(s[name] / expected - 1) < 0.3, (name, s[name], expected)
    assert s["none"] == np.inf
    w = view_weights([s["many"], s["few"], s["none"]], s["many"])
    assert w[0] == 0.5 and w[1] < 0.2 and w[2] == MIN_VIEW_WEIGHT
    assert (view_weights([s["many"], s["none"]], 0.0) == 1).all()
    assert view_weights([float("nan")], 0.005)[0] == MIN_VIEW_WEIGHT  # no estimate
    assert view_pose_sigmas(rec, ["few"])["few"] == s["few"]  # each image draws alone: the same σ in any company
