"""Reading and writing the dataset's text files, with errors naming file, line and problem.

Formats (``#`` starts a comment, blank lines are ignored, fields are separated by whitespace):

* pose files: ``name qw qx qy qz tx ty tz`` (COLMAP ``cam_from_world``);
* queries with intrinsics / camera lists: ``name MODEL width height params…``;
* pair lists: ``night_query day_image``;
* image lists: ``name``;
* scale references: ``name x y z`` (camera centres, metres).

Every writer is atomic: it writes a temporary file beside the target and renames it into place.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

from .errors import InputError
from .poses import Pose

# --- atomic output -------------------------------------------------------------------------


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it to ``path``, on error delete it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + "".join(path.suffixes[-1:]), dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        if tmp.exists():  # mkstemp made it private (0600): give it the mode any new file gets (umask)
            os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def copy_file(src: str | Path, dst: str | Path) -> None:
    """Copy ``src`` to ``dst`` whole or not at all (:func:`atomic_path`): a batch's outputs copied to
    their per-query files (the copy rules of the batches: refine_query, refine_compare, sensitivity_cell and
    scripts/batch_copy.py's)."""
    import shutil

    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a new empty folder beside ``path``; on success it replaces ``path`` (a folder output, whole
    or not at all), on error it is deleted."""
    import shutil

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp made it private (0700)
        if path.is_dir():
            shutil.rmtree(path)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", **kwargs):
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as f:
            yield f


def write_text(path: str | Path, text: str) -> None:
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(text)


def write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def write_json(path: str | Path, obj) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def read_json(path: str | Path):
    return json.loads(Path(path).read_text(encoding="utf-8"))


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# --- generic record reader -----------------------------------------------------------------


def records(path: str | Path) -> Iterator[tuple[int, list[str]]]:
    """(line number, fields) of every non-empty, non-comment line."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found" if not path.exists() else "not a regular file", path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark (Windows editors) is no field
    except UnicodeDecodeError as e:
        raise InputError(f"not a UTF-8 text file ({e.reason} at byte {e.start})", path) from None
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if line:
            yield lineno, line.split()


def _floats(fields: list[str], path, lineno, what: str) -> list[float]:
    out = []
    for f in fields:
        try:
            v = float(f)
        except ValueError:
            raise InputError(f"{what}: {f!r} is not a number", path, lineno) from None
        if not np.isfinite(v):
            raise InputError(f"{what}: {f!r} is not finite", path, lineno)
        out.append(v)
    return out


def _check_name(name: str, path, lineno) -> None:
    if name.startswith("/") or "\\" in name or ".." in Path(name).parts:
        raise InputError(f"image name {name!r} must be a relative path inside images/ using '/'", path, lineno)


def named_records(path, n_fields: int, layout: str, at_least: bool = False):
    """(line number, name, other fields) of a file whose lines start with a unique image name;
    checks the field count against ``layout`` (e.g. ``'name qw qx qy qz tx ty tz'``)."""
    seen = {}
    for lineno, f in records(path):
        if len(f) < n_fields if at_least else len(f) != n_fields:
            raise InputError(
                f"expected {'at least ' if at_least else ''}{n_fields} fields '{layout}', got {len(f)}", path, lineno
            )
        _check_name(f[0], path, lineno)
        if f[0] in seen:
            raise InputError(f"duplicate image name {f[0]!r} (first on line {seen[f[0]]})", path, lineno)
        seen[f[0]] = lineno
        yield lineno, f[0], f[1:]


# --- pose files ----------------------------------------------------------------------------


def pose_records(path: str | Path) -> Iterator[tuple[int, str, Pose]]:
    """(line number, name, Pose) of every ``name qw qx qy qz tx ty tz`` line, in file order; InputError
    naming file and line for a wrong field count, a duplicate name, a non-number, NaN / inf or a
    quaternion that is not of unit norm."""
    for lineno, name, f in named_records(path, 8, "name qw qx qy qz tx ty tz"):
        v = _floats(f, path, lineno, "pose")
        q = np.array(v[:4])
        if abs(np.linalg.norm(q) - 1.0) > 1e-3:
            raise InputError(
                f"quaternion ({', '.join(f[:4])}) is not a unit quaternion (norm {np.linalg.norm(q):.6g})", path, lineno
            )
        yield lineno, name, Pose(q, np.array(v[4:]))


def read_poses(path: str | Path) -> dict[str, Pose]:
    """``name qw qx qy qz tx ty tz`` lines -> {name: Pose}, in file order."""
    return {name: pose for _, name, pose in pose_records(path)}


def format_pose(name: str, pose: Pose) -> str:
    vals = list(pose.q) + list(pose.t)
    return name + " " + " ".join(repr(float(v)) for v in vals)


def write_poses(path: str | Path, poses: dict[str, Pose], header: str | None = None) -> None:
    lines = []
    if header:
        lines += ["# " + h for h in header.splitlines()]
    lines += [format_pose(n, p) for n, p in poses.items()]
    write_text(path, "\n".join(lines) + "\n")


# --- cameras / queries with intrinsics -----------------------------------------------------


_MODEL_NAME = re.compile(r"[A-Z][A-Z0-9_]*")  # the form of COLMAP's camera model names


def read_camera_records(path: str | Path) -> dict[str, dict]:
    """``name MODEL width height params…`` -> {name: {"model", "width", "height", "params"}}, in file
    order, checked for form (field count, integer size, finite numbers) but not against pycolmap's
    camera models: what the workflow reads while it builds its DAG (no pycolmap import there)."""
    out = {}
    for lineno, name, f in named_records(path, 5, "name MODEL width height params…", at_least=True):
        if not _MODEL_NAME.fullmatch(f[0]):  # e.g. the rest of a name with a space: not "the size is wrong"
            raise InputError(
                f"{f[0]!r} is not a camera model name (the line is 'name MODEL width height params…'; "
                "an image name cannot contain spaces)",
                path,
                lineno,
            )
        try:
            w, h = int(f[1]), int(f[2])
        except ValueError:
            raise InputError(f"image size {f[1]!r} x {f[2]!r} is not two integers", path, lineno) from None
        out[name] = {
            "model": f[0],
            "width": w,
            "height": h,
            "params": _floats(f[3:], path, lineno, "camera parameters"),
            "line": lineno,
        }
    return out


def camera_from_record(rec: dict, path=None):
    """The pycolmap camera of a :func:`read_camera_records` record; InputError naming file and line."""
    from .cameras import make_camera

    try:
        return make_camera(rec["model"], rec["width"], rec["height"], rec["params"])
    except ValueError as e:
        raise InputError(str(e), path, rec.get("line")) from None


def cameras_from_records(records: dict | None, path=None) -> dict:
    """{name: pycolmap.Camera} of :func:`read_camera_records` records (e.g. handed to a job as params)."""
    cams = {}
    for name, rec in (records or {}).items():
        try:
            cams[name] = camera_from_record(rec)
        except InputError as e:
            raise InputError(f"image {name!r}: {e.problem}", path, rec.get("line")) from None
    return cams


def read_cameras(path: str | Path) -> dict:
    """``name MODEL width height params…`` -> {name: pycolmap.Camera}, in file order."""
    return cameras_from_records(read_camera_records(path), path)


read_queries_with_intrinsics = read_cameras


def write_cameras(path: str | Path, cams: dict, header: str | None = None) -> None:
    from .cameras import camera_to_line

    lines = ["# " + h for h in header.splitlines()] if header else []
    lines += [f"{n} {camera_to_line(c)}" for n, c in cams.items()]
    write_text(path, "\n".join(lines) + "\n")


write_queries_with_intrinsics = write_cameras


# --- pairs, image lists, scale references --------------------------------------------------


def read_pairs(path: str | Path) -> list[tuple[str, str]]:
    """``night_query day_image`` lines -> list of pairs (a query may appear once)."""
    pairs = []
    for lineno, name, f in named_records(path, 2, "night_query day_image"):
        _check_name(f[0], path, lineno)
        pairs.append((name, f[0]))
    return pairs


def write_pairs(path: str | Path, pairs, header: str | None = None) -> None:
    lines = ["# " + h for h in header.splitlines()] if header else []
    lines += [f"{a} {b}" for a, b in pairs]
    write_text(path, "\n".join(lines) + "\n")


def read_image_list(path: str | Path) -> list[str]:
    return [name for _, name, _ in named_records(path, 1, "name (no spaces)")]


def write_image_list(path: str | Path, names, header: str | None = None) -> None:
    lines = ["# " + h for h in header.splitlines()] if header else []
    write_text(path, "\n".join(lines + list(names)) + "\n")


def read_scale_reference(path: str | Path) -> dict[str, np.ndarray]:
    return {
        name: np.array(_floats(f, path, lineno, "camera centre"))
        for lineno, name, f in named_records(path, 4, "image_name x y z")
    }


def write_scale_reference(path: str | Path, centers: dict, header: str | None = None) -> None:
    lines = ["# " + h for h in header.splitlines()] if header else []
    lines += [f"{n} " + " ".join(repr(float(v)) for v in np.asarray(c)) for n, c in centers.items()]
    write_text(path, "\n".join(lines) + "\n")


# --- images --------------------------------------------------------------------------------


def check_images_exist(images_dir: str | Path, list_path: str | Path, column: int = 0) -> list[str]:
    """Check that every name in column ``column`` of ``list_path`` is a readable file under
    ``images_dir``; return the names. Raises InputError naming the list's line and the image."""
    images_dir = Path(images_dir)
    names = []
    for lineno, f in records(list_path):
        if column >= len(f):
            raise InputError(f"expected at least {column + 1} fields", list_path, lineno)
        name = f[column]
        p = images_dir / name
        if not p.is_file():
            raise InputError(f"image {name!r} not found at {p}", list_path, lineno)
        names.append(name)
    return names


def image_header_size(path: str | Path) -> tuple[int, int]:
    """(width, height) of an image from its header (no decoding); InputError when it is no image."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return im.size
    except (UnidentifiedImageError, OSError) as e:
        raise InputError(f"not a readable image ({e})", path) from None


def check_image_file(path: str | Path) -> tuple[int, int]:
    """(width, height) of an image file from its header, after checking that the whole file decodes;
    InputError naming the problem otherwise. Cheap: a JPEG is decoded at 1/8 scale (PIL's draft mode),
    which still reads every byte of its data. Measured on a JPEG cut in half, or short of its last 2
    bytes: PIL's ``verify()`` and OpenCV's ``imread`` both accept it (OpenCV fills the rest with grey);
    PIL's ``load()`` refuses it ("image file is truncated")."""
    from PIL import Image, ImageFile, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise InputError("image not found", path)
    if path.stat().st_size == 0:
        raise InputError("image file is empty (0 bytes)", path)
    if ImageFile.LOAD_TRUNCATED_IMAGES:  # a global that another library may have set: it would hide truncation
        raise RuntimeError("PIL.ImageFile.LOAD_TRUNCATED_IMAGES is set: truncated images cannot be detected")
    try:
        with Image.open(path) as im:
            size = im.size
            im.draft("RGB", (max(1, size[0] // 8), max(1, size[1] // 8)))
            im.load()
    except UnidentifiedImageError:
        raise InputError("not an image file (unknown format)", path) from None
    except (OSError, SyntaxError, ValueError) as e:
        raise InputError(f"image is truncated or corrupt ({e})", path) from None
    return size


def read_image(path: str | Path, grayscale: bool = False) -> np.ndarray:
    """Read an image as RGB uint8 (or grayscale); InputError when missing or unreadable."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError("image not found", path)
    data = np.fromfile(str(path), dtype=np.uint8)
    if data.size == 0:
        raise InputError("image file is empty (0 bytes)", path)
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE if grayscale else cv2.IMREAD_COLOR)
    if img is None:
        raise InputError("image could not be decoded (corrupt or not an image)", path)
    return img if grayscale else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


# --- meshes --------------------------------------------------------------------------------


def ply_element_counts(path: str | Path) -> dict[str, int]:
    """{element: count} that a PLY file's header declares (``vertex``, ``face``, ...); InputError when
    the file does not start with a PLY header."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise InputError("not a PLY file (no 'ply ... end_header' header)", path)
    counts = {}
    for line in head[:end].decode("ascii", "replace").splitlines():
        f = line.split()
        if len(f) == 3 and f[0] == "element":
            try:
                counts[f[1]] = int(f[2])
            except ValueError:
                raise InputError(f"PLY header line {line.strip()!r}: the count is not an integer", path) from None
    return counts


def read_mesh(path: str | Path):
    """The Open3D triangle mesh of a PLY file, checked to be whole: InputError when it is missing, is no
    PLY file, holds fewer vertices or faces than its header declares (Open3D returns what it could
    read of a truncated file, with a warning only), has a vertex with a non-finite coordinate or a face
    that names a vertex the file does not hold (Open3D reads both without a word; the renderers would
    drop or misdraw those faces)."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise InputError("mesh not found" if not path.exists() else "not a regular file", path)
    declared = ply_element_counts(path)
    mesh = o3d.io.read_triangle_mesh(str(path))
    for element, plural, n in (("vertex", "vertices", len(mesh.vertices)), ("face", "faces", len(mesh.triangles))):
        if declared.get(element, 0) != n:
            raise InputError(
                f"truncated or corrupt: its header declares {declared.get(element, 0)} {plural}, {n} could be read", path
            )
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    bad = np.flatnonzero(~np.isfinite(V).all(axis=1))
    if len(bad):
        raise InputError(
            f"{len(bad)} of {len(V)} vertices have a non-finite coordinate (first: vertex {bad[0]}, {V[bad[0]].tolist()})", path
        )
    bad = np.flatnonzero(((F < 0) | (F >= len(V))).any(axis=1))
    if len(bad):
        raise InputError(
            f"{len(bad)} of {len(F)} faces name a vertex that does not exist (first: face {bad[0]}, vertices "
            f"{F[bad[0]].tolist()}; the mesh has {len(V)} vertices)",
            path,
        )
    return mesh


def o3d_mesh(V, F, C):
    """The Open3D triangle mesh of vertices ``V``, faces ``F`` and vertex colours ``C`` (0..1)."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F))
    m.vertex_colors = o3d.utility.Vector3dVector(C)
    return m


def write_mesh(path: str | Path, V, F, C) -> None:
    """A binary PLY of the vertex-coloured mesh (V, F, C), written atomically (:func:`atomic_path`)."""
    import open3d as o3d

    with atomic_path(path) as tmp:  # tmp ends in .ply: Open3D's format
        if not o3d.io.write_triangle_mesh(str(tmp), o3d_mesh(V, F, C), write_ascii=False, compressed=False):
            raise OSError(f"could not write {path}")


def write_image(path: str | Path, rgb: np.ndarray, quality: int = 95) -> None:
    """Write an RGB (or grayscale) uint8 image atomically; format from the suffix."""
    import cv2

    path = Path(path)
    img = rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if path.suffix.lower() in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(path.suffix, img, params)
    if not ok:
        raise RuntimeError(f"could not encode image {path}")
    write_bytes(path, buf.tobytes())
