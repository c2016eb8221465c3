"""The gateway daemon: scheduling, wiring, Zenoh I/O, status and the CLI."""
