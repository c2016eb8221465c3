"""The reference robot installations (YAML, URDF, DBC) shipped as package data."""
