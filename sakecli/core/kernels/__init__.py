"""Compiled (numba) kernels of the numerical core, each tested against an exact oracle in ``tests/``."""
