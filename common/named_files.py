"""Shipped TOML files chosen by name, or any TOML file by path (gain sets, scenarios).

In ``common`` because both the host (scenarios) and the target (gain sets) use it,
and the target must not import host code.
"""

from __future__ import annotations

from pathlib import Path


def list_names(directory: Path) -> list[str]:
    """Names (file stems) of the TOML files shipped in ``directory``."""
    return sorted(p.stem for p in directory.glob("*.toml"))


def resolve_named_toml(name_or_path: str | Path, directory: Path, key: str,
                       error: type[ValueError]) -> Path:
    """``directory/NAME.toml`` for a shipped name, else the path itself.

    Raises ``error`` with a one-line message that starts with ``key:`` and lists the
    shipped names.
    """
    path = Path(name_or_path)
    # A folder is never the TOML file meant (the repository has a folder ``paper/`` and a
    # gain set ``paper``): only a .toml name or an existing file is taken as a path.
    if path.suffix == ".toml" or _is_file(path):
        if not _is_file(path):
            raise error(f"{key}: no such file {_short(name_or_path)!r}")
        return path
    candidate = directory / f"{name_or_path}.toml"
    if not _is_file(candidate):
        names = ", ".join(list_names(directory))
        raise error(f"{key}: {_short(name_or_path)!r} is not one of {names} (or a .toml path)")
    return candidate


def _is_file(path: Path) -> bool:
    """``path.is_file()``, False for a name the system refuses (too long, a NUL byte)."""
    try:
        return path.is_file()
    except (OSError, ValueError):
        return False


def _short(name: str | Path, limit: int = 80) -> str:
    text = str(name)
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text)} characters)"
