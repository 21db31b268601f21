"""`OnlineScorer` moved to `glk_env.metrics.online` (it is scoring, not a simulator adapter);
this module keeps the old import path working."""

from glk_env.metrics.online import OnlineScorer, interpolate_track

__all__ = ["OnlineScorer", "interpolate_track"]
