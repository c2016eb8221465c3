"""Open any python-can interface from the config, with receive filters for the configured ids.

On ``socketcan`` the filters are applied by the kernel (frames with other ids
never reach Python); on other interfaces python-can filters in software.
"""

from __future__ import annotations

from typing import Any

import can


def open_bus(interface: str, channel: str, bitrate: int | None = None, can_filters: list[dict[str, Any]] | None = None, **kwargs: Any) -> can.BusABC:
    """Open a bus; raises ``can.CanError``/``OSError`` (with the interface's message) on failure."""
    params: dict[str, Any] = {"interface": interface, "channel": channel, **kwargs}
    if bitrate is not None and interface not in ("virtual", "socketcan"):
        params["bitrate"] = bitrate
    if can_filters:
        params["can_filters"] = can_filters
    return can.Bus(**params)
