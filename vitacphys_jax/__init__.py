"""vitacphys-jax: ViTacPhys physical-property prediction in JAX/Flax, with an MJX simulated lab."""

__version__ = "0.1.0"
