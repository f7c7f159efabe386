"""TOML file reading and writing shared by the calibration and dataset files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from framework.errors import DataError

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib  # type: ignore[no-redef]

__all__ = ["read_toml", "write_toml"]


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file; DataError naming the file when missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not valid TOML ({exc})") from None


def write_toml(data: dict[str, Any], path: Path) -> None:
    """Write ``data`` (TOML-representable: tables, lists, str, int, float) to ``path``."""
    import tomli_w

    with open(path, "wb") as f:
        tomli_w.dump(data, f)
