"""The SIFT baseline: COLMAP SIFT on the night query, extracted exactly as the SfM stage extracts it
(refpose.sfm.features, the ``sfm`` settings), matched with the mutual ratio test against the SIFT
features of the model images in the SfM stage's database; the 2D-3D correspondences go through the
model's triangulated points."""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..features.matchers import RatioTest
from ..sfm import localize
from ..sfm.base import read_model
from ..sfm.conf import SfmConf
from .conf import BaselineConf
from .register import Source


class SiftSource(Source):
    method = "sift"
    features = "sift (COLMAP, as the SfM stage)"

    def __init__(self, model_dir: Path, database: Path, conf: BaselineConf, sfm: dict | None = None, threads: int = 1):
        self.rec = read_model(model_dir)
        self.database = Path(database)
        self.sift = SfmConf.from_conf(sfm).sift(threads)
        self.matcher = RatioTest(conf.sift_max_ratio)
        self.offset = 0.0  # COLMAP's keypoints are COLMAP pixels already

    def query_features(self, images, name, camera):
        with tempfile.TemporaryDirectory(prefix="refpose_sift_") as tmp:
            ans = localize.photo_features(Path(tmp), Path(images), name, camera, self.sift)
        return ans if isinstance(ans, str) else ans[0]

    def model_features(self, names):
        found = localize.model_features(self.database, self.rec, names=set(names))
        return {n: (found[n].features, found[n].point3D_ids) for n in names if n in found}

    def match(self, f0, f1):
        return self.matcher(f0, f1)
