"""The compiled kernels of the cycle (:mod:`estimator._kernels`, C), when they are available.

``estimator/_kernels.c`` does the per-cycle small-vector arithmetic of the joint-state
builder, the momentum observer and the point-contact wrench map in one call each; the
Python implementations next to them are the reference, and run instead where the module
was not built (it is optional: a failed compile leaves the package working), where it is
stale, or when the environment sets ``PROPRIO_NO_KERNELS=1`` (read once, at import).
``tests/test_kernels.py`` checks that both agree; ``proprio bench perf`` measures both in
the same run.

Stale: the module was built from another ``_kernels.c`` than the one beside this file (a
rebuild that failed left the old binary; a binary copied from elsewhere).  The build
compiles the source's SHA-256 into the module (``setup.py``), compared here at import with
the source's; a module without it is compared by modification time.  A stale module is not
used: its arithmetic is not the source's.  Without the source beside this file nothing is
compared (a wheel carries the source it was built from).  :func:`announce` says once per
process what runs and why (the daemon calls it at start-up); :func:`status` is the
daemon's status entry.

A kernel copies its object's parameters (gains, friction, calibration, actuator geometry,
weights) at construction: they are fixed for the object's life, as the Python code treats
them (a live reload builds a new stage).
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

NAME = "proprio.estimator._kernels"
SOURCE = Path(__file__).with_name("_kernels.c")
FIX = "rebuild it: pip install -e . (make venv does so after a C source changed); it needs a C compiler and Python's headers, and pip's output shows the compiler's error"

_log = logging.getLogger(__name__)


def check_build(load: Callable[[], ModuleType], source: Path, name: str = NAME) -> tuple[ModuleType | None, str, str]:
    """(the module or None if it must not be used, state, reason) of a compiled module and the
    C source it should have been built from.  State ``compiled`` (reason ""), ``missing`` (not
    built, or it does not load) or ``stale``; the reason names the module and the fix."""
    try:
        mod = load()
    except ModuleNotFoundError:
        return None, "missing", f"{name} is not built (no C compiler or Python headers at install, or its compile failed): the Python reference runs; {FIX}"
    except ImportError as e:
        return None, "missing", f"{name} does not load ({e}): the Python reference runs; {FIX}"
    try:
        text = source.read_bytes()
    except OSError:  # no source beside the loader (an install without it): nothing to compare
        return mod, "compiled", ""
    built = getattr(mod, "SOURCE_SHA256", None)
    if built is not None:
        if built != hashlib.sha256(text).hexdigest():
            return None, "stale", f"{name} was built from another {source.name} than {source}: not used, the Python reference runs; {FIX}"
        return mod, "compiled", ""
    binary = getattr(mod, "__file__", None)
    if binary is not None and os.stat(binary).st_mtime < source.stat().st_mtime:
        return None, "stale", f"{name} ({binary}) is older than {source}: not used, the Python reference runs; {FIX}"
    return mod, "compiled", ""


DISABLED = os.environ.get("PROPRIO_NO_KERNELS", "").strip() not in ("", "0")

kernels: ModuleType | None
kernels, _built, _reason = check_build(lambda: importlib.import_module(NAME), SOURCE)
STATE, REASON = _built, _reason  # state: compiled | missing | stale | disabled
if DISABLED:
    STATE, REASON = "disabled", "PROPRIO_NO_KERNELS is set: the Python reference runs" + ("" if _built == "compiled" else f" ({NAME} is {_built} as well)")
_announced = False


def enabled() -> bool:
    """True if new estimator objects use the compiled kernels."""
    return kernels is not None and not DISABLED


def status() -> dict[str, str]:
    """``{"state": compiled | missing | stale | disabled, "reason": one line, "" if compiled}``."""
    return {"state": STATE, "reason": REASON}


def announce(log: logging.Logger = _log) -> None:
    """Say once per process why the compiled kernels are not used: a warning if the module is
    missing or stale (naming it and the fix), info if ``PROPRIO_NO_KERNELS`` disabled them."""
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
    """Objects built inside use the Python reference implementations (the benchmark's
    same-run baseline, the tests' reference); the setting is read at construction."""
    global DISABLED
    before, DISABLED = DISABLED, True
    try:
        yield
    finally:
        DISABLED = before
