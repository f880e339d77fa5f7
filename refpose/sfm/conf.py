"""The ``sfm`` settings (the config section's keys and their defaults; tests/test_config.py checks that
the schema agrees). Thread counts are no setting: the entry points take ``threads``."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import Section
from .features import SiftConf


@dataclass(frozen=True)
class SfmConf(Section):
    max_num_features: int = SiftConf.max_num_features  # SIFT features per image
    exhaustive_max_images: int = 150  # match all pairs up to this many database images; retrieval pairs above
    retrieval_num_images: int = 30  # images matched with each image above exhaustive_max_images
    refine_intrinsics: bool = False  # refine focal length and distortion of known cameras in bundle adjustment
    align_max_error_m: float = 0.5  # RANSAC threshold of the Sim3 onto scale_reference.txt
    sequence_overlap: int = 5  # sequence frames are matched with this many successors
    remove_alignment_outliers: bool = True  # de-register database images farther than align_max_error_m from their known centre
    keypoint_adjustment: bool = True  # a built base model: observations moved onto one reference patch
    final_ba_cauchy_px: float = 0.5  # Cauchy scale of a built base model's final bundle adjustment
    # the extension's final adjustment: auto = adjusted for a base model built here, fixed for a given base_model/
    extend_base_poses: str = "auto"

    def extension_adjusts_base(self, base_given: bool) -> bool:
        """Whether the extension's final adjustment moves the base frames too (``extend_base_poses``:
        ``adjusted``, or ``auto`` for a base model built from db_images.txt) or holds them (``fixed``, or
        ``auto`` for a given ``base_model/``: the paper's extended base model)."""
        return self.extend_base_poses == "adjusted" or (self.extend_base_poses == "auto" and not base_given)

    def sift(self, threads: int = 1) -> SiftConf:
        """The SIFT extraction these settings ask for, on ``threads`` threads."""
        return SiftConf(max_num_features=self.max_num_features, num_threads=threads)
