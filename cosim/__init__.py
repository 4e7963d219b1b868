"""FMI 2.0 / SSP 1.0 co-simulation master; ``cosim.sweep(spec)`` runs a sweep spec."""

from .sweep import sweep

__all__ = ["sweep"]
