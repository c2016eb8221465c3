"""Dynamic parameter identification: excitation, base parameters, least squares, validation."""
