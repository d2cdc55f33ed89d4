#!/usr/bin/env python3
"""Give an editable pip install of uav_harvest the layout `ros2 run` and the ament index expect.

colcon (ament_python) installs node executables to <prefix>/lib/uav_harvest/ and data files to
<prefix>/share/uav_harvest/. An editable pip install puts console scripts in <prefix>/bin/ and no
data files, so this links them into place (links follow the repository, like the editable install).
Like colcon's --symlink-install it links files, never folders: ros2launch finds `ros2 launch PACKAGE FILE`
with an os.walk of the share folder, which does not descend into a linked folder.
Usage: install_layout.py PREFIX
"""
from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = "uav_harvest"
REPO = Path(__file__).resolve().parent.parent
EXECUTABLES = ("world_sim", "policy", "safety_controller", "learner", "recorder", "telemetry_bridge", "fake_vehicle",
               "composed_mission", "step_probe", "mavlink_vehicle", "uav-harvest")
SHARED = ("package.xml", "launch", "config", "maps")
#: What is not installed from the SHARED folders (Python's caches beside a launch file).
SKIPPED_PARTS = ("__pycache__",)


def link(target: Path, link_path: Path) -> None:
    link_path.parent.mkdir(parents=True, exist_ok=True)
    if link_path.is_symlink() or link_path.exists():
        if link_path.is_symlink() and link_path.resolve() == target.resolve():
            return
        link_path.unlink()
    link_path.symlink_to(target)


def shared_files() -> list[Path]:
    """The files under SHARED, relative to the repository (a folder gives every file below it)."""
    files: list[Path] = []
    for name in SHARED:
        source = REPO / name
        candidates = [source] if source.is_file() else sorted(source.rglob("*"))
        files.extend(path.relative_to(REPO) for path in candidates
                     if path.is_file() and not any(part in SKIPPED_PARTS for part in path.parts))
    return files


def link_shared(share: Path) -> None:
    """Link every shared file into share/ as a file link; remove folder links and links to removed files."""
    wanted = shared_files()
    for name in SHARED:
        if (share / name).is_symlink() and (REPO / name).is_dir():
            (share / name).unlink()  # a folder link of an older layout
    for relative in wanted:
        link(REPO / relative, share / relative)
    kept = {share / relative for relative in wanted}
    for path in sorted(share.rglob("*"), reverse=True):
        if path.is_symlink() and path not in kept:
            path.unlink()
        elif path.is_dir() and not path.is_symlink() and not any(path.iterdir()):
            path.rmdir()


def main(prefix: Path) -> None:
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.touch()
    link_shared(prefix / "share" / PACKAGE)
    for name in EXECUTABLES:
        script = prefix / "bin" / name
        if not script.exists():
            raise SystemExit(f"install_layout: {script} is missing (pip install -e . first)")
        link(script, prefix / "lib" / PACKAGE / name)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    main(Path(sys.argv[1]).resolve())
