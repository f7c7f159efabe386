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


def test_wheel_installs_and_runs_outside_the_checkout(tmp_path):
    """The wheel carries the code, the configs and the data; installed on its own (no
    checkout on the path) its ``mvmocap run`` reads the packaged configs and writes a run."""
    import json
    import os
    import subprocess
    import zipfile

    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps",
                    "--no-build-isolation", "-q", "-w", str(dist)], check=True,
                   capture_output=True, text=True, cwd=tmp_path)
    (wheel,) = dist.glob("mvmocap-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {"framework/cli.py", "framework/conf/config.yaml",
            "framework/conf/dataset/synthetic_handshake.yaml",
            "plugins/pose/particle_filter.py", "framework/live_message.schema.json"} <= names
    assert any(n.startswith("plugins/dataset/data/") for n in names)
    assert {n.split("/")[0] for n in names if not n.startswith("mvmocap-")} \
        == {"framework", "plugins"}
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "mvmocap = framework.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()

    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                    str(site), str(wheel)], check=True, capture_output=True, text=True)
    env = {**os.environ, "PYTHONPATH": str(site)}
    where = subprocess.run([sys.executable, "-c", "import framework; print(framework.__file__)"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, check=True)
    assert where.stdout.strip().startswith(str(site))
    run = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "framework.cli", "run", "pose=none",
                        "dataset.num_frames=4", "dataset.num_cameras=4", "dataset.width=160",
                        "dataset.height=120", "dataset.focal=162", "output.progress=false",
                        f"hydra.run.dir={run}"], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads((run / "metrics.json").read_text())["frames"] == 4
