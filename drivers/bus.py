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
