"""The package sources laid out as the wheel installs them, for tools that walk files.

The installed package ``proprio`` maps the repository's top-level folders to its
subpackages ([tool.setuptools.package-dir] in pyproject.toml).  An editable
install resolves them through an import hook that static tools (import-linter's
graph builder, mypy) do not run, so they are given this tree instead: a
temporary folder ``proprio/...`` of symbolic links to the repository's files.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def package_dirs() -> dict[str, Path]:
    """Every installed package's source folder, by dotted name (``proprio.core.config`` → core/config)."""
    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapping: dict[str, str] = setuptools["package-dir"]
    out: dict[str, Path] = {}
    for package in setuptools["packages"]:
        if package in mapping:
            out[package] = REPO / mapping[package]
        else:  # a subpackage of a mapped one: the folder of that name under its parent's
            parent, _, leaf = package.rpartition(".")
            out[package] = out[parent] / leaf
    return out


def stage(dest: Path) -> dict[Path, Path]:
    """Link every package's ``.py`` files under ``dest`` in the installed layout; staged → real path."""
    links: dict[Path, Path] = {}
    for package, source in package_dirs().items():
        target = dest.joinpath(*package.split("."))
        target.mkdir(parents=True, exist_ok=True)
        for f in sorted(source.glob("*.py")):
            os.symlink(f, target / f.name)
            links[target / f.name] = f
    return links


def unstage(text: str, dest: Path, links: dict[Path, Path]) -> str:
    """``text`` with every staged file path replaced by its path in the repository."""
    for staged in sorted(links, key=lambda p: -len(str(p))):
        text = text.replace(str(staged), os.path.relpath(links[staged], REPO))
        text = text.replace(os.path.relpath(staged, dest), os.path.relpath(links[staged], REPO))
    return text
