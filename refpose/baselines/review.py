"""The review sheet of one query: the mesh rendered at the refined pose and at each baseline's pose over
the real image, with the matches between the real image and each rendering drawn as direction-coloured
offsets (the refinement's verification, refpose.refine.Refiner.verify), and the paper's intensity
difference (Fig. 9: rendering minus real image, both histogram-equalised): a reviewer sees which pose is
right (random colours, no doubled edges)."""

from __future__ import annotations

import logging

import numpy as np

from ..poses import Pose

log = logging.getLogger(__name__)


def error_sheet(name: str, why: str):
    """The sheet of a query that has none, saying why."""
    from ..figures import refinement_figure

    return refinement_figure(np.zeros((480, 640, 3), np.uint8), None, None, None, None, f"{name}: {why}"[:90])


def review_sheet(
    image_path, initial: dict, refined: dict, baselines: dict[str, dict], mesh_path, refine: dict | None = None, refiner=None
):
    """The sheet (RGB uint8) of one query from its records: initial/<query>.json (camera), refine/<query>.json
    and baselines/<method>/<query>.json. A pose that is missing gets a row saying why; a query whose image
    or camera is unusable gets a sheet saying so. ``refiner``: one shared by the sheets of a batch (rule
    baseline_figure_batch; :func:`refpose.refine.make_refiner` of ``mesh_path`` and ``refine``), else
    this call makes its own."""
    from .. import io
    from ..figures import baseline_sheet
    from ..refine import RefineConf, make_refiner

    name = initial["query"]
    try:
        real = io.read_image(image_path)
        camera = io.camera_from_record(initial["camera"])
    except Exception as e:
        log.warning(f"{name}: no review sheet: {e}")
        return error_sheet(name, str(e))
    if refiner is None:
        refiner = make_refiner(mesh_path, RefineConf.from_conf(refine))
    feats = refiner.extractor(real)
    rows = []
    poses = [("refined", refined.get("pose") if refined.get("status") == "accepted" else None, refined.get("reason", ""))]
    poses += [(m, r.get("pose"), r.get("reason", "")) for m, r in baselines.items()]
    for label, pose, note in poses:
        if pose is None:
            rows.append(
                {"label": label, "render": None, "matches_real": None, "matches_rendered": None, "note": note or "no pose"}
            )
            continue
        v = refiner.verify(feats, camera, Pose.from_record(pose))
        # the sheet draws the matches within the RANSAC threshold; their median offset says how far off the pose is
        med = f"median {v['median_offset_px']:.1f} px" if v["median_offset_px"] is not None else ""
        rows.append(
            {"label": label, "render": v["rgb"], "matches_real": v["real"], "matches_rendered": v["rendered"], "note": med}
        )
    return baseline_sheet(real, rows, f"{name}: refined ({refined.get('status')}) and the registration baselines")
