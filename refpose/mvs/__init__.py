"""Dense reconstruction on the CPU (DESIGN.md, rules/mvs.smk): depth maps by plane-sweep stereo with a
windowed NCC cost and semi-global aggregation, geometric consistency filtering, fusion into a coloured
point cloud, and a trimmed screened-Poisson mesh.

* :mod:`.stereo` — matching costs, semi-global aggregation, winner-take-all with sub-sample refinement
  (shared by the two-view and the multi-view case);
* :mod:`.workspace` — undistortion (pycolmap), source-view selection, depth ranges;
* :mod:`.depth` — plane-sweep depth maps of a view from its source views;
* :mod:`.fusion` — consistency filtering across views and fusion;
* :mod:`.mesh` — Poisson surface, trimming, vertex colours, decimation.
"""
