"""The estimator's error: its model cannot be built.

Defined on the ground because the estimator imports nothing else of the project;
``proprio.core.errors`` re-exports it as a branch of the one exception tree.
"""


class ModelError(Exception):
    """The robot model cannot be built from the given description (URDF, joints, tip frame)."""
