"""The single-phase boost rectifier: models, simulator, DQ controllers and power-quality metrics."""
