"""The refinement's settings (config.yaml's ``refine`` section)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

VIEWS = ("mesh", "invsfm")  # the view-synthesis sources (the paper's Sect. 3.3)


@dataclass(frozen=True)
class RefineConf:
    features: str = "xfeat"  # refpose.features.CONFS
    renderer: str = "pyrender"  # refpose.render.BACKENDS
    num_iterations: int = 5
    min_effective_inliers: int = 10  # accepted with more than this many
    cell_px: int = 50
    ransac_max_error_px: float = 6.0
    min_matches: int = 6
    max_depth_jump: float = 0.03  # lift only where the 2×2 depth block varies less than this (relative)
    stop_position_m: float = 0.002  # stop when an iteration moves the camera less than this ...
    stop_rotation_deg: float = 0.02  # ... and rotates it less than this
    select: str = "best"  # the final pose: "best" (most effective inliers), "last" iteration, or "pooled" (refine.loop)
    fallback_features: str | None = None  # a second configuration tried when the first fails (None: none)
    refine_focal_length: bool = False
    refine_extra_params: bool = False
    d2net_weights: str | None = None
    num_threads: int = 1
    views: tuple = ("mesh",)  # the renderings matched in each iteration: mesh, invsfm (refpose.invsfm) or both

    def __post_init__(self):
        bad = [v for v in self.views if v not in VIEWS]
        if not self.views or bad or len(set(self.views)) != len(self.views):
            raise ValueError(f"refine.views must be distinct names of {', '.join(VIEWS)}, got {list(self.views)}")

    @property
    def refines_intrinsics(self) -> bool:
        return self.refine_focal_length or self.refine_extra_params

    @classmethod
    def from_conf(cls, conf: dict | None) -> "RefineConf":
        names = {f.name for f in fields(cls)}
        return cls(**{k: tuple(v) if k == "views" else v for k, v in (conf or {}).items() if k in names})


def conf_dict(conf: RefineConf) -> dict:
    return asdict(conf)
