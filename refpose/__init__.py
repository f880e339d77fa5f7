"""refpose: reference camera poses for long-term visual localization benchmarks.

Modules follow the workflow's stages (see DESIGN.md); the conventions shared by all of them live in
:mod:`refpose.io` (file formats), :mod:`refpose.poses` (pose algebra), :mod:`refpose.cameras`
(COLMAP camera models) and :mod:`refpose.names` (query names as wildcards).
"""

__version__ = "0.1.0"

from .errors import InputError, RefposeError  # noqa: F401
