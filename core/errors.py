"""The project's exception tree, documented in one place.

ProprioError
├── ConfigError      a configuration file is wrong; carries the key path.  The CLI
│                    prints it as one line and exits with code 2.
├── DataError        an input file holds nothing the command can use (e.g. replay of a
│                    file that is no recording); the CLI prints one line, exit code 1.
└── WireFormatError  a Zenoh payload does not match the documented layout.
ModelError           the robot model (URDF, closed chain) cannot be built or used;
                     defined in ``proprio.estimator.errors`` (the ground imports
                     nothing of ours), re-exported here.  The CLI exits 2 on it.

Nothing in the per-cycle hot path raises: faults there are reported as status
flags and counters (see ``proprio.core.status``).
"""

from __future__ import annotations

from proprio.estimator.errors import ModelError

__all__ = ["ProprioError", "ConfigError", "DataError", "ModelError", "WireFormatError"]


class ProprioError(Exception):
    """Base class of every error this project raises on purpose."""


class ConfigError(ProprioError):
    """A configuration value is wrong.

    :param key: dotted key path of the offending value, e.g. ``joints[2].actuator.kind``.
    :param message: what was expected and what was found.
    """

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        self.message = message
        msg, where = _one_line(message), _one_line(key)  # printed as one line: e.g. a YAML error's caret diagram
        super().__init__(f"config error at '{where}': {msg}" if key else f"config error: {msg}")


def _one_line(text: str) -> str:
    if len((text + "x").splitlines()) == 1:  # no line break at all: unchanged
        return text
    return " ".join(ln.strip() for ln in text.splitlines() if ln.strip())


class DataError(ProprioError):
    """An input file (a recording, a bus log) holds no data the command can use."""


class WireFormatError(ProprioError):
    """A payload received on Zenoh does not follow the documented binary layout."""
