"""Recordings: columnar traffic data and its loaders (CitySim CSV, Argoverse 2, synthetic)."""

from glk_env.data.av2 import av2_track_ids, read_av2, read_av2_map
from glk_env.data.citysim import read_citysim
from glk_env.data.io import load_recording
from glk_env.data.lanes_from_tracks import lanes_from_tracks
from glk_env.data.lanes_json import read_lanes, write_lanes
from glk_env.data.recording import Recording

__all__ = [
    "Recording",
    "av2_track_ids",
    "lanes_from_tracks",
    "load_recording",
    "read_av2",
    "read_av2_map",
    "read_citysim",
    "read_lanes",
    "write_lanes",
]
