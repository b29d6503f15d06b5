"""ALTER: a residual coordination head on a frozen single-arm diffusion policy (reproduction)."""

__version__ = "0.1.0"
