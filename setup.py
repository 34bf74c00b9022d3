"""The package's modules, found rather than listed: every package under dominic_newton/, and kernels/, terrains/ and
viz/ with their subpackages installed as dominic_newton.kernels, .terrains and .viz (so that no generic top-level name
lands in site-packages). Everything else is in pyproject.toml; tests/test_packaging.py builds the wheel and imports
every module of the tree from it."""

from setuptools import find_packages, setup

MAPPED = {"dominic_newton.kernels": "kernels", "dominic_newton.terrains": "terrains", "dominic_newton.viz": "viz"}
packages = find_packages(include=["dominic_newton", "dominic_newton.*"])
for name, folder in MAPPED.items():
    packages += [name, *(f"{name}.{sub}" for sub in find_packages(folder))]
setup(packages=packages, package_dir={"dominic_newton": "dominic_newton", **MAPPED})
