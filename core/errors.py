"""The error a whole augmentation job raises when it cannot produce a dataset.

It lives apart from the driver (:mod:`.augment`) so that the simulator's validation and the merge of
a job's parts raise it without importing the augmentation, and the worker sorts it without loading
the robot model.
"""

from __future__ import annotations


class AugmentError(ValueError):
    """The job cannot produce a dataset; the message is one line naming why."""
