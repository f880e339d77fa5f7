"""Query names <-> names safe for Snakemake wildcards and file names (``/`` <-> ``__``)."""

from __future__ import annotations

SEP = "__"
# the longest per-query file name refpose writes is <wildcard>_inliers.parquet; file systems allow 255 bytes
MAX_WILDCARD_BYTES = 255 - len("_inliers.parquet")


def to_wildcard(name: str) -> str:
    """``query/night/0001.jpg`` -> ``query__night__0001.jpg``.

    Raises ValueError for names that could not be mapped back unambiguously (containing ``__``,
    a leading ``/`` or empty path components).
    """
    if not name:
        raise ValueError("empty image name")
    if SEP in name:
        raise ValueError(f"image name {name!r} contains '{SEP}', which is reserved for '/' in wildcards")
    if name.startswith("/") or "//" in name or name.endswith("/"):
        raise ValueError(f"image name {name!r} must be a relative path without empty components")
    if "_/" in name or "/_" in name:
        raise ValueError(
            f"image name {name!r} has a path component that starts or ends with '_', which would make its wildcard ambiguous"
        )
    if "\\" in name:
        raise ValueError(f"image name {name!r} contains a backslash; use '/' as separator")
    if "{" in name or "}" in name:
        raise ValueError(f"image name {name!r} contains '{{' or '}}', which Snakemake reads as a wildcard")
    wildcard = name.replace("/", SEP)
    if len(wildcard.encode()) > MAX_WILDCARD_BYTES:
        raise ValueError(
            f"image name {name[:40]!r}... is {len(wildcard.encode())} bytes as a file name, more than "
            f"{MAX_WILDCARD_BYTES} (its per-query files would exceed the file system's 255)"
        )
    return wildcard


def from_wildcard(wildcard: str) -> str:
    """Inverse of :func:`to_wildcard`."""
    if not wildcard:
        raise ValueError("empty wildcard")
    return wildcard.replace(SEP, "/")
