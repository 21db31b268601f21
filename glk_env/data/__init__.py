"""Recordings: columnar traffic data and its loaders (CitySim CSV, Argoverse 2, synthetic)."""

from glk_env.data.recording import Recording

__all__ = ["Recording"]
