"""The compiled ingest (:mod:`drivers._ingest`, C), when it is available.

``drivers/_ingest.c`` does the per-frame work of :class:`drivers.ingest.FrameIngest` —
receive from the socket, decode by the DBC plan, check the counter, write the store — in
one call, without a ``can.Message`` per frame.  The Python implementation stays the
reference and runs where the module was not built (it is optional, like
:mod:`estimator._kernels`), where it is stale, or when the environment sets
``PROPRIO_NO_KERNELS=1`` (read once, at import).  ``tests/test_ingest_kernel.py`` checks
that both agree frame by frame.

Stale, as in :mod:`estimator.kernels` (whose check this repeats: the two ground packages
import nothing of each other): built from another ``_ingest.c`` than the one beside this
file, by the SHA-256 the build compiles in (``setup.py``) if the module exports it
(``SOURCE_SHA256``), else by modification time; a stale module is not used.  Without the
source beside this file nothing is compared.  :func:`announce` says once per process what
runs and why (the daemon calls it at start-up); :func:`status` is the daemon's status entry.
"""

from __future__ import annotations

import hashlib
import importlib
import logging
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

NAME = "proprio.drivers._ingest"
SOURCE = Path(__file__).with_name("_ingest.c")
FIX = "rebuild it: pip install -e . (make venv does so after a C source changed); it needs a C compiler and Python's headers, and pip's output shows the compiler's error"

_log = logging.getLogger(__name__)


def check_build(load: Callable[[], ModuleType], source: Path, name: str = NAME) -> tuple[ModuleType | None, str, str]:
    """(the module or None if it must not be used, state, reason) of a compiled module and the
    C source it should have been built from.  State ``compiled`` (reason ""), ``missing`` (not
    built, or it does not load) or ``stale``; the reason names the module and the fix."""
    try:
        mod = load()
    except ModuleNotFoundError:
        return None, "missing", f"{name} is not built (no C compiler or Python headers at install, or its compile failed): the Python ingest runs; {FIX}"
    except ImportError as e:
        return None, "missing", f"{name} does not load ({e}): the Python ingest runs; {FIX}"
    try:
        text = source.read_bytes()
    except OSError:  # no source beside the loader (an install without it): nothing to compare
        return mod, "compiled", ""
    built = getattr(mod, "SOURCE_SHA256", None)
    if built is not None:
        if built != hashlib.sha256(text).hexdigest():
            return None, "stale", f"{name} was built from another {source.name} than {source}: not used, the Python ingest runs; {FIX}"
        return mod, "compiled", ""
    binary = getattr(mod, "__file__", None)
    if binary is not None and os.stat(binary).st_mtime < source.stat().st_mtime:
        return None, "stale", f"{name} ({binary}) is older than {source}: not used, the Python ingest runs; {FIX}"
    return mod, "compiled", ""


DISABLED = os.environ.get("PROPRIO_NO_KERNELS", "").strip() not in ("", "0")

kernel_module: ModuleType | None
kernel_module, _built, _reason = check_build(lambda: importlib.import_module(NAME), SOURCE)
STATE, REASON = _built, _reason  # state: compiled | missing | stale | disabled
if DISABLED:
    STATE, REASON = "disabled", "PROPRIO_NO_KERNELS is set: the Python ingest runs" + ("" if _built == "compiled" else f" ({NAME} is {_built} as well)")
_announced = False


def kernels_disabled() -> bool:
    """True if new ingests use the Python implementation (``PROPRIO_NO_KERNELS``, or inside :func:`reference`)."""
    return DISABLED


def status() -> dict[str, str]:
    """``{"state": compiled | missing | stale | disabled, "reason": one line, "" if compiled}``."""
    return {"state": STATE, "reason": REASON}


def announce(log: logging.Logger = _log) -> None:
    """Say once per process why the compiled ingest is not used: a warning if the module is
    missing or stale (naming it and the fix), info if ``PROPRIO_NO_KERNELS`` disabled it."""
    global _announced
    if _announced:
        return
    _announced = True
    if STATE == "disabled":
        log.info("%s", REASON)
    elif STATE != "compiled":
        log.warning("%s", REASON)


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
