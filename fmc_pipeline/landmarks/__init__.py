"""Feature points: the landmark file format, plausibility checks and automatic detection.

One module per job:

* :mod:`.io` - the v1 file format (``schemas/landmarks.v1.schema.json``): load, validate against a
  mesh, write. Everything imported from ``fmc_pipeline.landmarks`` before this became a package
  is re-exported here, so existing imports keep working.
* :mod:`.checks` - geometric plausibility of a file on its mesh (sides, midline, lip/lid order).
* :mod:`.detect` - MediaPipe Face Mesh on renders of the mesh, back-projected to vertices
  (optional extra ``[detect]``).
* :mod:`.edit` - ``landmarks edit``: see and fix the points in a web browser (optional extra
  ``[edit]``).
"""

from .io import (
    FORMAT_VERSION,
    IGNORED_FDPS,
    OPTIONAL_FDPS,
    REQUIRED_FDPS,
    SCHEMA_NAME,
    fitting_fdps,
    landmarks_schema,
    load_landmarks,
    validate_landmarks,
    write_landmarks,
)

__all__ = [
    "FORMAT_VERSION",
    "IGNORED_FDPS",
    "OPTIONAL_FDPS",
    "REQUIRED_FDPS",
    "SCHEMA_NAME",
    "fitting_fdps",
    "landmarks_schema",
    "load_landmarks",
    "validate_landmarks",
    "write_landmarks",
]
