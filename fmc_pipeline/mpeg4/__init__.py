"""MPEG-4 Face and Body Animation tables (ISO/IEC 14496-2): FAPs, FDPs, FAPUs, visemes.

Values follow the project's reference /work/shared/MPEG4-FBA.md (sections A-D2); entries it
flags as unverified are marked in the modules' comments.
"""

from .faps import FAPS, MIRROR_NEGATES, UNITS, Fap, fap_by_name, mirrored
from .fapstream import (
    ExpressionFap,
    FapFrame,
    FapStream,
    VisemeFap,
    format_fap,
    parse_fap,
    read_fap,
    write_fap,
)
from .fapu import AU, Fapu, compute_fapu
from .fdps import (
    FDP_IDS,
    FDPS,
    FMC_CANDIDATES,
    FMC_EXCLUDED,
    GROUP_SIZES,
    Fdp,
    is_fdp_id,
    standard_order,
)
from .playback import (
    ROTATION_FAPS,
    ShapeBinding,
    authored_displacement,
    parse_shape_metadata,
    rotations,
    stream_weights,
)
from .visemes import (
    BLEND_MAX,
    EXPRESSIONS,
    VISEMES,
    Expression,
    Viseme,
    expression_weights,
    viseme_weights,
)

__all__ = [
    "AU", "BLEND_MAX", "EXPRESSIONS", "FAPS", "FDPS", "FDP_IDS", "FMC_CANDIDATES", "FMC_EXCLUDED",
    "GROUP_SIZES", "MIRROR_NEGATES", "UNITS", "VISEMES", "Expression", "Fap", "Fapu", "Fdp",
    "Viseme", "compute_fapu", "expression_weights", "fap_by_name", "is_fdp_id", "mirrored",
    "standard_order", "viseme_weights",
    # FAP streams (fapstream) and playback on blendshapes (playback)
    "ExpressionFap", "FapFrame", "FapStream", "ROTATION_FAPS", "ShapeBinding", "VisemeFap",
    "authored_displacement", "format_fap", "parse_fap", "parse_shape_metadata", "read_fap",
    "rotations", "stream_weights", "write_fap",
]
