"""The augmentation job: read -> parse -> propose docks -> feasibility / replan -> synthesize ->
write, with a report of what was accepted, refused and why.

:func:`augment` runs a whole dataset (:mod:`.run`); :class:`EpisodeAugmenter` does one source
episode (:mod:`.episode`), so a queue can fan a job out per episode and assemble after;
:func:`augment_validated` keeps only the outputs that succeed in the simulator.
"""

from ..errors import AugmentError
from .config import AugmentConfig, check_placement_names, robot_config_from_attrs
from .episode import Accepted, EpisodeAugmenter, Result, run_source_episode
from .run import ResultSink, augment, augment_validated, run_pooled, run_streamed

__all__ = [
    "Accepted",
    "AugmentConfig",
    "AugmentError",
    "EpisodeAugmenter",
    "Result",
    "ResultSink",
    "augment",
    "augment_validated",
    "check_placement_names",
    "robot_config_from_attrs",
    "run_pooled",
    "run_source_episode",
    "run_streamed",
]
