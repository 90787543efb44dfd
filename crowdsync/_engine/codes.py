"""The integer codes of the engine, as named Python enums, each member with its message.

``Frame.status`` holds :class:`SlotStatus` values, ``Commands.entry`` :class:`Entry`
codes, ``Frame.footsteps`` a :class:`Footstep` bit set, and :func:`anomaly_flags` packs a
frame's anomaly booleans into one :class:`Anomaly` bit set per character. The enums are
``IntEnum``/``IntFlag``, so they compare equal to the raw codes in the arrays
(``frame.status == SlotStatus.ACTIVE``); ``member.message`` says what a code means
(``SlotStatus(int(frame.status[0, 1])).message``).

These classes are the one place the codes are written: the compiled CPU frame's C++ gets
them from here, generated into a header when it is built (``crowdsync._engine.fast``),
and refuses to load if the library it finds holds other values.
"""

from __future__ import annotations

import enum

import jax.numpy as jnp


def _member(cls, value: int, message: str = ""):
    obj = int.__new__(cls, value)
    obj._value_ = value
    obj.message = message
    return obj


class _Codes(enum.IntEnum):
    """Members written ``NAME = code, "message"``: the code is the value, the text ``.message``."""

    __new__ = _member


class _Flags(enum.IntFlag):
    """Bits written ``NAME = bit, "message"`` (a combination of bits has no message)."""

    __new__ = _member


class SlotStatus(_Codes):
    """What an action slot holds (``Frame.status``, ``int8[N, A]``)."""

    FREE = 0, "nothing: a start into this slot can be accepted"
    PENDING = 1, "a start waits for a step boundary at which it keeps every step compatible"
    ACTIVE = 2, "an action plays (fading in or at full activation)"
    STOPPING = 3, "an action fades out (a stop, or a non-cyclic clip near its end)"
    LEAVING = 4, "the activation reached zero; the action leaves the two frozen steps when it can"


class Entry(_Codes):
    """Where a started clip enters its element sequence (``Commands.entry``, ``int8[N, A]``).

    The names are the ``entry=`` strings of :class:`crowdsync.Start` and
    ``Crowd.commands`` in lower case (``Entry["SAME"]``, ``Entry.SAME.name.lower()``).
    """

    FIRST = 0, "element 0 (the paper's rule): the start waits for a step where it fits"
    # (a one-shot clip always enters at element 0, whatever its rule)
    BEST = 1, "a cyclic clip enters at the smallest element that joins now"
    SAME = 2, ("a cyclic clip enters at the element that joins now whose phases match the window's "
               "single supports on the most rows (ties to the smallest): it enters on the current foot")


class Footstep(_Flags):
    """Which foot landed or lifted this frame, from the combined support (``Frame.footsteps``)."""

    LEFT_LANDED = 1, "the left foot is on the ground now and was not at the previous frame"
    LEFT_LIFTED = 2, "the left foot left the ground this frame"
    RIGHT_LANDED = 4, "the right foot is on the ground now and was not at the previous frame"
    RIGHT_LIFTED = 8, "the right foot left the ground this frame"


class Anomaly(_Flags):
    """Something a frame reports instead of raising (inside jit nothing raises)."""

    RELEASED = 1, "rule 3 released a slot: it plays but adds no support constraint for a step"
    CLAMPED = 2, "a step duration was raised to min_step"
    OVERFLOW = 4, "more step boundaries than one frame handles: the rest of the time carries over"
    CUT = 8, "an idle step was cut short by a start"
    STOP_IGNORED = 16, "a stop reached a free, stopping or leaving slot and did nothing"
    RATE_CLAMPED = 32, "a non-positive or non-finite rate arrived and was clamped"
    DROPPED = 64, "a start was dropped (slot busy, stopped while pending, reset, max_start_delay)"


_FIELDS = (("released", Anomaly.RELEASED), ("clamped", Anomaly.CLAMPED), ("overflow", Anomaly.OVERFLOW),
           ("cut", Anomaly.CUT), ("stop_ignored", Anomaly.STOP_IGNORED),
           ("rate_clamped", Anomaly.RATE_CLAMPED))


def anomaly_flags(frame):
    """A frame's anomaly booleans packed into one :class:`Anomaly` bit set per character.

    Args:
      frame: a :class:`crowdsync.Frame` (any leading axes: ``[N]`` from ``Crowd.step``,
        ``[F, N]`` from ``Crowd.run``).

    Returns:
      ``uint8`` array with the frame's per-character shape; ``Anomaly(int(x))`` names the bits.
    """
    bits = jnp.zeros(jnp.shape(frame.released), jnp.uint8)
    for name, flag in _FIELDS:
        bits = bits | jnp.where(jnp.asarray(getattr(frame, name)), jnp.uint8(flag), jnp.uint8(0))
    dropped = jnp.any(jnp.asarray(frame.dropped), axis=-1)
    return bits | jnp.where(dropped, jnp.uint8(Anomaly.DROPPED), jnp.uint8(0))
