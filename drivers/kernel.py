"""The compiled ingest (:mod:`drivers._ingest`, C), when it is available.

``drivers/_ingest.c`` does the per-frame work of :class:`drivers.ingest.FrameIngest` —
receive from the socket, decode by the DBC plan, check the counter, write the store — in
one call, without a ``can.Message`` per frame.  The Python implementation stays the
reference and runs where the module was not built (it is optional, like
:mod:`estimator._kernels`) or when the environment sets ``PROPRIO_NO_KERNELS=1`` (read
once, at import).  ``tests/test_ingest_kernel.py`` checks that both agree frame by frame.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from types import ModuleType
from typing import Iterator

DISABLED = os.environ.get("PROPRIO_NO_KERNELS", "").strip() not in ("", "0")

kernel_module: ModuleType | None
try:
    from drivers import _ingest as kernel_module
except ImportError:  # not built (no C compiler at install time): the Python reference runs
    kernel_module = None


def kernels_disabled() -> bool:
    """True if new ingests use the Python implementation (``PROPRIO_NO_KERNELS``, or inside :func:`reference`)."""
    return DISABLED


@contextmanager
def reference() -> Iterator[None]:
    """Ingests built inside use the Python reference (the benchmark's same-run baseline); the
    setting is read at construction."""
    global DISABLED
    before, DISABLED = DISABLED, True
    try:
        yield
    finally:
        DISABLED = before
