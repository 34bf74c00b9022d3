"""The wheel holds every module of the tree: it is built from the checkout (as ``pip install .`` builds it) and every
module of dominic_newton/, kernels/, terrains/ and viz/ is imported from it in a fresh interpreter outside the source
tree, with the editable install's finder removed, so that nothing the wheel lacks is found in the checkout instead."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
INSTALLED_AS = {"dominic_newton": "dominic_newton", "kernels": "dominic_newton.kernels",
                "terrains": "dominic_newton.terrains", "viz": "dominic_newton.viz"}  # fmt: skip


def tree_modules() -> list[str]:
    """Every module of the source tree by the name it is installed under (``kernels/rewards.py`` is
    ``dominic_newton.kernels.rewards``)."""
    names = []
    for folder, package in INSTALLED_AS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            parts = parts[:-1] if parts[-1] == "__init__" else parts
            names.append(".".join((package, *parts)))
    return names


IMPORT_FROM_WHEEL = """
import importlib, json, sys
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in type(f).__module__.lower()]
sys.path[:] = [p for p in sys.path if p not in ("", ".")]
sys.path.insert(0, sys.argv[1])
found = {}
for name in json.loads(sys.argv[2]):
    found[name] = importlib.import_module(name).__file__
print(json.dumps(found))
"""


def test_the_wheel_holds_and_imports_every_module_of_the_tree(tmp_path):
    # built from a copy of what the package is made of, so that no build/ folder left in the checkout stands in
    source = tmp_path / "source"
    source.mkdir()
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy(ROOT / name, source)
    for folder in INSTALLED_AS:
        shutil.copytree(ROOT / folder, source / folder, ignore=shutil.ignore_patterns("__pycache__"))
    pip_wheel = [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(tmp_path)]
    built = subprocess.run([*pip_wheel, str(source)], capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stdout[-2000:] + built.stderr[-2000:]
    (wheel,) = tmp_path.glob("dominic_newton-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as zf:
        zf.extractall(site)
    modules = tree_modules()
    assert "dominic_newton.evaluation.reports" in modules and "dominic_newton.kernels.rewards" in modules
    proc = subprocess.run(
        [sys.executable, "-c", IMPORT_FROM_WHEEL, str(site), json.dumps(modules)],
        capture_output=True, text=True, cwd=tmp_path, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    found = json.loads(proc.stdout.splitlines()[-1])
    outside = {name: f for name, f in found.items() if not Path(f).resolve().is_relative_to(site.resolve())}
    assert not outside, f"imported from outside the wheel: {outside}"
    assert sorted(found) == sorted(modules)
