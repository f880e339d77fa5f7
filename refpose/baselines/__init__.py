"""Registration baselines (the paper's Sect. 5.3, rules/baselines.smk): each night query registered
directly against the SfM model, with COLMAP SIFT (``sift``) and with a learned feature configuration
(``learned``, on the model re-triangulated with it), to compare with the refined poses.

``conf``: the settings; ``select``: which model images a query is matched against; ``register``: one
query's registration and acceptance (the refinement's thresholds) and the collection of the records;
``sift`` and ``learned``: the two sources of features and 3D points; ``compare``: the differences
between the refined poses and the baselines.

The package itself imports only ``conf`` (no pycolmap): the workflow reads the settings while it builds
its DAG."""

from .conf import METHODS, BaselineConf, acceptance, acceptance_settings, resolve

__all__ = ["METHODS", "BaselineConf", "acceptance", "acceptance_settings", "resolve"]
