"""Defaults of parsing a source into segments, defined once.

:class:`~.segments.SegmentConfig`, the CLI's flags, the request parser (:mod:`dockanywhere.core.request`)
and the service's request schema take their defaults from here. Only the standard library and the
vocabulary are imported: the CLI's parser and the API read these values without the method's
dependencies.
"""

from __future__ import annotations

from ..vocabulary import Anchor

#: a skill is the frames whose end effector is within this distance of the stage's anchor (m)
THRESHOLD_M = 0.1
#: where the stage's anchor is
ANCHOR = Anchor.CONTACT
#: extend a skill back over the fine motion that ends the approach (bounded; see segments)
FINE_MOTION = True
