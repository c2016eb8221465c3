"""proprio: a proprioceptive force-estimation gateway.

CAN joint signals -> a Pinocchio model-based estimator -> the tip wrench on Zenoh.
The installed package maps the repository's top-level folders to subpackages
(``proprio.drivers`` is ``drivers/``, ``proprio.core`` is ``core/``, ...); this
folder holds only the root: the version and the ``proprio`` command (``cli``).
"""

__version__ = "0.2.0"
