"""Open any python-can interface from the config, with receive filters for the configured ids.

Filters are handed to python-can only where they are applied below Python
(``socketcan``: by the kernel, frames with other ids never reach the process).
Elsewhere python-can would filter in software inside ``recv``, and a
non-blocking ``recv(0)`` returns ``None`` at the first filtered-out frame even
when good frames wait behind it, which would stall the per-cycle drain under
unrelated traffic; there the ingest does the filtering itself (counted as
``unknown_id``).
"""

from __future__ import annotations

from typing import Any

import can

# interfaces whose python-can driver applies can_filters below Python
KERNEL_FILTERING_INTERFACES = frozenset({"socketcan"})


def open_bus(interface: str, channel: str, bitrate: int | None = None, can_filters: list[dict[str, Any]] | None = None, **kwargs: Any) -> can.BusABC:
    """Open a bus; raises ``can.CanError``/``OSError`` (with the interface's message) on failure."""
    params: dict[str, Any] = {"interface": interface, "channel": channel, **kwargs}
    if bitrate is not None and interface not in ("virtual", "socketcan"):
        params["bitrate"] = bitrate
    if can_filters and interface in KERNEL_FILTERING_INTERFACES:
        params["can_filters"] = can_filters
    return can.Bus(**params)


def interface_is_up(interface: str, channel: str) -> bool | None:
    """For ``socketcan``: whether the network interface is up (sysfs: the IFF_UP flag
    and an operstate that is not down; sysfs ``flags`` never shows IFF_RUNNING, and
    vcan reports operstate ``unknown`` when up).  None where this cannot be told."""
    if interface != "socketcan":
        return None
    base = f"/sys/class/net/{channel}"
    try:
        with open(f"{base}/flags") as f:
            flags = int(f.read().strip(), 16)
        with open(f"{base}/operstate") as f:
            oper = f.read().strip()
    except (OSError, ValueError):
        return False  # no such interface
    return bool(flags & 0x1) and oper not in ("down", "lowerlayerdown", "notpresent")
