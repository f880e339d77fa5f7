"""Accuracy against ground truth (datasets with ``ground_truth/``, e.g. the synthetic town).

Only these modules, called by the evaluation rules (``rules/gt.smk``), read ``ground_truth/``; the
pipeline itself never does (a test runs the whole workflow on a copy of a dataset without it)."""
