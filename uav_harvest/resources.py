"""Where the package's data lives (maps, config, launch, shipped policies).

In a source checkout or editable install the files are read from the repository; after a colcon or
pip install they live in ``<prefix>/share/uav_harvest/``.
"""
from __future__ import annotations

import sys
from pathlib import Path

PACKAGE_NAME = "uav_harvest"
_REPO_ROOT = Path(__file__).resolve().parent.parent


def share_dirs() -> list[Path]:
    """Candidate roots, most specific first: the repository, this prefix's share/, the ament index."""
    candidates = [_REPO_ROOT, Path(sys.prefix) / "share" / PACKAGE_NAME]
    try:
        from ament_index_python.packages import get_package_share_directory  # deferred: ament_index_python

        candidates.append(Path(get_package_share_directory(PACKAGE_NAME)))
    except Exception:  # ament_index_python absent or package not indexed: the first two suffice
        pass
    return candidates


def share_path(*parts: str) -> Path:
    """The first existing ``<root>/<parts>`` (e.g. ``share_path('maps')``); the repository's if none."""
    for root in share_dirs():
        path = root.joinpath(*parts)
        if path.exists():
            return path
    return _REPO_ROOT.joinpath(*parts)
