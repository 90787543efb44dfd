"""Motion data: files to clips.

Readers for BVH and ASF/AMC captures, the skeleton conventions (feet, leg length,
mirroring, the normalized pose frame), support detection (which foot stands when, the
phases a :class:`crowdsync.Clip` is cut into) and the built-in procedural clips.

Everything here runs on the host once per clip; what comes out (a :class:`Motion`, a
:class:`crowdsync.Clip`) is what the synchronizer and :mod:`crowdsync.pose` consume.
"""

from ._motion import (
    FootJoints as FootJoints,
    Motion as Motion,
)
from ._bvh import (
    CMU_UNIT as CMU_UNIT,
    MotionFileError as MotionFileError,
    parse_bvh as parse_bvh,
    read_bvh as read_bvh,
)
from ._asfamc import (
    read_asf_amc as read_asf_amc,
)
from ._skeleton import (
    NormalizedMotion as NormalizedMotion,
    find_feet as find_feet,
    heading_of as heading_of,
    leg_length as leg_length,
    mirror_motion as mirror_motion,
    normalize as normalize,
)
from ._contacts import (
    PHASE_COLORS as PHASE_COLORS,
    ContactCalibration as ContactCalibration,
    calibrate_contacts as calibrate_contacts,
    contact_agreement as contact_agreement,
    detect_contacts as detect_contacts,
    detect_phases as detect_phases,
    displacement_contacts as displacement_contacts,
    extract_cycle as extract_cycle,
    format_phases as format_phases,
    phases_from_contacts as phases_from_contacts,
    plot_phases as plot_phases,
    print_phases as print_phases,
    soft_contacts as soft_contacts,
)
from ._generate import (
    builtin_clips as builtin_clips,
    builtin_contacts as builtin_contacts,
    builtin_library as builtin_library,
    builtin_motions as builtin_motions,
)
