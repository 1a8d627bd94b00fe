"""Packages: layers and sim from the checkout, and kb/ installed as the package layers.scenarios
(its folders as its subpackages), so that an installed copy carries the shipped scenarios."""

from pathlib import Path

from setuptools import find_packages, setup

KB = Path(__file__).parent / "kb"
shipped = ["layers.scenarios"] + sorted(f"layers.scenarios.{d.name}" for d in KB.iterdir()
                                        if d.is_dir() and not d.name.startswith((".", "_")))

setup(packages=find_packages(include=["layers", "layers.*", "sim", "sim.*"]) + shipped,
      package_dir={"layers.scenarios": "kb"})
