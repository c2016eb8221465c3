"""Build hook: each compiled extension carries the SHA-256 of the C sources it was built from.

pyproject.toml declares the extensions ([[tool.setuptools.ext-modules]]); this file only
adds ``-DPROPRIO_SOURCE_SHA256="<hex>"`` to each one's compile, a value a static table
cannot compute.  The module exports it as ``SOURCE_SHA256``, and its loader
(``estimator/kernels.py``, ``drivers/kernel.py``) compares it with the digest of the source
next to it: a module built from another source (a rebuild that failed, an old binary left
behind) is reported stale and not used.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from setuptools import setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent


def source_sha256(sources: list[str]) -> str:
    """SHA-256 (hex) of the sources' bytes, concatenated in the order given (paths relative to
    this directory); the loaders compute the same over their one source file."""
    h = hashlib.sha256()
    for s in sources:
        h.update((ROOT / s).read_bytes())
    return h.hexdigest()


class DigestBuildExt(build_ext):
    def build_extension(self, ext: Any) -> None:
        ext.define_macros = [*ext.define_macros, ("PROPRIO_SOURCE_SHA256", f'"{source_sha256(list(ext.sources))}"')]
        super().build_extension(ext)


setup(cmdclass={"build_ext": DigestBuildExt})
