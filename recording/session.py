"""Session metadata stored in every recording: what produced it and from which inputs.

Each MCAP file starts with a ``proprio.session`` metadata record (effective
config as JSON, SHA-256 of the URDF and the DBC, project version, start time,
who recorded) and carries the URDF and DBC themselves as attachments, so a
recording can be replayed on a machine that has neither file.
"""

from __future__ import annotations

import hashlib
import json
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

METADATA_NAME = "proprio.session"
URDF_ATTACHMENT = "robot.urdf"
DBC_ATTACHMENT = "signals.dbc"


def project_version() -> str:
    """The version of the package that made the recording (``proprio.__version__``)."""
    from proprio import __version__

    return __version__


@dataclass
class SessionInfo:
    """:param config_plain: the effective config as plain data (``gateway.config.to_plain``).
    :param recorder: what wrote the file (``proprio run`` or ``proprio record``)."""

    config_plain: dict[str, Any]
    recorder: str
    start_time_ns: int = field(default_factory=time.time_ns)
    attachments: dict[str, bytes] = field(default_factory=dict)
    digests: dict[str, str] = field(default_factory=dict)

    @classmethod
    def from_config(cls, config_plain: dict[str, Any], recorder: str) -> SessionInfo:
        """Digest and attach the URDF and DBC the config names, where they are readable here."""
        info = cls(config_plain, recorder)
        for key, name, path in (
            ("urdf", URDF_ATTACHMENT, config_plain.get("robot", {}).get("urdf")),
            ("dbc", DBC_ATTACHMENT, config_plain.get("can", {}).get("dbc")),
        ):
            if not path:
                continue
            p = Path(path)
            try:
                data = p.read_bytes()
            except OSError:
                info.digests[key + "_sha256"] = "unavailable"
                continue
            info.attachments[name] = data
            info.digests[key + "_sha256"] = hashlib.sha256(data).hexdigest()
        return info

    def metadata(self, file_index: int) -> dict[str, str]:
        """The ``proprio.session`` record (MCAP metadata values are strings)."""
        return {
            "project": "proprio",
            "version": project_version(),
            "recorder": self.recorder,
            "host": socket.gethostname(),
            "start_time_ns": str(self.start_time_ns),
            "start_time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.start_time_ns / 1e9)),
            "file_index": str(file_index),
            "robot": str(self.config_plain.get("robot", {}).get("name", "")),
            "estimator": str(self.config_plain.get("estimator", {}).get("kind", "")),
            "config_json": json.dumps(self.config_plain, allow_nan=False),
            **self.digests,
        }
