"""A multi-mesh glTF avatar built from ICT FaceKit's parts (../shared/data/ict-facekit), and one
run that clones its skin, follow, rigid and static meshes at once.

The avatar (every part its own glTF mesh and node; authored in centimetres, each node scaling by
0.01 and standing 1.6 m up, as a game avatar's head does):

=========  ==================================================  ======================
mesh       from                                                role in the run
=========  ==================================================  ======================
skin       ICT's face (M_Face), remeshed (the stored 2k remesh  skin (cloned)
           of benchmarks/data for tests, any size here)
eyeLeft    M_ScleraLeft + M_IrisLeft                           rigid (the source's eye)
eyeRight   M_ScleraRight + M_IrisRight                         rigid (the source's eye)
teeth      M_Teeth                                             rigid (tooth by tooth)
occlusion  M_EyeOcclusion (the thin shadow strips on the lids)  follow
hat        a closed box above the head                         static
=========  ==================================================  ======================

Every mesh also carries the avatar's own ``jawOpen`` (ICT's jawOpen.obj, sampled on the remesh):
a cloned ``jawOpen`` replaces it, and the report says so.

    python -m benchmarks.multimesh [--skin-vertices 4000] [--json benchmarks/results/multimesh.json]
    python -m benchmarks.multimesh --usd   # the same avatar as one USD stage (build_usd_avatar)

prints per mesh: vertices, role, the largest motion of each shape (static: exactly 0), and the
world-space bounding boxes of the GLB and the USD output, read back (they must agree).
"""

from __future__ import annotations

import argparse
import json
import time
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml

from fmc_pipeline.io import ReadOptions, read_face, write_face
from fmc_pipeline.landmarks.io import write_landmarks
from fmc_pipeline.model import BlendShape, FaceAsset, Landmarks, Mesh

from .cases import SKIN, RemeshedIct, complete, stored_remesh

REPO = Path(__file__).resolve().parents[1]
ICT = REPO.parent / "shared" / "data" / "ict-facekit"
SAMPLE = REPO / "configs" / "sample"
PARTS = {"eyeLeft": ["M_ScleraLeft", "M_IrisLeft"], "eyeRight": ["M_ScleraRight", "M_IrisRight"],
         "teeth": ["M_Teeth"], "occlusion": ["M_EyeOcclusion"]}
ROLES = {"skin": "skin", "eyeLeft": "rigid", "eyeRight": "rigid", "teeth": "rigid",
         "occlusion": "follow", "hat": "static"}
SHAPES = ["jawOpen", "eyeBlink_L", "eyeLookOut_L"]
CENTIMETRE = 0.01
HEAD_HEIGHT = 1.6  # m: where the avatar's nodes put the head


def _submesh(mesh: Mesh, groups: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(vertex indices of ``mesh``, triangles local to them) of some OBJ groups."""
    vertices = np.unique(np.concatenate([mesh.groups[g] for g in groups]))
    local = np.full(mesh.vertex_count, -1, dtype=np.int64)
    local[vertices] = np.arange(len(vertices))
    triangles = local[mesh.triangles()]
    return vertices, triangles[(triangles >= 0).all(axis=1)]


def _hat(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed box 4 cm above the top of the head, as wide as the head."""
    low, high = points.min(axis=0), points.max(axis=0)
    centre = np.array([(low[0] + high[0]) / 2, high[1] + 6.0, (low[2] + high[2]) / 2])
    size = np.array([high[0] - low[0], 4.0, high[2] - low[2]])
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return (corners - 0.5) * size + centre, faces


@lru_cache(maxsize=1)
def _head():
    """ICT's full head with its own jawOpen (read once per process: tests build several)."""
    return read_face(ICT / "generic_neutral_mesh.obj",
                     ReadOptions(blendshapes={"jawOpen": ICT / "jawOpen.obj"}))


@lru_cache(maxsize=1)
def _stored_skin() -> RemeshedIct:
    return stored_remesh()


def build_avatar(folder: Path, skin: RemeshedIct | None = None) -> dict:
    """Write ``avatar.gltf`` (+ .bin) and ``avatar.landmarks.json`` into ``folder``; returns
    {"gltf", "landmarks", "meshes": {name: vertex count}}."""
    skin = skin or _stored_skin()
    head = _head()
    head_jaw = head.blendshapes[0].deltas
    own_jaw = {"skin": dict(skin.shapes)["jawOpen"]}
    pieces = [("skin", np.asarray(skin.remeshed.points), np.asarray(skin.remeshed.triangles))]
    for name, groups in PARTS.items():
        vertices, triangles = _submesh(head.mesh, groups)
        pieces.append((name, head.mesh.points[vertices], triangles))
        own_jaw[name] = head_jaw[vertices]
    hat_points, hat_faces = _hat(head.mesh.points[head.mesh.groups["M_Face"]])
    pieces.append(("hat", hat_points, hat_faces))
    own_jaw["hat"] = np.zeros_like(hat_points)

    points, triangles, ranges, start = [], [], [], 0
    for name, pts, tris in pieces:
        points.append(pts)
        triangles.append(tris + start)
        ranges.append((name, np.arange(start, start + len(pts))))
        start += len(pts)
    all_points, all_triangles = np.vstack(points), np.vstack(triangles)
    mesh = Mesh(all_points, np.full(len(all_triangles), 3), all_triangles.reshape(-1),
                name="avatar")
    jaw = np.vstack([own_jaw[name] for name, _, _ in pieces])
    gltf = folder / "avatar.gltf"
    write_face(gltf, FaceAsset(mesh, (BlendShape("jawOpen", jaw),)), {"pieces": ranges})
    # the nodes place each part: centimetres to metres, the head 1.6 m up
    document = json.loads(gltf.read_text())
    for node in document["nodes"]:
        node.update(scale=[CENTIMETRE] * 3, translation=[0.0, HEAD_HEIGHT, 0.0])
    gltf.write_text(json.dumps(document))

    # the skin's feature points, and the pupils on the eyes (ICT's own, in OBJ order)
    marks = dict(skin.landmarks)
    full = json.loads((REPO / "tests" / "data" / "ict_full.landmarks.json").read_text())["points"]
    offsets = dict(ranges)
    for fdp in ("3.5", "3.6"):
        for eye in ("eyeLeft", "eyeRight"):
            vertices = _submesh(head.mesh, PARTS[eye])[0]
            if fdp in full and full[fdp] in vertices:
                marks[fdp] = int(offsets[eye][np.searchsorted(vertices, full[fdp])])
    landmarks = folder / "avatar.landmarks.json"
    write_landmarks(landmarks, Landmarks(marks),
                    comment="ICT FaceKit parts as a multi-mesh avatar: benchmarks/multimesh.py")
    return {"gltf": gltf, "landmarks": landmarks,
            "meshes": {name: len(indices) for name, indices in ranges}}


EYES_OFFSET = 1.0  # cm: the USD avatar's eyes sit under their own Xform, this far forward


def build_usd_avatar(folder: Path, skin: RemeshedIct | None = None) -> dict:
    """The same avatar as one USD stage, ``avatar.usda``: centimetres (``metersPerUnit``
    0.01), Y-up, defaultPrim ``/Avatar`` (a SkelRoot standing 1.6 m up), a Mesh prim per
    part, the eyes under their own ``Eyes`` Xform (EYES_OFFSET forward, their points back by
    as much), every mesh but the hat with its own ``jawOpen`` BlendShape on one Skeleton and
    SkelAnimation. Written with usd-core directly (not this project's writer). Returns as
    :func:`build_avatar` does, with "usd" for the stage and "gltf" for the same avatar as glTF."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    built = build_avatar(folder, skin)
    avatar = read_face(built["gltf"])
    jaw = dict((s.name, s.deltas) for s in avatar.blendshapes)["jawOpen"]
    lift = np.array([0.0, HEAD_HEIGHT / CENTIMETRE, 0.0])
    path = folder / "avatar.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, CENTIMETRE)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    root = UsdSkel.Root.Define(stage, "/Avatar")
    root.AddTranslateOp().Set(Gf.Vec3d(*lift.tolist()))
    stage.SetDefaultPrim(root.GetPrim())
    skeleton = UsdSkel.Skeleton.Define(stage, "/Avatar/Skel")
    animation = UsdSkel.Animation.Define(stage, "/Avatar/Skel/Anim")
    animation.CreateBlendShapesAttr(Vt.TokenArray(["jawOpen"]))
    animation.CreateBlendShapeWeightsAttr(Vt.FloatArray([0.0]))
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets(
        [animation.GetPath()])
    eyes = Sdf.Path("/Avatar/Eyes")
    triangles = avatar.mesh.triangles()
    for name, vertices in avatar.document.mesh_pieces():  # the glTF's order: skin first
        if name.startswith("eye") and not stage.GetPrimAtPath(eyes):
            UsdGeom.Xform.Define(stage, eyes).AddTranslateOp().Set(
                Gf.Vec3d(0.0, 0.0, EYES_OFFSET))
        under = eyes if name.startswith("eye") else root.GetPath()
        shift = np.array([0.0, 0.0, EYES_OFFSET]) if name.startswith("eye") else np.zeros(3)
        local = np.full(avatar.mesh.vertex_count, -1)
        local[vertices] = np.arange(len(vertices))
        own = local[triangles[np.isin(triangles[:, 0], vertices)]]
        mesh = UsdGeom.Mesh.Define(stage, under.AppendChild(name))
        points = avatar.mesh.points[vertices] / CENTIMETRE - lift - shift
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(own)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(own.reshape(-1).astype(np.int32)))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        if name == "hat":
            continue
        shape = UsdSkel.BlendShape.Define(stage, mesh.GetPath().AppendChild("jawOpen"))
        shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(
            (jaw[vertices] / CENTIMETRE).astype(np.float32)))
        binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
        binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
        binding.CreateBlendShapesAttr(Vt.TokenArray(["jawOpen"]))
        binding.CreateBlendShapeTargetsRel().SetTargets([shape.GetPath()])
    stage.GetRootLayer().Save()
    return {**built, "usd": path}


def build_obj_avatar(folder: Path, skin: RemeshedIct | None = None) -> dict:
    """The same avatar as one OBJ, ``avatar.obj``: an ``o`` object per part, in world-space
    centimetres (OBJ says nothing of units), no shapes. Returns as :func:`build_avatar` does,
    with "obj" for the file."""
    built = build_avatar(folder, skin)
    avatar = read_face(built["gltf"])
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in (avatar.mesh.points / CENTIMETRE).tolist()]
    triangles = avatar.mesh.triangles() + 1
    for name, vertices in avatar.document.mesh_pieces():
        lines.append(f"o {name}")
        lines += [f"f {a} {b} {c}" for a, b, c in
                  triangles[np.isin(triangles[:, 0] - 1, vertices)].tolist()]
    path = folder / "avatar.obj"
    path.write_text("\n".join(lines) + "\n")
    return {**built, "obj": path}


SOURCE_LEFT_EYE = "9409:10979"
EYE_TURN = 12.0  # degrees: how far write_turning_source's left eye turns on eyeLookOut_L


def write_turning_source(folder: Path) -> Path:
    """The shipped ICT sample with a left eye that turns: its eyeLookOut_L also turns the left
    eyeball EYE_TURN degrees about the vertical through its centre (ICT's own shapes never move
    the eyeballs, so a rigid eye would have nothing to follow). Returns the GLB written."""
    source = read_face(SAMPLE / "ict_face.glb")
    start, stop = (int(x) for x in SOURCE_LEFT_EYE.split(":"))
    eye = source.mesh.points[start:stop]
    centre = (eye.min(axis=0) + eye.max(axis=0)) / 2
    angle = np.radians(EYE_TURN)
    turn = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0],
                     [-np.sin(angle), 0, np.cos(angle)]])
    shapes = []
    for shape in source.blendshapes:
        deltas = shape.deltas
        if shape.name == "eyeLookOut_L":
            deltas = deltas.copy()
            deltas[start:stop] = (eye - centre) @ turn.T + centre - eye
        shapes.append(BlendShape(shape.name, deltas, shape.metadata))
    path = folder / "turning_source.glb"
    write_face(path, FaceAsset(source.mesh, tuple(shapes), source.path, source.format,
                               source.document, source.metadata))
    return path


SOURCE_MESHES = {"face": "0:9409", "eyeLeft": SOURCE_LEFT_EYE, "eyeRight": "10979:12549"}
SOURCE_ROLES = {"face": "skin", "eyeLeft": "rigid", "eyeRight": "rigid"}


def write_split_source(folder: Path, source: Path | None = None) -> Path:
    """The ICT sample (or ``source``) as a GLB of three meshes, SOURCE_MESHES (the face region
    and the two eyeballs, its README's vertex ranges): a multi-mesh source, whose eyes the
    role rules must find (source.auto_roles) as the hand-written part ranges name them."""
    face = read_face(source or SAMPLE / "ict_face.glb")
    pieces = [(name, np.arange(*(int(x) for x in span.split(":"))))
              for name, span in SOURCE_MESHES.items()]
    path = folder / "split_source.glb"
    write_face(path, FaceAsset(face.mesh, face.blendshapes), {"pieces": pieces})
    return path


def write_config(folder: Path, built: dict, outputs=("out/avatar.glb", "out/avatar.usda"),
                 shapes=SHAPES, source: Path | None = None) -> Path:
    """The one run: skin cloned, the eyes rigid with the source's eyes, the teeth rigid tooth by
    tooth, the eye occlusion following the skin, the hat static (onto the USD or OBJ avatar
    when ``built`` has one; from ``source``, default the shipped ICT sample)."""
    config = {"version": 1,
              "source": {"path": str(source or SAMPLE / "ict_face.glb"),
                         "landmarks": str(SAMPLE / "ict_face.landmarks.json"),
                         "include": list(shapes)},
              "target": {"path": built.get("usd", built.get("obj", built["gltf"])).name,
                         "landmarks": built["landmarks"].name},
              "parts": [{"name": "eyeLeft", "source": [SOURCE_LEFT_EYE], "target": ["eyeLeft"]},
                        {"name": "eyeRight", "source": ["10979:12549"], "target": ["eyeRight"]},
                        {"name": "teeth", "target": ["teeth"]},
                        {"name": "occlusion", "target": ["occlusion"], "role": "follow"},
                        {"name": "hat", "target": ["hat"], "role": "static"}],
              "outputs": [{"path": p} for p in outputs]}
    path = folder / "config.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def world_boxes(path: Path) -> dict[str, list[list[float]]]:
    """Per mesh, the world-space (min, max) corners as the file's own reader places it."""
    boxes = {}
    if path.suffix == ".usda":
        from pxr import Usd, UsdGeom

        stage = Usd.Stage.Open(str(path))
        cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), ["default"])
        scale = UsdGeom.GetStageMetersPerUnit(stage)
        for prim in stage.Traverse():
            if prim.IsA(UsdGeom.Mesh):
                box = cache.ComputeWorldBound(prim).ComputeAlignedRange()
                boxes[prim.GetName()] = [[v * scale for v in box.GetMin()],
                                         [v * scale for v in box.GetMax()]]
        return boxes
    asset = read_face(path)
    for name, indices in asset.mesh.groups.items():
        if "/" not in name:
            points = asset.mesh.points[indices]
            boxes[name] = [points.min(axis=0).tolist(), points.max(axis=0).tolist()]
    return boxes


def roles_check() -> list[tuple[str, str, str, str, str]]:
    """(head, part, role chosen by hand, role found, why) for every part of the small
    production head (benchmarks/head.py) and of ICT's raw full head (its OBJ cut by the
    README's vertex ranges): where the role rules of cloning/roles.py were chosen; and, as a
    source, the shipped ICT sample cut into its face and eyeballs (SOURCE_MESHES)."""
    from fmc_pipeline.cloning.roles import default_roles
    from fmc_pipeline.landmarks import load_landmarks

    from .head import PARTS as HEAD_PARTS
    from .head import ROLES as HEAD_ROLES
    from .head import build, stored_small

    rows = []
    case = build(stored_small(), shapes=["jawOpen"])
    target = case.target
    for name, choice in default_roles(target.points, target.triangles, case.groups,
                                      target.landmarks).items():
        rows.append(("production (small)", name, HEAD_ROLES.get(name, "skin"), choice.role,
                     choice.reason))
    head = _head()
    marks = load_landmarks(REPO / "tests" / "data" / "ict_full.landmarks.json").points
    meshes = {n: np.arange(a, b) for n, (a, b) in HEAD_PARTS.items()}
    for name, choice in default_roles(head.mesh.points, head.mesh.triangles(), meshes,
                                      marks).items():
        rows.append(("raw full head", name, HEAD_ROLES.get(name, "skin"), choice.role,
                     choice.reason))
    # the source side (source.auto_roles): the shipped ICT sample cut into its three meshes
    sample = read_face(SAMPLE / "ict_face.glb")
    marks = load_landmarks(SAMPLE / "ict_face.landmarks.json").points
    meshes = {n: np.arange(*(int(x) for x in span.split(":")))
              for n, span in SOURCE_MESHES.items()}
    for name, choice in default_roles(sample.mesh.points, sample.mesh.triangles(), meshes,
                                      marks).items():
        rows.append(("ICT sample as a source", name, SOURCE_ROLES[name], choice.role,
                     choice.reason))
    return rows


def main(argv=None) -> int:
    from fmc_pipeline.config import load_config
    from fmc_pipeline.pipeline import run

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skin-vertices", type=int, default=0,
                        help="remesh ICT's face to this many vertices (default: the stored 2k)")
    parser.add_argument("--folder", type=Path, default=REPO / "benchmarks" / "results" /
                        "multimesh")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--usd", action="store_true",
                        help="the avatar as one USD stage (build_usd_avatar), not glTF")
    parser.add_argument("--roles", action="store_true",
                        help="only the role rules on the production and the raw full head")
    args = parser.parse_args(argv)
    if args.roles:
        rows = roles_check()
        print("| head | part | by hand | found | why |\n|---|---|---|---|---|")
        for row in rows:
            print("| " + " | ".join(row) + " |")
        print(f"{sum(r[2] == r[3] for r in rows)} of {len(rows)} parts as chosen by hand")
        return 0
    args.folder.mkdir(parents=True, exist_ok=True)
    skin = None
    if args.skin_vertices:
        from .cases import ict
        from .remesh import remesh

        data = ict()
        skin = complete(remesh(data.points[:SKIN], data.skin_triangles, args.skin_vertices))
    built = (build_usd_avatar if args.usd else build_avatar)(args.folder, skin)
    started = time.perf_counter()
    report = run(load_config(write_config(args.folder, built)))
    seconds = time.perf_counter() - started
    out = read_face(args.folder / "out" / "avatar.glb")
    shapes = {s.name: s.deltas for s in out.blendshapes}
    glb, usd = (world_boxes(args.folder / "out" / f"avatar.{s}") for s in ("glb", "usda"))
    rows = {}
    print("| mesh | vertices | role | " + " | ".join(f"{n} max motion (mm)" for n in shapes)
          + " | GLB vs USD box (mm) |")
    print("|---" * (4 + len(shapes)) + "|")
    for name, count in built["meshes"].items():
        vertices = out.mesh.groups[name]
        motion = {n: float(np.linalg.norm(d[vertices], axis=1).max() * 1000)
                  for n, d in shapes.items()}
        box = float(np.abs(np.array(glb[name]) - np.array(usd[name])).max() * 1000)
        rows[name] = {"vertices": count, "role": ROLES[name], "max_motion_mm": motion,
                      "box_difference_mm": box, "box_m": glb[name]}
        print(f"| {name} | {count} | {ROLES[name]} | "
              + " | ".join(f"{motion[n]:.2f}" for n in shapes) + f" | {box:.4f} |")
    print(f"one run, {len(shapes)} shapes: {seconds:.1f} s; replaced the avatar's own "
          f"{report['replaced_target_blendshapes']}")
    if args.json:
        args.json.write_text(json.dumps({"seconds": seconds, "meshes": rows,
                                         "replaced": report["replaced_target_blendshapes"]},
                                        indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
