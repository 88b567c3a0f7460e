"""undercloth: naked body shape under clothing from 3D scan sequences."""

__version__ = "0.1.0"
