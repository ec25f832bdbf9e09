"""Build the shipped sample source face, configs/sample/ict_face.glb, from ICT FaceKit (MIT).

The sample is ICT's face region (vertices 0..9408) and both eyeballs (21451..24590), in the OBJ's
vertex order, with ICT's 53 expression shapes (the list in vertex_indices.json) from
ICT-FaceKit_FaceXModel_expressions-all.tar.xz, as one glTF mesh: positions float32, no normal
deltas, and offsets below 1 micrometre (1e-4 scene units, ICT is in cm) set to zero so that the
shapes are stored sparse (ICT's shapes carry numerical noise on most vertices). Run from the
repository root with ../shared/data beside it:

    python tools/make_sample.py [path/to/ict-facekit]

It also writes configs/sample/mediapipe_face.usda, the target as an annotated USD asset.
"""

from __future__ import annotations

import json
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

from fmc_pipeline.io import ReadOptions, read_face, write_face
from fmc_pipeline.landmarks import load_landmarks
from fmc_pipeline.model import BlendShape, FaceAsset, Mesh

GROUPS = ["M_Face", "M_ScleraLeft", "M_IrisLeft", "M_ScleraRight", "M_IrisRight"]
ROOT = Path(__file__).resolve().parents[1]
NOISE = 1e-4


def main(argv: list[str]) -> int:
    data = Path(argv[1]) if len(argv) > 1 else ROOT.parent / "shared" / "data" / "ict-facekit"
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(data / "ICT-FaceKit_FaceXModel_expressions-all.tar.xz") as archive:
            archive.extractall(tmp, filter="data")
        folder = Path(tmp) / "FaceXModel"
        names = json.loads((folder / "vertex_indices.json").read_text())["expressions"]
        shapes = {name: folder / f"{name}.obj" for name in names}
        asset = read_face(folder / "generic_neutral_mesh.obj",
                          ReadOptions(mesh=GROUPS, blendshapes=shapes))
    mesh = asset.mesh
    shapes = tuple(BlendShape(s.name, np.where(np.linalg.norm(s.deltas, axis=1, keepdims=True)
                                               > NOISE, s.deltas, 0.0)) for s in asset.blendshapes)
    sample = FaceAsset(Mesh(mesh.points, mesh.face_vertex_counts, mesh.face_vertex_indices,
                            "ict_face", {}, None), shapes)
    out = ROOT / "configs" / "sample" / "ict_face.glb"
    write_face(out, sample, {"normal_deltas": False})
    sys.stdout.write(f"wrote {out}: {mesh.vertex_count} vertices, {len(asset.blendshapes)} shapes, "
                     f"{out.stat().st_size / 1e6:.1f} MB\n")
    write_usd_target()
    return 0


def write_usd_target() -> None:
    """configs/sample/mediapipe_face.usda: the MediaPipe OBJ as a USD asset whose mesh carries
    its feature points (fmc:landmarks:*), the way an annotated studio asset would."""
    sample = ROOT / "configs" / "sample"
    target = read_face(sample / "mediapipe_face.obj")
    points = load_landmarks(sample / "mediapipe_face.landmarks.json").points
    out = sample / "mediapipe_face.usda"
    write_face(out, FaceAsset(target.mesh, metadata={"landmarks": points}))
    sys.stdout.write(f"wrote {out}: {target.mesh.vertex_count} vertices, {len(points)} FDPs\n")


if __name__ == "__main__":
    sys.exit(main(sys.argv))
