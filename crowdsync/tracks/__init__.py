"""Simulator tracks: a crowd simulator's agent paths, played by the synchronized crowd.

Read ``agent,time,x,y[,heading]`` files, other simulators' tables, Parquet (or JuPedSim's
SQLite output), turn each agent's
speed into stand / walk / run commands with :class:`crowdsync.LocomotionController`, and
play them frame by frame with the strides in pace with the tracks (:func:`stride_share`
measures it); :mod:`crowdsync.export` writes the result.
"""

from ._read import (
    KNOWN as KNOWN,
    read_jupedsim as read_jupedsim,
    read_tracks as read_tracks,
    write_tracks as write_tracks,
)
from ._pace import (
    pace_speeds as pace_speeds,
    stride_advance as stride_advance,
    stride_share as stride_share,
    track_path as track_path,
)
from ._samples import (
    TracksReport as TracksReport,
    tracks_from_samples as tracks_from_samples,
)
from ._tracks import (
    TrackPlay as TrackPlay,
    Tracks as Tracks,
    from_simulator as from_simulator,
    plan_headings as plan_headings,
    play_tracks as play_tracks,
    to_simulator as to_simulator,
)
