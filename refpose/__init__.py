"""refpose: reference camera poses for long-term visual localization benchmarks.

Modules follow the workflow's stages (see DESIGN.md); the conventions shared by all of them live in
:mod:`refpose.io` (file formats), :mod:`refpose.poses` (pose algebra, world ↔ camera transforms),
:mod:`refpose.cameras` (COLMAP camera models, pixel conventions, rays, depth-map sampling),
:mod:`refpose.visibility` (which cameras see a surface point), :mod:`refpose.render` (rendering a mesh;
headless OpenGL), :mod:`refpose.names` (query names as wildcards) and :mod:`refpose.log` (progress
messages: the ``refpose`` loggers and their one format).
"""

__version__ = "0.1.0"

from .errors import InputError, RefposeError  # noqa: F401
