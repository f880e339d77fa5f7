"""The embedded default dataset: a synthetic town rendered by day and by night, with ground truth.

* :mod:`.textures` — wall, ground and sign textures from scikit-image's photographs and procedural patterns;
* :mod:`.town` — the town's layout and geometry (named presets) and where the cameras stand;
* :mod:`.render` — the truth renderer (pyrender rasterization, headless EGL; Open3D ray casting for shadows);
* :mod:`.sensor` — image formation by day and by night (exposure, noise, gamma, colour cast, blur);
* :mod:`.scene` — writes ``data/<ds>/`` in the input layout of DESIGN.md.
"""
