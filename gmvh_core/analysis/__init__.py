"""Latent analysis and property estimation: embed, axis pairs, calibration, estimate, controls."""

from gmvh_core.analysis.pairs import PairScore, rank_axis_pairs

__all__ = ["PairScore", "rank_axis_pairs"]
