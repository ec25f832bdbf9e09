"""The production case with known answers: ICT's full head, every part remeshed, the whole warped.

ICT FaceKit's full head (../shared/data/ict-facekit/generic_neutral_mesh.obj: 26,719 vertices in
the 17 parts its README lists by vertex range) is cut into its parts (a triangle belongs to the
part of its first corner), each part is remeshed on its own (benchmarks/remesh.py: new vertices
ON the part's surface, new connectivity) and the whole is bent by the suite's smooth warp
(benchmarks.cases.smooth_warp). A static hat (a shell 0.8 cm off the top of the scalp) is added.
The known answer of a shape is ICT's own full-head shape carried through the same remesh and
warp: reference = W(p + d(p)) - W(p), d(p) read where each new vertex lies on the old surface.
The hat's answer is 0.

Feature points: each FDP of tests/data/ict_full.landmarks.json goes to the nearest new vertex of
its own part along that part's surface (benchmarks.cases.surface_landmarks).

The source is the shipped sample (configs/sample/ict_face.glb: ICT's face region and eyeballs,
53 shapes). Roles on the target: skin (face, head and neck, mouth socket, eye sockets, gums and
tongue: the interior extension moves what has no honest surface), rigid with the source's eyes
(eyeballs), rigid with no source part (teeth, tooth by tooth), follow (lacrimal fluid, eye blend,
eye occlusion, eyelashes) and static (the hat).

``python -m benchmarks.head --write`` stores a small version (~15 % of every part) in
benchmarks/data/ict_head_small.npz for the tests (CI then needs no fast-simplification).
"""

from __future__ import annotations

import argparse
import json
import tarfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from fmc_pipeline.cloning.clone import Face, PartPair
from fmc_pipeline.geometry import vertex_normals
from fmc_pipeline.io import read_face
from fmc_pipeline.landmarks import fitting_fdps, load_landmarks

from .cases import CACHE, smooth_warp, surface_landmarks
from .remesh import Remeshed

ROOT = Path(__file__).resolve().parents[1]
ICT = ROOT.parent / "shared" / "data" / "ict-facekit"
EXPRESSIONS = ICT / "ICT-FaceKit_FaceXModel_expressions-all.tar.xz"
SAMPLE = ROOT / "configs" / "sample"
FULL_LANDMARKS = ROOT / "tests" / "data" / "ict_full.landmarks.json"
SMALL = ROOT / "benchmarks" / "data" / "ict_head_small.npz"

# ICT FaceKit's README: the 17 geometries of the full head by vertex range [start, end)
PARTS = {
    "Face": (0, 9409), "HeadNeck": (9409, 11248), "MouthSocket": (11248, 13294),
    "EyeSocketLeft": (13294, 13678), "EyeSocketRight": (13678, 14062),
    "GumsTongue": (14062, 17039), "Teeth": (17039, 21451),
    "EyeballLeft": (21451, 23021), "EyeballRight": (23021, 24591),
    "LacrimalFluidLeft": (24591, 24795), "LacrimalFluidRight": (24795, 24999),
    "EyeBlendLeft": (24999, 25023), "EyeBlendRight": (25023, 25047),
    "EyeOcclusionLeft": (25047, 25199), "EyeOcclusionRight": (25199, 25351),
    "EyelashesLeft": (25351, 26035), "EyelashesRight": (26035, 26719),
}
ROLES = {"EyeballLeft": "rigid", "EyeballRight": "rigid", "Teeth": "rigid",
         "LacrimalFluidLeft": "follow", "LacrimalFluidRight": "follow",
         "EyeBlendLeft": "static", "EyeBlendRight": "static",  # ICT's never move
         "EyeOcclusionLeft": "follow", "EyeOcclusionRight": "follow",
         "EyelashesLeft": "follow", "EyelashesRight": "follow", "Hat": "static"}
# the sample's eyeballs: vertices 9409.. (1570 each; matched to the head's by side)
SAMPLE_EYES = (np.arange(9409, 10979), np.arange(10979, 12549))
HAT_OFFSET = 0.8  # cm off the scalp
SHAPES = ["jawOpen", "mouthClose", "eyeBlink_L", "eyeBlink_R", "mouthFunnel", "mouthPucker",
          "mouthSmile_L", "jawLeft", "browInnerUp_L"]


@lru_cache(maxsize=1)
def full_head():
    """ICT's full head: points (26,719, 3), triangles (T, 3)."""
    head = read_face(ICT / "generic_neutral_mesh.obj").mesh
    return np.asarray(head.points), head.triangles()


def _obj_points(text: str) -> np.ndarray:
    rows = [line.split()[1:4] for line in text.splitlines() if line.startswith("v ")]
    return np.array(rows, dtype=np.float64)


@lru_cache(maxsize=None)
def head_shape(name: str) -> np.ndarray:
    """(26,719, 3) ICT's own full-head deltas of ``name``: the loose OBJ in ../shared/data when
    there is one, else the member of ICT's expressions archive (cached as .npy)."""
    neutral, _ = full_head()
    loose = ICT / f"{name}.obj"
    if loose.exists():
        points = np.asarray(read_face(loose).mesh.points)
    else:
        cached = CACHE / f"head_{name}.npy"
        if cached.exists():
            points = np.load(cached)
        else:
            with tarfile.open(EXPRESSIONS) as archive:
                points = _obj_points(archive.extractfile(f"FaceXModel/{name}.obj").read()
                                     .decode())
            CACHE.mkdir(parents=True, exist_ok=True)
            np.save(cached, points)
    if points.shape != neutral.shape:
        raise ValueError(f"{name}: {len(points)} vertices, not ICT's full head")
    return points - neutral


def part_meshes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per part: its vertices of the full head (global indices) and its triangles in them."""
    points, triangles = full_head()
    owner = np.zeros(len(points), dtype=np.int64)
    for k, (start, end) in enumerate(PARTS.values()):
        owner[start:end] = k
    out = {}
    for k, name in enumerate(PARTS):
        own = triangles[owner[triangles[:, 0]] == k]
        out[name] = (np.unique(own), own)
    return out


def remesh_parts(share: float, seed: int = 9) -> dict[str, Remeshed]:
    """Every part remeshed to about ``share`` of its vertices (at least 60), hosts and
    barycentric coordinates on the part's own triangles (local indices)."""
    from .remesh import remesh

    points, _ = full_head()
    out = {}
    for k, (name, (vertices, triangles)) in enumerate(part_meshes().items()):
        local = np.searchsorted(vertices, triangles)
        count = max(60, int(round(share * len(vertices))))
        out[name] = remesh(points[vertices], local, count, seed=seed + k)
    return out


@dataclass
class HeadCase:
    """The production case: source and target faces, target parts and roles, known answers."""

    source: Face
    target: Face
    parts: list[PartPair]
    shapes: list[tuple[str, np.ndarray]]
    reference: dict[str, np.ndarray]
    groups: dict[str, np.ndarray]  # target part name -> vertices
    fit_fdps: tuple[str, ...]
    source_closure_landmarks: dict[str, int]

    @property
    def skin(self) -> np.ndarray:
        """The face part's vertices: where the suite's other cases score motion (their skin)."""
        return self.groups["Face"]

    @property
    def interior(self) -> np.ndarray:
        """The mouth's inside (socket, gums and tongue, teeth): moved by the interior steps,
        which take the mouth's corners from the feature points too."""
        return np.concatenate([self.groups[n] for n in ("MouthSocket", "GumsTongue", "Teeth")])


def _hat(remeshed: Remeshed) -> tuple[np.ndarray, np.ndarray]:
    """A shell HAT_OFFSET off the top of the head-and-neck part (its upper third)."""
    points, triangles = remeshed.points, remeshed.triangles
    top = points[:, 1] > np.quantile(points[:, 1], 2 / 3)
    kept = triangles[top[triangles].all(axis=1)]
    used = np.unique(kept)
    normals = vertex_normals(points, triangles)[used]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    outward = np.sign(np.einsum("ij,ij->i", normals, points[used] - points.mean(axis=0)).sum())
    return points[used] + outward * HAT_OFFSET * normals, np.searchsorted(used, kept)


def build(remeshed: dict[str, Remeshed], shapes=SHAPES, warp=smooth_warp) -> HeadCase:
    """The case from per-part remeshes (:func:`remesh_parts` or the stored small one)."""
    head_points, _ = full_head()
    full_marks = dict(load_landmarks(FULL_LANDMARKS).points)
    meshes = part_meshes()
    points, triangles, groups, landmarks, samplers = [], [], {}, {}, {}
    offset = 0
    for name, new in remeshed.items():
        vertices, own = meshes[name]
        local = np.searchsorted(vertices, own)
        points.append(new.points)
        triangles.append(new.triangles + offset)
        groups[name] = np.arange(offset, offset + len(new.points))
        mine = {f: int(np.searchsorted(vertices, v)) for f, v in full_marks.items()
                if v in set(vertices.tolist())}
        if mine:
            found = surface_landmarks(new, head_points[vertices], local, mine, len(vertices))
            landmarks.update({f: v + offset for f, v in found.items()})
        samplers[name] = (new, vertices, local)
        offset += len(new.points)
    hat_points, hat_triangles = _hat(remeshed["HeadNeck"])
    points.append(hat_points)
    triangles.append(hat_triangles + offset)
    groups["Hat"] = np.arange(offset, offset + len(hat_points))
    neutral = np.vstack(points)
    warped = warp(neutral)

    def carried(deltas: np.ndarray) -> np.ndarray:
        moved = [new.sample(local, deltas[vertices]) for new, vertices, local in samplers.values()]
        moved.append(np.zeros_like(hat_points))
        shifted = neutral + np.vstack(moved)
        return warp(shifted) - warped

    sample = read_face(SAMPLE / "ict_face.glb")
    source_marks = load_landmarks(SAMPLE / "ict_face.landmarks.json")
    left_x = warped[groups["EyeballLeft"], 0].mean()
    first_left = (sample.mesh.points[SAMPLE_EYES[0], 0].mean() > 0) == (left_x > 0)
    source_parts = {"EyeballLeft": SAMPLE_EYES[0 if first_left else 1],
                    "EyeballRight": SAMPLE_EYES[1 if first_left else 0]}
    by_name = {s.name: np.asarray(s.deltas) for s in sample.blendshapes}
    target_parts = {name: groups[name] for name in ROLES}
    parts = [PartPair(name, role=ROLES[name]) for name in ROLES]
    return HeadCase(
        Face(np.asarray(sample.mesh.points), sample.mesh.triangles(), dict(source_marks.points),
             source_parts, "source"),
        Face(warped, np.vstack(triangles), landmarks, target_parts, "head"),
        parts, [(n, by_name[n]) for n in shapes],
        {n: carried(head_shape(n)) for n in shapes}, groups, fitting_fdps(source_marks),
        dict(source_marks.points))


def store_small(path: Path = SMALL, share: float = 0.15, seed: int = 9) -> Path:
    """Write the small version's remeshes (points, triangles, hosts, barycentric per part)."""
    arrays = {}
    for name, new in remesh_parts(share, seed).items():
        arrays[f"{name}.points"] = new.points
        arrays[f"{name}.triangles"] = new.triangles.astype(np.int32)
        arrays[f"{name}.host"] = new.host.astype(np.int32)
        arrays[f"{name}.barycentric"] = new.barycentric
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


def stored_small(path: Path = SMALL) -> dict[str, Remeshed]:
    with np.load(path) as stored:
        return {name: Remeshed(stored[f"{name}.points"], stored[f"{name}.triangles"]
                               .astype(np.int64), stored[f"{name}.host"].astype(np.int64),
                               stored[f"{name}.barycentric"]) for name in PARTS}


def export(folder: Path, share: float = 0.6, seed: int = 9,
           remeshed: dict[str, Remeshed] | None = None) -> list[Path]:
    """Write the production target for the command line: ``head.obj`` (one ``g`` group per
    part, the hat included) and ``head.landmarks.json``; configs/head.yaml clones onto it.
    ``remeshed``: given parts (the stored small version) instead of remeshing."""
    case = build(remeshed or remesh_parts(share, seed), shapes=[])
    folder.mkdir(parents=True, exist_ok=True)
    owner = np.empty(len(case.target.points), dtype=object)
    for name, vertices in case.groups.items():
        owner[vertices] = name
    lines = [(f"# ICT FaceKit's full head (MIT), every part remeshed to {share:.0%}, warped: "
              "python -m benchmarks.head --export")]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in case.target.points]
    triangles = case.target.triangles
    for name in case.groups:
        lines.append(f"g {name}")
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles[owner[triangles[:, 0]]
                                                                          == name]]
    obj = folder / "head.obj"
    obj.write_text("\n".join(lines) + "\n")
    marks = folder / "head.landmarks.json"
    marks.write_text(json.dumps({"version": 1, "mesh": "head", "comment": "benchmarks/head.py: "
                                 "each FDP of ICT's full head at the nearest new vertex of its "
                                 "part", "points": case.target.landmarks}, indent=1) + "\n")
    return [obj, marks]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="the production case's files")
    parser.add_argument("--write", action="store_true", help="store the small version")
    parser.add_argument("--export", type=Path, metavar="FOLDER",
                        help="write head.obj and head.landmarks.json (configs/head.yaml)")
    args = parser.parse_args()
    if args.write:
        print(store_small())
    if args.export:
        for path in export(args.export):
            print(path)
