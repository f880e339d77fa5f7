"""Which model images a night query is matched against (the paper's Sect. 5.3): its day photo and the
``k`` model images that share the most 3D points with that photo; for a query whose day photo is not in
the model, the ``k`` model images that observe the most model points inside the view of its initial pose.

Ties are broken by image name, so the choice does not depend on the order of the model's files."""

from __future__ import annotations

from collections import Counter

import numpy as np


def _ranked(counts: Counter, rec, k: int) -> list[str]:
    """The names of the ``k`` image ids with the highest counts (ties: by name); zero counts never."""
    names = [(-c, rec.images[i].name) for i, c in counts.items() if c > 0]
    return [n for _, n in sorted(names)[:k]]


def _allowed_ids(rec, allowed) -> set[int]:
    return {i for i, im in rec.images.items() if im.has_pose and (allowed is None or im.name in allowed)}


def covisible(rec, name: str, k: int, allowed=None) -> list[str]:
    """The ``k`` registered images of ``rec`` (among the names ``allowed``; None: all) that share the most
    3D points with image ``name`` (each shared point counted once per image), best first."""
    im = rec.find_image_with_name(name)
    if im is None or not im.has_pose:
        raise ValueError(f"image {name!r} is not registered in the model")
    ids = _allowed_ids(rec, allowed) - {im.image_id}
    counts: Counter = Counter()
    for p in im.points2D:
        if p.has_point3D():
            counts.update({e.image_id for e in rec.points3D[p.point3D_id].track.elements} & ids)
    return _ranked(counts, rec, k)


def in_view(rec, camera, pose, k: int, allowed=None, min_depth: float = 0.1) -> tuple[list[str], int]:
    """The ``k`` registered images (among ``allowed``) that observe the most 3D points of ``rec`` lying in
    the view of ``camera`` at ``pose`` (in front by more than ``min_depth`` and projecting into the image;
    no occlusion test: the sparse model has no surfaces), and the number of points in view."""
    ids = list(rec.points3D)
    if not ids:
        return [], 0
    X = np.array([rec.points3D[i].xyz for i in ids], np.float64)
    Xc = pose.transform(X)
    front = Xc[:, 2] > min_depth
    inside = np.zeros(len(ids), bool)
    if front.any():
        uv = np.asarray(camera.img_from_cam(Xc[front]))
        ok = (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] < camera.height)
        inside[np.flatnonzero(front)[ok]] = True
    allowed_ids = _allowed_ids(rec, allowed)
    counts: Counter = Counter()
    for j in np.flatnonzero(inside):
        counts.update({e.image_id for e in rec.points3D[ids[j]].track.elements} & allowed_ids)
    return _ranked(counts, rec, k), int(inside.sum())


def candidates(rec, day: str | None, camera, pose, k: int, allowed=None) -> tuple[list[str], str]:
    """(model images to match, how they were chosen): the day photo first when it is registered in
    ``rec`` (and allowed), then its ``k`` most covisible images; otherwise the ``k`` images seeing most
    points in the view of ``pose`` (None: no images)."""
    im = rec.find_image_with_name(day) if day else None
    if im is not None and im.has_pose and (allowed is None or day in allowed):
        return [day, *covisible(rec, day, k, allowed)], f"day photo {day} and the {k} images sharing most 3D points with it"
    why = f"day photo {day} is not in the model" if day else "no day photo"
    if pose is None:
        return [], f"{why} and no initial pose"
    names, n = in_view(rec, camera, pose, k, allowed)
    return names, f"{why}: the {k} images observing most of the {n} model points in the view of the initial pose"
