"""What the workflow knows of a dataset while Snakemake builds its DAG (rules/common.smk): the names in
its lists and each query's own lines, read without pycolmap and without opening an image, so that a dry
run on fresh results lists every job the run will execute (no checkpoint).

Per-query jobs get their own lines as params (camera, given initial pose, day photo): adding or editing
one query's lines re-runs that query's jobs only. A synthetic dataset that is not generated yet knows its
query names from its preset; its jobs then read the lists, which they declare as inputs."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from . import io
from .dataset import LIST_FILES, check_image_links, dataset_paths, listed_images, read_image_names
from .errors import InputError
from .initial import query_spec
from .names import to_wildcard


@dataclass(frozen=True)
class QueryPlan:
    name: str
    camera: dict | None = None  # its line of queries_with_intrinsics.txt (io.read_camera_records)
    given: dict | None = None  # its pose in initial_poses.txt (Pose.to_record(center=False))
    day: str | None = None  # its day photo in day_night_pairs.txt

    def spec(self) -> dict:
        """The query's spec as refpose.initial.query_spec makes it (its fields are that spec's keys)."""
        return asdict(self)


@dataclass(frozen=True)
class DatasetPlan:
    queries: dict = field(default_factory=dict)  # name -> QueryPlan, in list order
    db: tuple = ()
    extra: tuple = ()
    sequences: tuple = ()
    day_cameras: dict = field(default_factory=dict)  # db_intrinsics.txt records by image name
    from_lists: bool = True  # False: a synthetic dataset not generated yet (only query names known)

    @property
    def model_images(self) -> set[str]:
        """The images SfM puts into the extended model: database, extra day and sequence images."""
        return set(self.db) | set(self.extra) | set(self.sequences)

    def localized_day_photos(self) -> list[str]:
        """Day photos of queries that are not in the model's lists: each is localized in a job of its own."""
        if not self.from_lists:
            return []
        model = self.model_images
        return sorted({q.day for q in self.queries.values() if q.day and q.day not in model})


def _optional(root: Path, key: str, reader, default):
    p = root / LIST_FILES[key]
    return reader(p) if p.exists() else default


def plan_dataset(root: str | Path, **link_options) -> DatasetPlan:
    """The plan of the dataset folder ``root`` from its lists; InputError (file, line) on a malformed
    line, a query name that cannot be a job's wildcard, or an image path that is a symbolic link out of
    ``root`` (refpose.dataset.check_image_links; ``link_options``: its keywords, e.g. ``allow_symlinks``)."""
    root = Path(root)
    qpath = root / LIST_FILES["queries"]
    if not qpath.exists():
        raise InputError(f"required file {LIST_FILES['queries']} is missing", root)
    check_image_links(root, listed_images(dataset_paths(root)), **link_options)
    cams = io.read_camera_records(qpath)
    _wildcard_names(qpath, [(rec["line"], name) for name, rec in cams.items()])
    pairs = _optional(root, "pairs", io.read_pairs, [])
    if pairs:  # a day photo outside the model gets a job of its own
        _wildcard_names(root / LIST_FILES["pairs"], [(lineno, f[1]) for lineno, f in io.records(root / LIST_FILES["pairs"])])
    given = _optional(root, "initial", io.read_poses, {})
    queries = {n: QueryPlan(**query_spec(n, cams, pairs, given)) for n in cams}
    db = tuple(_optional(root, "db", read_image_names, []))
    day_cams = _optional(root, "db_intrinsics", io.read_camera_records, {})
    return DatasetPlan(
        queries,
        db,
        tuple(_optional(root, "extra", io.read_image_list, [])),
        tuple(_optional(root, "sequences", io.read_image_list, [])),
        {n: {k: v for k, v in c.items() if k != "line"} for n, c in day_cams.items()},
    )


def _wildcard_names(path, numbered_names) -> None:
    """InputError (file, line) for the first of the (line, name) pairs that cannot be a job's wildcard."""
    for lineno, name in numbered_names:
        try:
            to_wildcard(name)
        except ValueError as e:
            raise InputError(str(e), path, lineno) from None


def plan_names(query_names) -> DatasetPlan:
    """A plan that knows only the query names (a synthetic dataset before it is generated)."""
    return DatasetPlan({n: QueryPlan(n) for n in query_names}, from_lists=False)
