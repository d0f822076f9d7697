"""The package's boundaries: inference never depends on training, and the installed package never
reaches into a repository checkout (it must work from a wheel, where neither exists)."""

import ast
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import efem_np

PACKAGE = Path(efem_np.__file__).resolve().parent
TRAIN = PACKAGE / "train"
# The command line is also the front door to training: its `train` command imports
# `efem_np.train` inside the command, so that every other command runs without it (and without torch).
CLI_TRAINING_COMMANDS = {"_cmd_train"}


def _package_files(suffixes=(".py",)):
    return sorted(p for p in PACKAGE.rglob("*") if p.is_file() and p.suffix in suffixes
                  and "__pycache__" not in p.parts)


def _module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, root: Path = PACKAGE.parent):
    """(imported module, enclosing function or None, line) for every import in `path`, a module
    of the package that lies in `root`."""
    tree = ast.parse(path.read_text(), filename=str(path))
    module = _module_name(path, root)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []

    def visit(node, function):
        for child in ast.iter_child_nodes(node):
            inner = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else function
            if isinstance(child, ast.Import):
                found.extend((alias.name, function, child.lineno) for alias in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[:len(base) - child.level + 1]
                    module = ".".join(base + ([child.module] if child.module else []))
                else:
                    module = child.module or ""
                found.append((module, function, child.lineno))
                found.extend((f"{module}.{alias.name}", function, child.lineno) for alias in child.names)
            visit(child, inner)

    visit(tree, None)
    return found


def test_nothing_outside_train_imports_train():
    offenders = []
    for path in _package_files():
        if TRAIN in path.parents:
            continue
        for module, function, line in _imports(path):
            if module != "efem_np.train" and not module.startswith("efem_np.train."):
                continue
            allowed = path == PACKAGE / "cli.py" and function in CLI_TRAINING_COMMANDS
            if not allowed:
                offenders.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {module}"
                                 f" ({'in ' + function if function else 'at module level'})")
    assert not offenders, "\n".join(offenders)


def test_importing_every_inference_module_loads_no_training_code():
    script = textwrap.dedent("""
        import importlib, pathlib, sys
        import efem_np
        root = pathlib.Path(efem_np.__file__).parent
        # Walked by hand: pkgutil.walk_packages would import efem_np.train itself to look inside.
        for path in sorted(root.rglob("*.py")):
            parts = path.relative_to(root.parent).with_suffix("").parts
            if parts[1:2] == ("train",) or parts[-1] == "__main__":
                continue
            importlib.import_module(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
        loaded = sorted(m for m in sys.modules if m.startswith("efem_np.train") or m.split(".")[0] == "torch")
        print("loaded:", loaded)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "loaded: []", out.stdout


_FILE_PARENTS = re.compile(r"Path\(__file__\)(?:\.resolve\(\))?((?:\.parent)+)")
_FILE_PARENTS_INDEX = re.compile(r"Path\(__file__\)(?:\.resolve\(\))?\.parents\[(\d+)\]")
_CHECKOUT = re.compile(r"\.\./shared|shared/data|shared\"\s*/|shared'\s*/|/work/|\.git\b")


def test_the_package_never_refers_to_a_repository_checkout():
    offenders = []
    for path in _package_files((".py", ".yaml", ".json", ".md", ".txt")):
        text = path.read_text()
        where = path.relative_to(PACKAGE.parent)
        for n, line in enumerate(text.splitlines(), 1):
            if _CHECKOUT.search(line):
                offenders.append(f"{where}:{n}: {line.strip()}")
        if path.suffix != ".py":
            continue
        # A path built from __file__ may climb to the package root, never above it.
        depth = len(path.relative_to(PACKAGE).parts) - 1
        for m in _FILE_PARENTS.finditer(text):
            if m.group(1).count(".parent") > depth + 1:
                offenders.append(f"{where}: {m.group(0)} leaves the package")
        for m in _FILE_PARENTS_INDEX.finditer(text):
            if int(m.group(1)) > depth:
                offenders.append(f"{where}: {m.group(0)} leaves the package")
    assert not offenders, "\n".join(offenders)


def test_the_checks_see_an_offender(tmp_path):
    # The scans above pass vacuously if they read nothing; make sure they catch what they look for.
    sample = tmp_path / "efem_np" / "solver" / "x.py"
    sample.parent.mkdir(parents=True)
    sample.write_text("import os\n\ndef f():\n    from ..train import loop\n")
    assert any(m.startswith("efem_np.train") for m, _, _ in _imports(sample, tmp_path))
    assert _CHECKOUT.search('ROOT / "../shared/data/meshes"')
    assert _FILE_PARENTS.search("Path(__file__).resolve().parent.parent.parent").group(1).count(".parent") == 3
    assert len(_package_files()) > 50

