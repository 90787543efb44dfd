"""The synchronizer: phase algebra, clips, the per-character frame step and the crowd engine.

One file per concept, public names inside (this folder is private: :mod:`crowdsync`
re-exports what users need). Bottom up: ``algebra``, ``codes``, ``clips``, ``state``,
``planner``, ``weights``, ``warp``; the frame step's stages ``commands``, ``advance``,
``boundary``, ``evaluate`` and ``step`` (the pipeline); ``population`` (the frame over a
crowd), ``crowd`` (:class:`Crowd`), ``fast/`` (the compiled CPU frame), ``timeline``
(:func:`synchronize`), ``events``, ``shard``, ``controller``; ``validate`` checks host input
and ``naive`` is the crossfade clock the synchronization is compared with.
"""

from .. import _xla

_xla.apply()  # XLA:CPU flags and the compile cache, before the engine compiles anything
