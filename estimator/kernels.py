"""The compiled kernels of the cycle (:mod:`estimator._kernels`, C), when they are available.

``estimator/_kernels.c`` does the per-cycle small-vector arithmetic of the joint-state
builder, the momentum observer and the point-contact wrench map in one call each; the
Python implementations next to them are the reference, and run instead where the module
was not built (it is optional: a failed compile leaves the package working) or when the
environment sets ``PROPRIO_NO_KERNELS=1`` (read once, at import).  ``tests/test_kernels.py``
checks that both agree; ``proprio bench perf`` measures both in the same run.

A kernel copies its object's parameters (gains, friction, calibration, actuator geometry,
weights) at construction: they are fixed for the object's life, as the Python code treats
them (a live reload builds a new stage).
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from types import ModuleType
from typing import Iterator

DISABLED = os.environ.get("PROPRIO_NO_KERNELS", "").strip() not in ("", "0")

kernels: ModuleType | None
try:
    from estimator import _kernels as kernels
except ImportError:  # not built (no C compiler at install time): the Python reference runs
    kernels = None


def enabled() -> bool:
    """True if new estimator objects use the compiled kernels."""
    return kernels is not None and not DISABLED


@contextmanager
def reference() -> Iterator[None]:
    """Objects built inside use the Python reference implementations (the benchmark's
    same-run baseline, the tests' reference); the setting is read at construction."""
    global DISABLED
    before, DISABLED = DISABLED, True
    try:
        yield
    finally:
        DISABLED = before
