"""Processes without torch for tests: an import hook in the environment of the processes a test starts
(``PYTHONPATH`` to a folder whose ``sitecustomize.py`` refuses torch), not a code path of the package, so
that what a drone without torch installed would meet is what the process meets."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

#: sitecustomize.py of the test's environment: every import of torch (or a submodule) raises ImportError.
NO_TORCH_HOOK = '''import sys


class _NoTorch:
    """A meta path finder that refuses torch: what a drone without torch installed gives a process."""

    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError(f"no torch in this process (the test's import hook refuses {name!r})")
        return None


sys.meta_path.insert(0, _NoTorch())
'''


def torch_free_environment(folder: Path) -> dict[str, str]:
    """Environment variables that make torch unimportable for the processes started with them."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sitecustomize.py").write_text(NO_TORCH_HOOK)
    paths = [str(folder), *filter(None, [os.environ.get("PYTHONPATH", "")])]
    return {"PYTHONPATH": os.pathsep.join(paths)}


def assert_torch_is_unimportable(env: dict[str, str]) -> None:
    result = subprocess.run([sys.executable, "-c", "import torch"], env={**os.environ, **env}, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode != 0 and "no torch in this process" in result.stderr, result.stderr
