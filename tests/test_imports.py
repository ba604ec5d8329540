"""What importing costs: the package loads its modules on first use, and a batch's parent
process (argument checks, listing, planning, the report) never loads scipy or numba."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import retarget


def modules_after(code: str) -> set[str]:
    """Top-level names of the modules a fresh interpreter holds after running ``code``."""
    done = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys\nprint(' '.join(sys.modules))"],
        capture_output=True, text=True, check=True, timeout=120)
    return set(done.stdout.split())


def test_the_batch_parent_does_not_import_the_solver(tmp_path: Path):
    """The parent's modules when its executor would start the workers (a real batch's
    arguments, listing and plan; the executor replaced by one that runs nothing)."""
    for name in ("a", "b"):
        cv2.imwrite(str(tmp_path / f"{name}.png"), np.zeros((40, 60, 3), np.uint8))
    code = (
        "import sys\n"
        "import retarget.cli.batch as batch\n"
        "from retarget.cli import main\n"
        "def executor(tasks, run):\n"
        "    assert len(list(tasks)) == 2\n"
        "    print(' '.join(sys.modules)); return True\n"
        "batch.EXECUTORS['processes'] = executor\n"
        f"code = main(['batch', {str(tmp_path)!r}, '--out-dir', {str(tmp_path / 'out')!r}, "
        "'--aspect', '9:16', '--crop', '0.2', '--lines', 'auto', '--importance', "
        "'contrast:0.7,edges:0.3', '--jobs', '2', '--quiet'])\n"
        "assert code == 0, code\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    loaded = set(done.stdout.split())
    assert "retarget.cli.batch" in loaded
    assert not {"scipy", "numba", "retarget.pipeline", "retarget.solve"} & loaded


def test_import_retarget_loads_nothing_heavy():
    assert not {"scipy", "numba", "cv2", "retarget.pipeline"} & modules_after("import retarget")


@pytest.mark.parametrize("name", retarget.__all__)
def test_every_public_name_resolves_to_its_module(name: str):
    value = getattr(retarget, name)
    module = retarget._LOCATIONS[name]
    assert value is getattr(__import__(f"retarget.{module}", fromlist=[name]), name)
    assert name in dir(retarget)


def test_submodules_and_unknown_names():
    assert retarget.render.__name__ == "retarget.render"  # a module, not a function
    assert retarget.sizes.target_size(400, 300, aspect="1:1") == (300, 300)
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        retarget.no_such_name  # noqa: B018


def test_sizes_are_the_pipelines():
    from retarget import pipeline, sizes

    for name in sizes.__all__:
        assert getattr(pipeline, name) is getattr(sizes, name)
