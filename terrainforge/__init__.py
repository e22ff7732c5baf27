"""terrainforge: reconstruct the support geometry a G1 motion implies, from contact evidence alone."""

__version__ = "0.1.0"
