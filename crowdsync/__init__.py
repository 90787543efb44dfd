"""crowdsync: support-phase synchronization of blended motions for crowds, on JAX.

The public API is this module; everything else is private.
"""

from . import _xla  # noqa: F401  (must run before JAX initialises its CPU backend)
from ._algebra import COMBINE_TABLE as COMBINE_TABLE
from ._algebra import Phase as Phase
from ._algebra import combine as combine
from ._algebra import combine_all as combine_all
from ._algebra import compatible as compatible
from ._motion import FootJoints as FootJoints
from ._motion import Motion as Motion
from ._sequence import Clip as Clip
from ._sequence import ClipLibrary as ClipLibrary
from ._sequence import make_clip as make_clip

__version__ = "0.1.0"
