"""Defaults of dock and placement sampling, defined once.

:class:`~.proposals.SampleSpec` and :class:`~.placements.PlacementSpec`, the CLI's flags, the request
parser (:mod:`dockanywhere.core.request`) and the service's request schema all take their defaults
from here. Only the standard library is imported: the CLI's parser and the API read these values
without the method's dependencies.
"""

from __future__ import annotations

#: the seed of dock sampling, placement sampling and planning
SEED = 0

#: (new base-object distance) / (source distance), lo and hi
DISTANCE_RATIO: tuple[float, float] = (0.85, 1.15)
#: rotation of the base about the object, degrees lo and hi
BEARING_DEG: tuple[float, float] = (-20.0, 20.0)
#: heading offset on top of the bearing rotation, degrees lo and hi
YAW_DEG: tuple[float, float] = (-15.0, 15.0)
#: dock proposals per source episode when no budget is given: this many per wanted dock
PROPOSALS_PER_DOCK = 25

#: radius of the disc a sampled object displacement lies in (m)
PLACEMENT_XY_M = 0.05
#: a sampled object turns within +- this many degrees
PLACEMENT_YAW_DEG = 30.0
#: placement draws per dock when no budget is given: this many per wanted placement
DRAWS_PER_PLACEMENT = 10
