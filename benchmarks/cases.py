"""The benchmark cases, each built reproducibly from the shipped sample (configs/sample/).

A case is a source face with shapes, a target face, and the target's *reference* shapes (the right
answer), so that any cloning method can be scored with :func:`fmc_pipeline.evaluate.evaluate`.

=================  =========================================================================
self_ict           the ICT face (9,409 skin + 3,140 eyeball vertices, 53 shapes) onto itself
self_mediapipe     the MediaPipe face (468) with the shapes the sample clones onto it, onto itself
remesh_50          ICT onto its own surface remeshed to ~50 % of the skin vertices
remesh_200         ICT onto its own surface remeshed to ~200 % of the skin vertices
remesh_200_detail  the same target with 0.5 mm bumps along the normal (detail finer than ICT)
warp               ICT onto a known smooth non-rigid warp of itself (same mesh)
paper_size         ICT remeshed to ~1,500 skin vertices (source) onto ICT remeshed to ~1,100
                   and warped (target): meshes the size of the paper's Table 1 (367-2,197)
people_1001..1006  ICT onto another person's face (ICT FaceKit's identities, MIT) remeshed to
                   ~55 % of the skin vertices
warp_remesh_70     ICT onto its surface remeshed to ~70 % under a smooth warp
warp2_remesh_70    the same with another smooth warp (a second warp for the split)
*_ring1, *_ring2   people_1004 / warp_remesh_70 / remesh_50 with every target feature point
                   moved to a vertex one / two edge rings away (seeded): placement noise
=================  =========================================================================

People: ``../shared/data/ict-facekit/ICT-FaceKit_identities-6.tar.xz`` holds six neutral heads in
ICT's topology; ICT's expressions do not depend on identity, so person k's shape j is
identity_k + (expr_j - generic_neutral), i.e. the sample's deltas on the person's surface. The
person's face region (ICT's vertices 0..9408) and eyeballs are extracted once into
``benchmarks/results/cache/`` (git-ignored), then remeshed like the other cases: the reference is
the sample's deltas read where each new vertex lies on the person's surface.

Reference shapes:
* self-clones: the source shapes themselves;
* remeshed targets: every target vertex lies on the source surface (benchmarks/remesh.py), at a
  known triangle and barycentric coordinates; its reference delta is the source deltas
  interpolated there;
* remesh_200_detail: the remeshed reference plus the bumps' height times the turn of the
  source's normal under the shape (case_remesh_detail);
* warp W: reference = W(neutral + delta) - W(neutral), on the remeshed points for paper_size.

Landmarks of a remeshed face: for each source FDP, the new vertex nearest to it *along the source
surface* (Dijkstra on the source mesh from the FDP's vertex, plus the straight step from the
nearest corner of the new vertex's host triangle). Plain Euclidean nearest would hand the
lower-lip FDP 2.3 an upper-lip vertex where the lips touch (they are 0.8 mm apart on ICT).
Two FDPs never share a vertex: the one nearer to its best vertex keeps it and the other takes its
next nearest. Eyeball FDPs (3.5, 3.6) keep their vertex: the eyeballs are copied unchanged.

Metrics are taken on the target's skin: rigid parts (the eyeballs) are left out of the scores,
because ICT's 53 shapes never move them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache, partial
from pathlib import Path

import numpy as np
from scipy.sparse.csgraph import dijkstra

from fmc_pipeline.cloning.clone import Face, PartPair, clone
from fmc_pipeline.cloning.contours import MeshGraph
from fmc_pipeline.geometry import vertex_normals
from fmc_pipeline.io import read_face
from fmc_pipeline.landmarks import fitting_fdps, load_landmarks

from .remesh import Remeshed, remesh

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "configs" / "sample"
SKIN = 9409  # ICT sample: skin 0..9408, eyeballs 9409..12548 (tools/make_sample.py)
EYE_SPLIT = 1570  # vertices per eyeball


@dataclass
class Case:
    """One benchmark case. shapes: source deltas; reference: target deltas (the right answer)."""

    name: str
    description: str
    source: Face
    target: Face
    shapes: list[tuple[str, np.ndarray]]
    reference: dict[str, np.ndarray]
    fit_fdps: tuple[str, ...]
    parts: list[PartPair] = field(default_factory=list)

    @property
    def skin(self) -> np.ndarray:
        """(M,) bool: the target vertices that are scored (not in a rigid part)."""
        mask = np.ones(len(self.target.points), dtype=bool)
        for indices in self.target.parts.values():
            mask[indices] = False
        return mask

    def sizes(self) -> dict:
        return {"source_vertices": len(self.source.points),
                "target_vertices": len(self.target.points),
                "target_skin_vertices": int(self.skin.sum()), "shapes": len(self.shapes)}


def smooth_warp(points: np.ndarray) -> np.ndarray:
    """A known non-rigid, smooth map of the ICT face (cm): a different face of the same mesh.
    (The same map as tests/cloning/test_clone.py.)"""
    x, y, z = points.T
    return np.stack([1.1 * x + 0.3 * np.sin(y / 6), 0.95 * y + 0.4 * np.sin(x / 5) + 0.02 * z,
                     1.05 * z + 0.5 * np.cos(x / 7) * np.sin(y / 9)], axis=1)


@dataclass(frozen=True)
class Ict:
    points: np.ndarray
    triangles: np.ndarray
    landmarks: dict[str, int]
    fdps: tuple[str, ...]
    shapes: tuple[tuple[str, np.ndarray], ...]

    @property
    def skin_triangles(self) -> np.ndarray:
        return self.triangles[(self.triangles < SKIN).all(axis=1)]

    @property
    def eye_triangles(self) -> np.ndarray:
        return self.triangles[(self.triangles >= SKIN).all(axis=1)]


@lru_cache(maxsize=1)
def ict() -> Ict:
    asset = read_face(SAMPLE / "ict_face.glb")
    landmarks = load_landmarks(SAMPLE / "ict_face.landmarks.json")
    shapes = tuple((s.name, np.asarray(s.deltas)) for s in asset.blendshapes)
    return Ict(np.asarray(asset.mesh.points), asset.mesh.triangles(), dict(landmarks.points),
               fitting_fdps(landmarks), shapes)


def eye_parts(offset: int) -> dict[str, np.ndarray]:
    eyes = np.arange(offset, offset + 2 * EYE_SPLIT)
    return {"eye_a": eyes[:EYE_SPLIT], "eye_b": eyes[EYE_SPLIT:]}


def ict_face(points: np.ndarray | None = None, label: str = "ict") -> Face:
    data = ict()
    return Face(data.points if points is None else points, data.triangles, data.landmarks,
                eye_parts(SKIN), label)


def surface_landmarks(remeshed: Remeshed, source_points: np.ndarray,
                      source_triangles: np.ndarray, landmarks: dict[str, int],
                      on_surface: int) -> dict[str, int]:
    """FDP -> new vertex nearest along the source surface (module docstring). FDPs whose vertex
    is not below ``on_surface`` (the eyeballs) are left out."""
    picked = {f: v for f, v in landmarks.items() if v < on_surface}
    starts = np.array(list(picked.values()))
    graph = MeshGraph(source_points[:on_surface], source_triangles)
    distance = dijkstra(graph.weighted, indices=starts)  # (F, N)
    corners = source_triangles[remeshed.host]  # (K, 3)
    step = np.linalg.norm(remeshed.points[:, None, :] - source_points[corners], axis=2)  # (K, 3)
    along = np.stack([(distance[row][corners] + step).min(axis=1) for row in range(len(starts))])
    # Each FDP its own vertex: the FDP closest to its best vertex chooses first; one whose best
    # vertex is taken gets its nearest free one.
    out: dict[str, int] = {}
    taken: set[int] = set()
    for row in np.argsort(along.min(axis=1), kind="stable"):
        for vertex in np.argsort(along[row], kind="stable"):
            if int(vertex) not in taken:
                out[list(picked)[row]] = int(vertex)
                taken.add(int(vertex))
                break
    return {f: out[f] for f in picked}


@dataclass(frozen=True)
class RemeshedIct:
    """The ICT skin remeshed (with its sampled shapes and landmarks)."""

    remeshed: Remeshed
    landmarks: dict[str, int]
    shapes: tuple[tuple[str, np.ndarray], ...]


def complete(new: Remeshed) -> RemeshedIct:
    """Landmarks and sampled shapes of a remeshed ICT skin."""
    data = ict()
    skin_triangles = data.skin_triangles
    landmarks = surface_landmarks(new, data.points, skin_triangles, data.landmarks, SKIN)
    shapes = tuple((name, new.sample(skin_triangles, deltas[:SKIN]))
                   for name, deltas in data.shapes)
    return RemeshedIct(new, landmarks, shapes)


@lru_cache(maxsize=None)
def remeshed_ict(vertex_count: int, seed: int) -> RemeshedIct:
    data = ict()
    return complete(remesh(data.points[:SKIN], data.skin_triangles, vertex_count, seed=seed))


TEST_MESH = Path(__file__).resolve().parent / "data" / "ict_skin_2000.npz"
"""A stored ~2,000-vertex remesh of the ICT skin, for tests/test_evaluate.py: the tests then need
neither fast-simplification nor its exact version. Rewrite: python -m benchmarks.cases"""


def stored_remesh(path: Path = TEST_MESH) -> RemeshedIct:
    with np.load(path) as stored:
        return complete(Remeshed(stored["points"], stored["triangles"], stored["host"],
                                 stored["barycentric"]))


def write_test_mesh(path: Path = TEST_MESH, vertex_count: int = 2000, seed: int = 5) -> Path:
    data = ict()
    new = remesh(data.points[:SKIN], data.skin_triangles, vertex_count, seed=seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, points=new.points, triangles=new.triangles.astype(np.int32),
                        host=new.host.astype(np.int32), barycentric=new.barycentric)
    return path


PEOPLE_TEST_MESH = Path(__file__).resolve().parent / "data" / "ict_identity_1001_skin_2000.npz"
"""A stored ~2,000-vertex remesh of person 1001's face (ICT FaceKit identity, MIT: derived from
ICT FaceKit, see ../shared/data/ict-facekit/LICENSE) with its landmarks, for the tests: CI then
reads neither the archive nor fast-simplification. Rewrite: python -m benchmarks.cases"""


def write_people_test_mesh(path: Path = PEOPLE_TEST_MESH, identity: int = 1001,
                           vertex_count: int = 2000, seed: int = 7) -> Path:
    person = remeshed_identity(identity, vertex_count, seed)
    new = person.remeshed
    names = sorted(person.landmarks)
    np.savez_compressed(path, points=new.points, triangles=new.triangles.astype(np.int32),
                        host=new.host.astype(np.int32), barycentric=new.barycentric,
                        fdps=np.array(names), vertices=np.array([person.landmarks[n]
                                                                 for n in names]))
    return path


def stored_people_remesh(path: Path = PEOPLE_TEST_MESH) -> RemeshedIct:
    """The stored remesh of person 1001, with the sample's deltas read where its vertices lie
    (ICT's expressions do not depend on identity)."""
    data = ict()
    with np.load(path) as stored:
        new = Remeshed(stored["points"], stored["triangles"], stored["host"],
                       stored["barycentric"])
        landmarks = {str(f): int(v) for f, v in zip(stored["fdps"], stored["vertices"])}
    shapes = tuple((name, new.sample(data.skin_triangles, deltas[:SKIN]))
                   for name, deltas in data.shapes)
    return RemeshedIct(new, landmarks, shapes)


def case_small_people(person: RemeshedIct, names=None) -> Case:
    """Between people at small size: the full ICT face onto a 2k remesh of another person."""
    case = case_small_remesh(person, names)
    return Case("small_people", f"ICT onto a {len(person.remeshed.points):,}-vertex remesh of "
                "person 1001", case.source, case.target, case.shapes, case.reference,
                case.fit_fdps)


def case_small_warp_remesh(small: RemeshedIct, names=None) -> Case:
    """Cross-shape and cross-topology at small size: the full ICT face onto a 2k remesh of its
    skin under the smooth warp."""
    data = ict()
    warped = smooth_warp(small.remeshed.points)
    target = Face(warped, small.remeshed.triangles, small.landmarks, label="small_warped")
    shapes = _pick(data.shapes, names)
    reference = {n: smooth_warp(small.remeshed.points + d) - warped for n, d in small.shapes
                 if n in dict(shapes)}
    source = Face(data.points, data.triangles, data.landmarks,
                  {"eyes": np.arange(SKIN, len(data.points))}, "ict")
    return Case("small_warp_remesh", f"ICT onto a {len(warped):,}-vertex remesh of its skin, "
                "warped", source, target, shapes, reference, data.fdps)


def _with_eyes(remeshed: RemeshedIct) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Remeshed skin followed by ICT's own eyeballs (vertex indices shifted)."""
    data = ict()
    offset = len(remeshed.remeshed.points) - SKIN
    points = np.vstack([remeshed.remeshed.points, data.points[SKIN:]])
    triangles = np.vstack([remeshed.remeshed.triangles, data.eye_triangles + offset])
    landmarks = dict(remeshed.landmarks)
    landmarks.update({f: v + offset for f, v in data.landmarks.items() if v >= SKIN})
    return points, triangles, landmarks


def _pick(shapes, names):
    if names is None:
        return list(shapes)
    return [(n, d) for n, d in shapes if n in names]


def case_self_ict(names=None) -> Case:
    data = ict()
    shapes = _pick(data.shapes, names)
    return Case("self_ict", "ICT face (12,549 vertices) onto itself", ict_face(label="source"),
                ict_face(label="target"), shapes, dict(shapes), data.fdps,
                [PartPair("eye_a"), PartPair("eye_b")])


@lru_cache(maxsize=1)
def mediapipe_with_shapes() -> tuple[Face, tuple[tuple[str, np.ndarray], ...]]:
    """The MediaPipe face with the shapes the shipped sample (configs/example.yaml) gives it."""
    data = ict()
    asset = read_face(SAMPLE / "mediapipe_face.obj")
    landmarks = dict(load_landmarks(SAMPLE / "mediapipe_face.landmarks.json").points)
    face = Face(np.asarray(asset.mesh.points), asset.mesh.triangles(), landmarks,
                label="mediapipe")
    source = Face(data.points, data.triangles, data.landmarks,
                  {"eyes": np.arange(SKIN, len(data.points))}, "ict")
    cloned = clone(source, face, list(data.shapes), data.fdps).deltas
    return face, tuple(cloned.items())


def case_self_mediapipe(names=None) -> Case:
    face, shapes = mediapipe_with_shapes()
    shapes = _pick(shapes, names)
    return Case("self_mediapipe", "MediaPipe face (468) with its sample shapes onto itself", face,
                face, shapes, dict(shapes), ict().fdps)


def case_remesh(vertex_count: int, name: str, seed: int, names=None) -> Case:
    data = ict()
    remeshed = remeshed_ict(vertex_count, seed)
    points, triangles, landmarks = _with_eyes(remeshed)
    offset = len(remeshed.remeshed.points)
    target = Face(points, triangles, landmarks, eye_parts(offset), "remeshed")
    shapes = _pick(data.shapes, names)
    eyes = len(data.points) - SKIN
    reference = {n: np.vstack([d, np.zeros((eyes, 3))]) for n, d in remeshed.shapes
                 if n in dict(shapes)}
    share = round(100 * offset / SKIN)
    return Case(name, f"ICT onto its surface remeshed to {offset:,} skin vertices ({share} %) "
                f"+ eyeballs", ict_face(label="source"), target, shapes, reference, data.fdps,
                [PartPair("eye_a"), PartPair("eye_b")])


DETAIL_AMPLITUDE = 0.05  # cm: 0.5 mm bumps
DETAIL_WAVELENGTH = 1.2  # cm: about 6 edges of the 200 % remesh per period, 4 of ICT's


def detail_height(points: np.ndarray, amplitude: float = DETAIL_AMPLITUDE,
                  wavelength: float = DETAIL_WAVELENGTH) -> np.ndarray:
    """(K,) a known height field (cm): an egg-crate of +-``amplitude`` bumps, ``wavelength``
    apart in the face's x and y."""
    k = 2 * np.pi / wavelength
    return amplitude * np.sin(k * points[:, 0]) * np.sin(k * points[:, 1])


def _surface_normals(remeshed, points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(K, 3) the smooth (area-weighted vertex normal, barycentric, unit) normal of the mesh
    (points, triangles) at each remeshed vertex's place on it."""
    interpolated = remeshed.sample(triangles, vertex_normals(points, triangles))
    return interpolated / np.linalg.norm(interpolated, axis=1, keepdims=True)


def case_remesh_detail(vertex_count: int, name: str, seed: int, names=None) -> Case:
    """The remesh case with surface detail finer than the source: every target skin vertex p
    (ON the source surface) is pushed along the source's smooth normal n(p) by a known height
    h(p) (:func:`detail_height`, 0.5 mm bumps). The reference shape carries the detail turned
    with the surface: with d(p) the source deltas and n'(p) the normal of the moved source
    (neutral + deltas) at the same place, reference = d(p) + h(p) (n'(p) - n(p)), i.e. the
    detail rides the skin as a displacement map does. (This is the model the core's
    ``normal_offsets`` encodes, with G's normals: the case shows what that encoding can gain.)"""
    data = ict()
    remeshed = remeshed_ict(vertex_count, seed)
    new = remeshed.remeshed
    skin_points, skin_triangles = data.points[:SKIN], data.skin_triangles
    height = detail_height(new.points)[:, None]
    normal = _surface_normals(new, skin_points, skin_triangles)
    detailed = RemeshedIct(Remeshed(new.points + height * normal, new.triangles, new.host,
                                    new.barycentric), remeshed.landmarks, remeshed.shapes)
    points, triangles, landmarks = _with_eyes(detailed)
    offset = len(new.points)
    target = Face(points, triangles, landmarks, eye_parts(offset), "remeshed_detail")
    shapes = _pick(data.shapes, names)
    eyes = len(data.points) - SKIN
    reference = {}
    for shape, sampled in remeshed.shapes:
        if shape not in dict(shapes):
            continue
        moved = _surface_normals(new, skin_points + dict(data.shapes)[shape][:SKIN],
                                 skin_triangles)
        reference[shape] = np.vstack([sampled + height * (moved - normal), np.zeros((eyes, 3))])
    share = round(100 * offset / SKIN)
    return Case(name, f"ICT onto its surface remeshed to {offset:,} skin vertices ({share} %) "
                f"with +-{10 * DETAIL_AMPLITUDE:g} mm bumps along the normal + eyeballs",
                ict_face(label="source"), target, shapes, reference, data.fdps,
                [PartPair("eye_a"), PartPair("eye_b")])


def case_warp(names=None) -> Case:
    data = ict()
    target = ict_face(smooth_warp(data.points), "warped")
    shapes = _pick(data.shapes, names)
    reference = {n: smooth_warp(data.points + d) - target.points for n, d in shapes}
    return Case("warp", "ICT onto a smooth non-rigid warp of itself (12,549 vertices)",
                ict_face(label="source"), target, shapes, reference, data.fdps,
                [PartPair("eye_a"), PartPair("eye_b")])


def case_paper_size(names=None, source_count: int = 1500, target_count: int = 1100) -> Case:
    data = ict()
    small = remeshed_ict(source_count, 11)
    other = remeshed_ict(target_count, 12)
    source = Face(small.remeshed.points, small.remeshed.triangles, small.landmarks,
                  label="ict_small")
    warped = smooth_warp(other.remeshed.points)
    target = Face(warped, other.remeshed.triangles, other.landmarks, label="ict_small_warped")
    shapes = _pick(small.shapes, names)
    reference = {n: smooth_warp(other.remeshed.points + d) - warped for n, d in other.shapes
                 if n in dict(shapes)}
    return Case("paper_size", f"ICT remeshed to {len(small.remeshed.points):,} vertices onto ICT "
                f"remeshed to {len(other.remeshed.points):,} and warped (paper's Table 1 size)",
                source, target, shapes, reference, data.fdps)


def case_small_warp(small: RemeshedIct, names=None) -> Case:
    """Cross-shape at small size: a remeshed ICT skin (with its sampled shapes) onto the smooth
    warp of itself (same mesh, so the landmarks are exact)."""
    source = Face(small.remeshed.points, small.remeshed.triangles, small.landmarks, label="small")
    warped = smooth_warp(small.remeshed.points)
    target = Face(warped, small.remeshed.triangles, small.landmarks, label="small_warped")
    shapes = _pick(small.shapes, names)
    reference = {n: smooth_warp(small.remeshed.points + d) - warped for n, d in shapes}
    return Case("small_warp", f"{len(warped):,}-vertex ICT remesh onto its smooth warp", source,
                target, shapes, reference, ict().fdps)


def case_small_remesh(small: RemeshedIct, names=None) -> Case:
    """Cross-topology at small size: the full ICT face onto a remesh of its skin (no eyeballs)."""
    data = ict()
    target = Face(small.remeshed.points, small.remeshed.triangles, small.landmarks,
                  label="small")
    shapes = _pick(data.shapes, names)
    reference = {n: d for n, d in small.shapes if n in dict(shapes)}
    source = Face(data.points, data.triangles, data.landmarks,
                  {"eyes": np.arange(SKIN, len(data.points))}, "ict")
    return Case("small_remesh", f"ICT onto a {len(small.remeshed.points):,}-vertex remesh of its "
                "skin", source, target, shapes, reference, data.fdps)


SHARED = ROOT.parent / "shared" / "data"
IDENTITIES = SHARED / "ict-facekit" / "ICT-FaceKit_identities-6.tar.xz"
CACHE = Path(__file__).resolve().parent / "results" / "cache"
ICT_EYES = (21451, 24591)  # eyeball vertices of ICT's full head (tools/make_sample.py)


def _obj_points(text: str) -> np.ndarray:
    rows = [line.split()[1:4] for line in text.splitlines() if line.startswith("v ")]
    return np.array(rows, dtype=np.float64)


@lru_cache(maxsize=None)
def identity_head(identity: int) -> np.ndarray:
    """(26,719, 3) person ``identity``'s whole head in ICT's full-head topology (every part:
    mouth socket, teeth, eyes, lashes...; cached as .npy: the archive is read once)."""
    cached = CACHE / f"identity_{identity}_head.npy"
    if cached.exists():
        return np.load(cached)
    import tarfile

    with tarfile.open(IDENTITIES) as archive:
        text = archive.extractfile(f"identity_{identity}.obj").read().decode()
    head = _obj_points(text)
    CACHE.mkdir(parents=True, exist_ok=True)
    np.save(cached, head)
    return head


@lru_cache(maxsize=None)
def identity_points(identity: int) -> np.ndarray:
    """(12,549, 3) person ``identity``'s face region and eyeballs, in the sample's vertex order
    (cached as .npy)."""
    cached = CACHE / f"identity_{identity}.npy"
    if cached.exists():
        return np.load(cached)
    head = identity_head(identity)
    points = np.vstack([head[:SKIN], head[ICT_EYES[0]:ICT_EYES[1]]])
    if len(points) != len(ict().points):
        raise ValueError(f"identity_{identity}.obj: {len(head)} vertices, not ICT's topology")
    CACHE.mkdir(parents=True, exist_ok=True)
    np.save(cached, points)
    return points


@lru_cache(maxsize=None)
def remeshed_identity(identity: int, vertex_count: int, seed: int) -> RemeshedIct:
    """Person ``identity``'s skin remeshed; landmarks and reference shapes as for ICT's own."""
    data = ict()
    points = identity_points(identity)
    new = remesh(points[:SKIN], data.skin_triangles, vertex_count, seed=seed)
    landmarks = surface_landmarks(new, points, data.skin_triangles, data.landmarks, SKIN)
    shapes = tuple((name, new.sample(data.skin_triangles, deltas[:SKIN]))
                   for name, deltas in data.shapes)
    return RemeshedIct(new, landmarks, shapes)


def _remeshed_case(name: str, description: str, remeshed: RemeshedIct, eyes: np.ndarray,
                   names, warp=None) -> Case:
    """ICT onto a remeshed skin (plus the given eyeballs, rigid), optionally under ``warp``."""
    data = ict()
    new = remeshed.remeshed
    skin = new.points if warp is None else warp(new.points)
    eyes = eyes if warp is None else warp(eyes)
    offset = len(new.points)
    landmarks = dict(remeshed.landmarks)
    landmarks.update({f: v - SKIN + offset for f, v in data.landmarks.items() if v >= SKIN})
    target = Face(np.vstack([skin, eyes]), np.vstack([new.triangles, data.eye_triangles - SKIN
                                                      + offset]),
                  landmarks, eye_parts(offset), name)
    shapes = _pick(data.shapes, names)
    wanted = dict(shapes)
    zeros = np.zeros((len(eyes), 3))
    reference = {}
    for shape, sampled in remeshed.shapes:
        if shape in wanted:
            moved = sampled if warp is None else warp(new.points + sampled) - skin
            reference[shape] = np.vstack([moved, zeros])
    return Case(name, description, ict_face(label="source"), target, shapes, reference,
                data.fdps, [PartPair("eye_a"), PartPair("eye_b")])


PEOPLE_SHARE = 0.55


def case_people(identity: int, names=None) -> Case:
    remeshed = remeshed_identity(identity, int(PEOPLE_SHARE * SKIN), identity % 97)
    return _remeshed_case(f"people_{identity}", f"ICT onto person {identity} (ICT FaceKit "
                          f"identity) remeshed to {len(remeshed.remeshed.points):,} skin "
                          "vertices + eyeballs", remeshed, identity_points(identity)[SKIN:],
                          names)


def second_warp(points: np.ndarray) -> np.ndarray:
    """Another smooth non-rigid map (cm), bending the face the other way round."""
    x, y, z = points.T
    return np.stack([0.93 * x - 0.35 * np.sin(y / 7) + 0.03 * z,
                     1.08 * y + 0.3 * np.cos(x / 6),
                     0.97 * z + 0.45 * np.sin(x / 8) * np.cos(y / 6)], axis=1)


def case_warp_remesh(name: str, warp, seed: int, names=None) -> Case:
    remeshed = remeshed_ict(int(0.7 * SKIN), seed)
    return _remeshed_case(name, f"ICT onto its surface remeshed to "
                          f"{len(remeshed.remeshed.points):,} skin vertices (70 %) under a smooth "
                          "warp + eyeballs", remeshed, ict().points[SKIN:], names, warp)


def ring_neighbour(adjacency, vertex: int, rings: int, rng: np.random.Generator,
                   skip: set[int]) -> int:
    """A vertex exactly ``rings`` edges from ``vertex`` (random among them; not in ``skip``)."""
    hops = dijkstra(adjacency, indices=vertex, limit=rings + 0.5, unweighted=True)
    choices = [v for v in np.flatnonzero(hops == rings) if int(v) not in skip]
    return int(rng.choice(choices)) if choices else vertex


def noisy(case: Case, rings: int, seed: int = 0) -> Case:
    """``case`` with every skin feature point of the target moved ``rings`` edge rings away:
    how a detector or a person places them (the reference shapes do not change)."""
    rng = np.random.default_rng(seed + 100 * rings)
    target = case.target
    skin = case.skin
    triangles = target.triangles[skin[target.triangles].all(axis=1)]
    adjacency = MeshGraph(target.points, triangles).weighted
    moved: dict[str, int] = {}
    taken = {v for f, v in target.landmarks.items() if not skin[v]}
    for fdp, vertex in sorted(target.landmarks.items()):
        if not skin[vertex]:
            moved[fdp] = vertex
            continue
        moved[fdp] = ring_neighbour(adjacency, vertex, rings, rng, taken)
        taken.add(moved[fdp])
    return Case(f"{case.name}_ring{rings}", f"{case.description}; feature points moved "
                f"{rings} ring{'s' if rings > 1 else ''}", case.source,
                Face(target.points, target.triangles, moved, target.parts, target.label),
                case.shapes, case.reference, case.fit_fdps, case.parts)


CASES = {
    "self_ict": case_self_ict,
    "self_mediapipe": case_self_mediapipe,
    "remesh_50": lambda names=None: case_remesh(SKIN // 2, "remesh_50", 1, names),
    "remesh_200": lambda names=None: case_remesh(2 * SKIN, "remesh_200", 2, names),
    "remesh_200_detail": lambda names=None: case_remesh_detail(2 * SKIN, "remesh_200_detail", 2,
                                                               names),
    "warp": case_warp,
    "paper_size": case_paper_size,
    **{f"people_{k}": partial(case_people, k) for k in range(1001, 1007)},
    "warp_remesh_70": lambda names=None: case_warp_remesh("warp_remesh_70", smooth_warp, 3,
                                                          names),
    "warp2_remesh_70": lambda names=None: case_warp_remesh("warp2_remesh_70", second_warp, 4,
                                                           names),
}
for _base in ("people_1004", "warp_remesh_70", "remesh_50"):
    for _rings in (1, 2):
        CASES[f"{_base}_ring{_rings}"] = (
            lambda base, rings: lambda names=None: noisy(CASES[base](names), rings))(_base, _rings)


if __name__ == "__main__":
    print(write_test_mesh())
    print(write_people_test_mesh())
