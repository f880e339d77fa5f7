"""Structure from motion with pycolmap (DESIGN.md, rules/sfm.smk).

* :mod:`.conf` — the ``sfm`` settings and their defaults;
* :mod:`.features` — a COLMAP database: SIFT extraction (CPU) and the cameras (known intrinsics or EXIF);
* :mod:`.matching` — matching of image pairs (exhaustive for small sets);
* :mod:`.mapping` — incremental mapping, keeping the largest model and naming what did not register;
* :mod:`.align` — metric scale and gauge from known camera centres (robust Sim3).
"""
