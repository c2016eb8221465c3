"""Bringing a new arm: ``proprio init`` writes a first config, DBC and simulator block from a URDF."""
