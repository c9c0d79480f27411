"""Spectral as-rigid-as-possible deformation (paper §4): the Deformer, its options, poles and refinement."""
