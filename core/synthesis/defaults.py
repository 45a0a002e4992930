"""Defaults of generating a motion's frames, defined once.

:class:`~.actions.ActionConfig`, the CLI's flags, the request parser (:mod:`dockanywhere.core.request`)
and the service's request schema take their defaults from here. Nothing but the standard library is
imported: the CLI's parser and the API read these values without the method's dependencies.
"""

from __future__ import annotations

#: a motion's frame count follows its new path's length (else it keeps the source's)
SCALE_FRAMES = False
#: a motion whose frame count (the source's, or the scaled one) would make the end effector jump at
#: a new dock gets the fewest more frames that do not (else the dock is refused)
GROW_FRAMES = True
#: the largest end-effector step allowed, as a multiple of the source's largest
MAX_STEP_FACTOR = 2.0
