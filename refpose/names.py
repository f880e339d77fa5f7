"""Query names <-> names safe for Snakemake wildcards and file names (``/`` <-> ``__``)."""

from __future__ import annotations

SEP = "__"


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
    return name.replace("/", SEP)


def from_wildcard(wildcard: str) -> str:
    """Inverse of :func:`to_wildcard`."""
    if not wildcard:
        raise ValueError("empty wildcard")
    return wildcard.replace(SEP, "/")
