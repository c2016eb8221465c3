"""The core every tool shares: config, build, wire format, the fixed-rate loop, Zenoh I/O, the exception tree.

It imports only the ground (``proprio.drivers``, ``proprio.estimator``); nothing
of the application (``proprio.gateway``, the CLI) nor the tools around it.
"""
