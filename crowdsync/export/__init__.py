"""Files out: posed characters as BVH, glTF or USD, and the synchronized play table.

:func:`export_characters` poses chosen characters with the rotation stage, plants their
feet with the support constraints, and writes one file per character;
:func:`write_play_table` writes what an engine needs to play the synchronized crowd
itself (per frame and slot: clip, motion time, weight).
"""

from ._write import (
    CHUNK as CHUNK,
    FORMATS as FORMATS,
    STAGES as STAGES,
    export_characters as export_characters,
)
from ._bvh import (
    write_bvh as write_bvh,
)
from ._gltf import (
    write_gltf as write_gltf,
)
from ._usd import (
    write_usd as write_usd,
)
from ._table import (
    read_play_table as read_play_table,
    write_play_table as write_play_table,
)
