"""The dataset input layout of DESIGN.md: locate, read and check ``data/<ds>/``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from . import io
from .errors import InputError

LISTS = ("db_images.txt", "db_intrinsics.txt", "extra_day_images.txt", "sequences.txt",
         "queries_with_intrinsics.txt", "day_night_pairs.txt", "initial_poses.txt", "scale_reference.txt")


@dataclass
class Dataset:
    root: Path
    db: list = field(default_factory=list)
    db_cameras: dict = field(default_factory=dict)
    extra: list = field(default_factory=list)
    sequences: list = field(default_factory=list)
    queries: dict = field(default_factory=dict)
    pairs: list = field(default_factory=list)
    initial: dict = field(default_factory=dict)
    scale_reference: dict = field(default_factory=dict)
    has_base_model: bool = False

    @property
    def images(self) -> Path:
        return self.root / "images"

    def summary(self) -> dict:
        return {
            "root": str(self.root),
            "db_images": len(self.db),
            "db_intrinsics": len(self.db_cameras),
            "extra_day_images": len(self.extra),
            "sequence_frames": len(self.sequences),
            "queries": len(self.queries),
            "day_night_pairs": len(self.pairs),
            "initial_poses": len(self.initial),
            "scale_reference": len(self.scale_reference),
            "base_model": self.has_base_model,
            "queries_without_initialisation": sorted(set(self.queries) - set(self.initial) - {q for q, _ in self.pairs}),
        }


def load_dataset(root: str | Path, check_images: bool = True) -> Dataset:
    """Read every input file that is present; raise InputError (file, line, problem) on the first
    problem: malformed lines, unknown camera models, duplicates, names that refer to nothing,
    and (with ``check_images``) listed images missing under ``images/``."""
    root = Path(root)
    if not root.is_dir():
        raise InputError("dataset folder not found", root)
    ds = Dataset(root)
    if not ds.images.is_dir():
        raise InputError("required folder images/ is missing", root)
    ds.has_base_model = (root / "base_model").is_dir()
    p = root / "db_images.txt"
    if p.exists():
        ds.db = io.read_image_list(p)
    elif not ds.has_base_model:
        raise InputError("neither db_images.txt nor base_model/ is present; one of them is required", root)
    opt = lambda name, reader, default: reader(root / name) if (root / name).exists() else default  # noqa: E731
    ds.db_cameras = opt("db_intrinsics.txt", io.read_cameras, {})
    ds.extra = opt("extra_day_images.txt", io.read_image_list, [])
    ds.sequences = opt("sequences.txt", io.read_image_list, [])
    q = root / "queries_with_intrinsics.txt"
    if not q.exists():
        raise InputError("required file queries_with_intrinsics.txt is missing", root)
    ds.queries = io.read_cameras(q)
    ds.pairs = opt("day_night_pairs.txt", io.read_pairs, [])
    ds.initial = opt("initial_poses.txt", io.read_poses, {})
    ds.scale_reference = opt("scale_reference.txt", io.read_scale_reference, {})

    day = set(ds.db) | set(ds.extra) | set(ds.sequences)
    _refs(root / "day_night_pairs.txt", [(a, b) for a, b in ds.pairs], ds.queries, day)
    for lineno, f in (io.records(root / "initial_poses.txt") if ds.initial else []):
        if f[0] not in ds.queries:
            raise InputError(f"initial pose for {f[0]!r}, which is not in queries_with_intrinsics.txt", root / "initial_poses.txt", lineno)
    for lineno, f in (io.records(root / "scale_reference.txt") if ds.scale_reference else []):
        if ds.db and f[0] not in day:
            raise InputError(f"scale reference for {f[0]!r}, which is not a database, extra or sequence image", root / "scale_reference.txt", lineno)
    for lineno, f in (io.records(root / "db_intrinsics.txt") if ds.db_cameras else []):
        if day and f[0] not in day:
            raise InputError(f"intrinsics for {f[0]!r}, which is not a database, extra or sequence image", root / "db_intrinsics.txt", lineno)
    overlap = set(ds.queries) & day
    if overlap:
        raise InputError(f"{len(overlap)} image(s) are both queries and day images, e.g. {sorted(overlap)[0]!r}", q)
    if check_images:
        for name in ("db_images.txt", "extra_day_images.txt", "sequences.txt", "queries_with_intrinsics.txt"):
            if (root / name).exists():
                io.check_images_exist(ds.images, root / name)
    return ds


def _refs(path, pairs, queries, day):
    if not pairs:
        return
    for (lineno, f) in io.records(path):
        a, b = f[0], f[1]
        if a not in queries:
            raise InputError(f"night query {a!r} is not in queries_with_intrinsics.txt", path, lineno)
        if b not in day:
            raise InputError(f"day image {b!r} is not a database, extra day or sequence image", path, lineno)
