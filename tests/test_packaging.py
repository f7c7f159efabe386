"""The distribution installs only the framework and plugins packages, with the Hydra
configs as the data package framework.conf."""

from __future__ import annotations

import sys
from pathlib import Path

from framework.cli import conf_dir

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def test_package_list_matches_the_package_folders():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts)
             for top in ("framework", "plugins") for p in (ROOT / top).rglob("__init__.py")}
    assert listed - {"framework.conf"} == found
    assert {name.split(".")[0] for name in listed} == {"framework", "plugins"}
    assert cfg["package-dir"] == {"framework.conf": "conf"}
    assert not (ROOT / "conf" / "__init__.py").exists()


def test_config_directory_is_found():
    assert (conf_dir() / "config.yaml").is_file()
    groups = {p.name for p in conf_dir().iterdir() if p.is_dir()}
    assert {"dataset", "silhouette", "reconstruction", "blobs", "segmentation",
            "projection", "pose"} <= groups
