"""Validity and quality flags carried with every published sample (a bit field, u16 on the wire).

``VALID`` is set only when none of the invalidating flags is set; informational
flags (``TARED``, ``LATE``) do not invalidate.
"""

from __future__ import annotations

from enum import IntFlag


class Flags(IntFlag):
    VALID = 1 << 0
    STALE_JOINT = 1 << 1  # a joint's newest frame is older than can.stale_after_ms (mask names which)
    BUS_FAULT = 1 << 2  # the CAN bus reported errors, is down, or is being reopened
    NUMERIC_FAULT = 1 << 3  # NaN/inf in the pipeline; the estimator was reset; values are zeroed
    ILL_CONDITIONED = 1 << 4  # Jacobian condition number above estimator.wrench.max_condition
    WARMING_UP = 1 << 5  # the estimator has not yet run estimator.warmup_ms
    SENSOR_FAULT = 1 << 6  # a sensor frame carried a fault bit in its status signal
    NO_DATA = 1 << 7  # a joint has never been received
    TARED = 1 << 8  # informational: a tare offset is applied
    LATE = 1 << 9  # informational: the cycle that produced this sample missed its deadline


INVALIDATING = Flags.STALE_JOINT | Flags.BUS_FAULT | Flags.NUMERIC_FAULT | Flags.ILL_CONDITIONED | Flags.WARMING_UP | Flags.SENSOR_FAULT | Flags.NO_DATA


# every flag as a plain int, for the per-cycle code (IntFlag operators cost ~1 µs each there)
VALID_BIT = int(Flags.VALID)
STALE_JOINT_BIT = int(Flags.STALE_JOINT)
BUS_FAULT_BIT = int(Flags.BUS_FAULT)
NUMERIC_FAULT_BIT = int(Flags.NUMERIC_FAULT)
ILL_CONDITIONED_BIT = int(Flags.ILL_CONDITIONED)
WARMING_UP_BIT = int(Flags.WARMING_UP)
SENSOR_FAULT_BIT = int(Flags.SENSOR_FAULT)
NO_DATA_BIT = int(Flags.NO_DATA)
TARED_BIT = int(Flags.TARED)
LATE_BIT = int(Flags.LATE)
_INVALIDATING = int(INVALIDATING)


def finalize(flags: int) -> int:
    """Set or clear VALID from the invalidating flags (on plain ints)."""
    flags &= ~VALID_BIT
    if not flags & _INVALIDATING:
        flags |= VALID_BIT
    return flags


def describe(flags: int) -> list[str]:
    return [f.name.lower() for f in Flags if flags & int(f) and f.name]
