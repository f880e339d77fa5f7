"""Scaling out the refinement (docs/scaling.md): queries refined in batches, one job loading the mesh and
the networks once for all its queries (rule refine_batch), and the mesh cut into tiles (rule mesh_tiles)
of which a job loads those its query's view reaches (refpose.render.tiles).

These are the ``refine`` settings that do not change what a query's refinement computes (a finite
``tile_far_m`` or ``tile_lod_px`` aside, which the record names under ``rendering_approximations``): they are not in its record's ``settings`` nor in the rules' ``refine`` params
(``refine_settings``), so a new ``group_size`` re-runs no refinement. The tile settings reach the jobs
as their own ``tiles`` param, and turning tiles on or off changes the jobs' inputs (the tiles' folder
instead of the mesh): Snakemake re-runs the refinements then, though their results stay the same. This
module imports nothing heavy: the workflow reads it while the DAG is built."""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass(frozen=True)
class ScaleConf:
    group_size: int = 4  # queries per job of the per-query stages (1: one job per query; more: the *_batch rules)
    tiles: bool = False  # render from the mesh's tiles (rule mesh_tiles) that the query's view reaches
    tile_size_m: float = 20.0  # side of a tile's grid cell (metres, in the mesh's x and y)
    tile_margin_m: float = 5.0  # the tiles loaded cover the view from anywhere this close to the pose ...
    tile_margin_deg: float = 10.0  # ... with a field of view this much wider on every side
    tile_far_m: float | None = None  # tiles beyond this distance are not loaded (None: the renderer's far plane)
    tile_lod_voxel_m: float = 0.1  # rule mesh_tiles: the finest coarser level's voxel (each further level doubles it) ...
    tile_lod_levels: int = 4  # ... and how many coarser levels it cuts per tile (0: none)
    tile_lod_px: float | None = (
        None  # a tile loads at the coarsest level whose voxel projects to at most this many pixels (None: full detail)
    )
    tile_occlusion: bool = True  # pyrender: tiles hidden behind the loaded ones' surface are not loaded (exact)

    @classmethod
    def from_conf(cls, conf: dict | None) -> "ScaleConf":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in (conf or {}).items() if k in names})

    def lod_levels(self) -> int:
        """How many coarser levels rule mesh_tiles cuts: none unless ``tile_lod_px`` asks for them."""
        return self.tile_lod_levels if self.tile_lod_px is not None else 0

    def tile_settings(self) -> dict | None:
        """The keyword arguments of refpose.render.tiles.TileSettings (None: tiles off)."""
        if not self.tiles:
            return None
        return {
            "margin_m": self.tile_margin_m,
            "margin_deg": self.tile_margin_deg,
            "far_m": self.tile_far_m,
            "lod_px": self.tile_lod_px,
            "occlusion": self.tile_occlusion,
        }


SCALE_KEYS = frozenset(f.name for f in fields(ScaleConf))


def refine_settings(conf: dict) -> dict:
    """The ``refine`` section without the ScaleConf keys: what a refinement's result depends on."""
    return {k: v for k, v in conf.items() if k not in SCALE_KEYS}


def batches(names: list[str], group_size: int) -> dict[str, list[str]]:
    """{batch id: its names}: ``names`` in order, ``group_size`` a batch (the last one may hold fewer).
    Adding names at the end changes the last batch only."""
    if group_size < 1:
        raise ValueError(f"refine.group_size must be at least 1, got {group_size}")
    return {f"b{i // group_size:03d}": names[i : i + group_size] for i in range(0, len(names), group_size)}
