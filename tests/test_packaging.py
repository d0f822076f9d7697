"""Packaging: the import stays light, and an installed copy holds every module and shipped file."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

import efem_np
from efem_np._resources import shipped_weights_dir
from efem_np.shapes import CATEGORIES

REPO = Path(__file__).resolve().parents[1]
# The kinds of file that must travel with the package (setup.cfg [options.package_data]).
SOURCE_PATTERNS = ("*.py", "*.yaml", "*.json")
WEIGHT_PATTERNS = ("*.npz", "*.md", "*.json")


def _python(code: str, cwd: Path) -> str:
    """Run `code` in a fresh interpreter in `cwd`, without the caller's PYTHONPATH; its stdout."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    res = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return res.stdout


def test_shipped_weights_dir_exists():
    folder = shipped_weights_dir()
    assert folder.is_dir()
    assert (folder / "TRAINING.md").is_file()


def test_public_api():
    assert efem_np.__version__ == "0.1.0"
    for name in efem_np.__all__:
        assert hasattr(efem_np, name), name


@pytest.mark.parametrize("code", ["import efem_np",
                                  "from efem_np.cli import main; main(['info'])"],
                         ids=["import efem_np", "efem-np info"])
def test_no_heavy_imports(code):
    out = _python(f"{code}\nimport sys\nprint('HEAVY', sorted(m for m in ('torch', 'open3d') "
                  f"if m in sys.modules))", cwd=REPO)
    assert out.splitlines()[-1] == "HEAVY []"


def test_installed_copy_is_complete(tmp_path):
    """Under a non-editable install (as in .ci/run), every module and shipped file is installed.

    This catches a subpackage missing from setup.cfg's explicit `packages` list, and a weight file
    kind missing from its `package_data`.
    """
    try:
        installed_version = metadata.version("efem_np")
    except metadata.PackageNotFoundError:
        pytest.skip("efem_np is not installed in this environment (pip install . to test it)")
    # From an empty folder, so the import finds the installed copy, not this source tree.
    found = json.loads(_python(
        "import json, efem_np\nfrom efem_np._resources import shipped_weights_dir\n"
        "print(json.dumps([efem_np.__file__, efem_np.__version__, str(shipped_weights_dir())]))",
        cwd=tmp_path))
    package, version, weights = Path(found[0]).parent, found[1], Path(found[2])
    assert version == installed_version == efem_np.__version__
    hint = (f"the installed efem_np at {package} lacks it: reinstall (pip install .), and check "
            f"setup.cfg's `packages` and `package_data`")

    source = REPO / "efem_np"
    for pattern in SOURCE_PATTERNS:
        for path in source.rglob(pattern):
            rel = path.relative_to(source)
            if "__pycache__" not in rel.parts:
                assert (package / rel).is_file(), f"efem_np/{rel}: {hint}"
    for pattern in WEIGHT_PATTERNS:
        for path in (REPO / "weights").glob(pattern):
            copy = weights / path.name
            assert copy.is_file(), f"weights/{path.name}: {hint}"
            assert copy.stat().st_size == path.stat().st_size, f"weights/{path.name}: {hint}"


def _all_modules() -> list[str]:
    """Every module of the efem_np source tree, by dotted name."""
    names = []
    for path in sorted((REPO / "efem_np").rglob("*.py")):
        rel = path.relative_to(REPO).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        names.append(".".join(parts))
    return names


def test_every_module_imports_and_every_category_builds():
    """A dependency release that renames or drops an API we call fails here, not in a user's hands.

    Every module is imported in a fresh interpreter (so a module-level use of a dependency is
    caught), and one shape of every category is built: that runs each manifold3d call the shape
    generators make. A manifold3d release without `FillRule` once broke every install this way.
    """
    modules = _all_modules()
    assert "efem_np.shapes._revolve" in modules and "efem_np.train.loop" in modules
    code = ("import importlib, json\n"
            f"for name in {modules!r}:\n"
            "    importlib.import_module(name)\n"
            "from efem_np.shapes import CATEGORIES, generate\n"
            "print(json.dumps({c: bool(generate(c, 0).is_watertight) for c in CATEGORIES}))")
    built = json.loads(_python(code, cwd=REPO).splitlines()[-1])
    assert built == {c: True for c in CATEGORIES}
