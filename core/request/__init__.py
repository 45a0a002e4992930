"""Job requests: one pydantic model per job kind holding its fields, defaults, bounds and help, shared by
the CLI (flags built from the fields, :mod:`.flags`), the service (the models are its schema) and the
workers (``to_config()``). Importing this package imports no heavy dependency."""

from .augment import AugmentOptions, AugmentRequest, PlacementSample, SampleSpec, SimValidation
from .fields import SimTask, one_line

__all__ = [
    "AugmentOptions",
    "AugmentRequest",
    "PlacementSample",
    "SampleSpec",
    "SimTask",
    "SimValidation",
    "one_line",
]
