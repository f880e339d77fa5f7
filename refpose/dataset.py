"""The dataset input layout of DESIGN.md: the files of ``data/<ds>/``, read and cross-checked.

The workflow's jobs hand :func:`read_dataset` the files they declare (``snakemake.input``), never the
dataset's folder, so that a job reads exactly what its rule names; :func:`load_dataset` is the
convenience for a library user who has the whole folder."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from . import io
from .errors import InputError

# key -> file name in data/<ds>/ (the one home of these names; rules/common.smk uses it too)
LIST_FILES = {
    "db": "db_images.txt",
    "db_intrinsics": "db_intrinsics.txt",
    "extra": "extra_day_images.txt",
    "sequences": "sequences.txt",
    "queries": "queries_with_intrinsics.txt",
    "pairs": "day_night_pairs.txt",
    "initial": "initial_poses.txt",
    "scale_reference": "scale_reference.txt",
}
IMAGES = "images"
BASE_MODEL = "base_model"


@dataclass
class Dataset:
    images: Path
    files: dict = field(default_factory=dict)  # key of LIST_FILES (and 'base_model') -> path, for those present
    db: list = field(default_factory=list)
    db_cameras: dict = field(default_factory=dict)
    extra: list = field(default_factory=list)
    sequences: list = field(default_factory=list)
    queries: dict = field(default_factory=dict)
    pairs: list = field(default_factory=list)
    initial: dict = field(default_factory=dict)
    scale_reference: dict = field(default_factory=dict)

    @property
    def has_base_model(self) -> bool:
        return BASE_MODEL in self.files

    def summary(self) -> dict:
        return {
            "images": str(self.images),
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


def dataset_paths(root: str | Path) -> dict[str, Path]:
    """The input files present in the dataset folder ``root``: {key of LIST_FILES or 'base_model': path}."""
    root = Path(root)
    files = {k: root / name for k, name in LIST_FILES.items() if (root / name).exists()}
    if (root / BASE_MODEL).is_dir():
        files[BASE_MODEL] = root / BASE_MODEL
    return files


def load_dataset(root: str | Path, check_images: bool = True, **link_options) -> Dataset:
    """:func:`read_dataset` of every input file present in the dataset folder ``root``, after
    :func:`check_image_links` (``link_options``: its keywords, e.g. ``allow_symlinks``)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError("dataset folder not found", root)
    files = dataset_paths(root)
    check_image_links(root, listed_images(files), **link_options)
    return read_dataset(root / IMAGES, files, check_images=check_images)


# (key of LIST_FILES, column) of every image name in the lists the jobs read images of
IMAGE_COLUMNS = (("db", 0), ("extra", 0), ("sequences", 0), ("queries", 0), ("pairs", 1))


def listed_images(files: dict):
    """(list path, line number, image name) of every image the lists ``files`` ({key: path}) name."""
    for key, column in IMAGE_COLUMNS:
        for lineno, f in io.records(files[key]) if key in files else []:
            if column < len(f):
                yield files[key], lineno, f[column]


def check_image_links(root: str | Path, listed, *, allow_symlinks: bool = False) -> None:
    """Refuse an image path (``listed``: (list path, line, name) as :func:`listed_images` gives them)
    that resolves outside the dataset folder ``root`` through a symbolic link (the image's own or a
    folder's), unless ``allow_symlinks`` (``datasets.<ds>.allow_symlinks``; this keyword is the home of
    its default). A link that stays inside ``root`` is fine, and so is ``root`` itself being one.

    The workflow checks this when it builds the DAG (refpose.plan.plan_dataset), in the dataset's own
    folder: every job passes through there before it reads an image, and a job's shadow directory would
    show every input as a link."""
    if allow_symlinks:
        return
    root = Path(root)
    real_root = root.resolve()
    for path, lineno, name in listed:
        if name.startswith("/") or ".." in Path(name).parts:
            continue  # refused by the list's reader (refpose.io), with its line
        if (root / IMAGES / name).resolve().is_relative_to(real_root):
            continue
        cur = root
        for part in Path(IMAGES, name).parts:
            cur = cur / part
            if cur.is_symlink():
                raise InputError(
                    f"{cur.relative_to(root)} is a symbolic link to {os.path.realpath(cur)}, outside {root}/ "
                    f"(set datasets.{root.name}.allow_symlinks: true to allow it)",
                    path,
                    lineno,
                )


def read_image_names(path) -> list[str]:
    """The names of an image list; an empty list is an error (COLMAP reads "no names" as "every image
    in the folder", which would let query images into the model)."""
    names = io.read_image_list(path)
    if not names:
        raise InputError("lists no image (blank and comment lines only)", path)
    return names


def read_dataset(images: str | Path, files: dict, check_images: bool = True, require_queries: bool = True) -> Dataset:
    """Read the given input files ({key of LIST_FILES or 'base_model': path}, absent keys: files not
    present); raise InputError (file, line, problem) on the first problem: malformed lines, unknown
    camera models, duplicates, empty lists, names that refer to nothing, and (with ``check_images``)
    listed images missing under ``images``."""
    files = {k: Path(v) for k, v in files.items() if v}
    unknown = set(files) - set(LIST_FILES) - {BASE_MODEL}
    if unknown:
        raise ValueError(f"unknown dataset file keys: {', '.join(sorted(unknown))}")
    ds = Dataset(Path(images), files)
    if not ds.images.is_dir():
        raise InputError("required folder images/ is missing", ds.images.parent)
    if "db" in files:
        ds.db = read_image_names(files["db"])
    elif not ds.has_base_model:
        raise InputError("neither db_images.txt nor base_model/ is present; one of them is required", ds.images.parent)

    def opt(key, reader, default):
        return reader(files[key]) if key in files else default

    ds.db_cameras = opt("db_intrinsics", io.read_cameras, {})
    ds.extra = opt("extra", io.read_image_list, [])
    ds.sequences = opt("sequences", io.read_image_list, [])
    if "queries" in files:
        ds.queries = io.read_cameras(files["queries"])
    elif require_queries:
        raise InputError(f"required file {LIST_FILES['queries']} is missing", ds.images.parent)
    ds.pairs = opt("pairs", io.read_pairs, [])
    ds.initial = opt("initial", io.read_poses, {})
    ds.scale_reference = opt("scale_reference", io.read_scale_reference, {})

    day = set(ds.db) | set(ds.extra) | set(ds.sequences)
    if ds.pairs:
        for lineno, f in io.records(files["pairs"]):
            if ds.queries and f[0] not in ds.queries:
                raise InputError(f"night query {f[0]!r} is not in {LIST_FILES['queries']}", files["pairs"], lineno)
            if f[1] in ds.queries:
                raise InputError(f"day image {f[1]!r} is a night query", files["pairs"], lineno)
    for lineno, f in io.records(files["initial"]) if ds.initial and ds.queries else []:
        if f[0] not in ds.queries:
            raise InputError(f"initial pose for {f[0]!r}, which is not in {LIST_FILES['queries']}", files["initial"], lineno)
    for lineno, f in io.records(files["scale_reference"]) if ds.scale_reference else []:
        if ds.db and f[0] not in day:
            raise InputError(
                f"scale reference for {f[0]!r}, which is not a database, extra or sequence image",
                files["scale_reference"],
                lineno,
            )
    paired_days = {d for _, d in ds.pairs}
    for lineno, f in io.records(files["db_intrinsics"]) if ds.db_cameras else []:
        if day and f[0] not in day | paired_days:
            raise InputError(
                f"intrinsics for {f[0]!r}, which is not a database, extra, sequence or paired day image",
                files["db_intrinsics"],
                lineno,
            )
    overlap = set(ds.queries) & day
    if overlap:
        raise InputError(
            f"{len(overlap)} image(s) are both queries and day images, e.g. {sorted(overlap)[0]!r}", files["queries"]
        )
    if check_images:
        for key in ("db", "extra", "sequences", "queries"):
            if key in files:
                io.check_images_exist(ds.images, files[key])
        if ds.pairs:
            io.check_images_exist(ds.images, files["pairs"], column=1)
        check_model_images(ds)
    return ds


MODEL_LISTS = ("db", "extra", "sequences")  # the lists of the images SfM and MVS build the model from


def check_model_images(ds: Dataset) -> dict[str, tuple[int, int]]:
    """Decode every database, extra day and sequence image (:func:`refpose.io.check_image_file`) and
    compare the size of every image that has a line in db_intrinsics.txt with that line; InputError
    naming the list's line and the image. The model's images are the model: a truncated one is an error
    here, not a silent drop later (a bad query image fails its own query only). Returns {name: size}."""
    sizes = {}
    for key in MODEL_LISTS:
        for lineno, f in io.records(ds.files[key]) if key in ds.files else []:
            try:
                sizes[f[0]] = io.check_image_file(ds.images / f[0])
            except InputError as e:
                raise InputError(
                    f"image {f[0]!r}: {e.problem} (a model image: replace it or remove its line)", ds.files[key], lineno
                ) from None
    for lineno, f in io.records(ds.files["db_intrinsics"]) if ds.db_cameras else []:
        cam = ds.db_cameras[f[0]]
        if f[0] not in sizes and (ds.images / f[0]).is_file():  # a paired day photo outside the model: its header only
            sizes[f[0]] = io.image_header_size(ds.images / f[0])
        w, h = sizes.get(f[0], (cam.width, cam.height))
        if (w, h) != (cam.width, cam.height):
            raise InputError(
                f"image {f[0]!r} is {w}x{h} but its line says {cam.width}x{cam.height}", ds.files["db_intrinsics"], lineno
            )
    return sizes
