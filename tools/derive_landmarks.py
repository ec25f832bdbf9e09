#!/usr/bin/env python3
"""Derive the MPEG-4 feature-point (FDP) files of the shipped sample from the upstream data.

    python tools/derive_landmarks.py [--data ../shared/data] [--root .]

writes, deterministically,

    configs/sample/ict_face.landmarks.json        ICT FaceKit face + both eyeballs (12,549 vertices)
    tests/data/ict_full.landmarks.json            the same points, full 26,719-vertex OBJ indexing
    configs/sample/mediapipe_face.landmarks.json  MediaPipe canonical face (468 vertices)

and prints one summary line per file. docs/landmarks.md explains every rule; the rules
themselves are `ict_points`, `mediapipe_points` and the shared helpers they call.

Frame of both meshes (checked by `check_sides`): +Y up, gaze +Z, so +X is the face's own LEFT.
"Left"/"right" in FDP names are from the face's own point of view (MPEG4-FBA.md, section D).

Dev tool: needs numpy and scipy only. It does not use trimesh, which reorders vertices: every
index written here is a vertex index in the file's own `v`-line order.
"""

from __future__ import annotations

import argparse
import heapq
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

# --- the sample's vertex selection ---------------------------------------------------------------

# Sample source mesh = the OBJ's Face sub-mesh plus both eyeballs, original vertex order kept
# (ICT FaceKit README, "Face Model Topology" / "Eyeball Details"; all ranges inclusive).
ICT_FACE = (0, 9408)
ICT_EYEBALLS = (21451, 24590)
ICT_SCLERA = {"L": (21451, 22220), "R": (23021, 23790)}
ICT_SAMPLE_MATERIALS = ("M_Face", "M_ScleraLeft", "M_IrisLeft", "M_ScleraRight", "M_IrisRight")
ICT_FULL_VERTICES = 26719


def ict_full_to_sample(i: int) -> int:
    """Full-OBJ vertex index -> sample index."""
    if ICT_FACE[0] <= i <= ICT_FACE[1]:
        return i
    if ICT_EYEBALLS[0] <= i <= ICT_EYEBALLS[1]:
        return ICT_FACE[1] + 1 + (i - ICT_EYEBALLS[0])
    raise ValueError(f"vertex {i} is not in the sample mesh")


def ict_sample_to_full(s: int) -> int:
    """Sample vertex index -> full-OBJ index."""
    n_face = ICT_FACE[1] + 1
    return s if s < n_face else ICT_EYEBALLS[0] + (s - n_face)


# --- OBJ reading ---------------------------------------------------------------------------------

def read_obj(path: Path) -> tuple[np.ndarray, list[list[int]], list[str | None]]:
    """Vertices (N, 3) float64 in file order, faces as 0-based polygons, each face's usemtl.

    Only `v`, `f` and `usemtl` lines are read.
    """
    verts, faces, mats, mat = [], [], [], None
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(t) for t in line.split()[1:4]])
            elif line.startswith("f "):
                faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
                mats.append(mat)
            elif line.startswith("usemtl"):
                mat = line.split()[1]
    return np.asarray(verts, dtype=np.float64), faces, mats


# --- a small surface toolkit ---------------------------------------------------------------------

class Surface:
    """Polygon mesh: edge graph, boundary loops, x-mirror map and front-view ray casting.

    verts : (N, 3) float64, all vertices of the mesh file (some may be unused by `faces`)
    faces : polygons (0-based) of the surface the rules work on
    """

    def __init__(self, verts: np.ndarray, faces: list[list[int]]):
        self.v = verts
        count: dict[tuple[int, int], int] = {}
        for f in faces:
            for a, b in zip(f, f[1:] + f[:1]):
                e = (min(a, b), max(a, b))
                count[e] = count.get(e, 0) + 1
        self.edge_count = count
        self.adj: dict[int, list[int]] = {}
        for a, b in sorted(count):
            self.adj.setdefault(a, []).append(b)
            self.adj.setdefault(b, []).append(a)
        self.used = sorted(self.adj)
        fan = [(f[0], f[k], f[k + 1]) for f in faces for k in range(1, len(f) - 1)]
        self.tris = np.asarray(fan, dtype=np.int64)
        # Both meshes are left/right symmetric: vertex i <-> the vertex nearest to its mirror image.
        dist, j = cKDTree(verts).query(verts * [-1.0, 1.0, 1.0])
        self.mirror_error = float(dist.max())
        self.mirror = dict(enumerate(j.tolist()))

    def has_edge(self, a: int, b: int) -> bool:
        return (min(a, b), max(a, b)) in self.edge_count

    def boundary_loops(self) -> list[list[int]]:
        """Closed loops of edges used by exactly one face, each starting at its lowest index."""
        nbr: dict[int, list[int]] = {}
        for (a, b), n in sorted(self.edge_count.items()):
            if n == 1:
                nbr.setdefault(a, []).append(b)
                nbr.setdefault(b, []).append(a)
        if any(len(n) != 2 for n in nbr.values()):
            raise ValueError("the boundary is not a set of simple loops")
        loops, seen = [], set()
        for start in sorted(nbr):
            if start in seen:
                continue
            loop, prev, cur = [start], start, min(nbr[start])
            seen.add(start)
            while cur != start:
                loop.append(cur)
                seen.add(cur)
                prev, cur = cur, next(n for n in nbr[cur] if n != prev)
            loops.append(loop)
        return loops

    def path(self, waypoints: list[int]) -> list[int]:
        """Shortest edge path (Euclidean edge lengths) through the waypoints, in order."""
        out = [waypoints[0]]
        for a, b in zip(waypoints, waypoints[1:]):
            out += self._dijkstra(a, b)[1:]
        return out

    def _dijkstra(self, a: int, b: int) -> list[int]:
        dist, prev, heap = {a: 0.0}, {}, [(0.0, a)]
        while heap:
            d, u = heapq.heappop(heap)
            if u == b:
                break
            if d > dist[u]:
                continue
            for w in self.adj[u]:
                nd = d + float(np.linalg.norm(self.v[u] - self.v[w]))
                if nd < dist.get(w, np.inf) - 1e-12:
                    dist[w], prev[w] = nd, u
                    heapq.heappush(heap, (nd, w))
        chain = [b]
        while chain[-1] != a:
            chain.append(prev[chain[-1]])
        return chain[::-1]

    def arc_midpoint(self, chain: list[int]) -> int:
        """The chain vertex closest to half the chain's 3-D arc length (ends excluded)."""
        seg = np.linalg.norm(np.diff(self.v[chain], axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        return chain[1 + int(np.argmin(np.abs(s[1:-1] - s[-1] / 2)))]

    def front(self, x: float, y: float, exclude: set[int], side: int = 0) -> int:
        """Vertex of the front-most surface layer at (x, y), nearest to (x, y) in the front view.

        A ray along -Z at (x, y) picks the first triangle it meets (so the eyelid, not the
        eyeball behind it). The answer is the triangle's corner or corner-neighbour nearest to
        (x, y) in x/y (these rules are front-view proportions), skipping `exclude` (points
        already placed: two FDPs never share a vertex) and, for side = +1/-1, any vertex that is
        not strictly on that side of the midline.
        """
        p = self.v[self.tris]                                    # (T, 3, 3)
        a, b, c = p[:, 0, :2], p[:, 1, :2], p[:, 2, :2]
        den = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
        ok = np.abs(den) > 1e-12
        den = np.where(ok, den, 1.0)
        l1 = ((b[:, 1] - c[:, 1]) * (x - c[:, 0]) + (c[:, 0] - b[:, 0]) * (y - c[:, 1])) / den
        l2 = ((c[:, 1] - a[:, 1]) * (x - c[:, 0]) + (a[:, 0] - c[:, 0]) * (y - c[:, 1])) / den
        l3 = 1.0 - l1 - l2
        inside = ok & (l1 >= 0) & (l2 >= 0) & (l3 >= 0)
        if not inside.any():
            raise ValueError(f"a front ray at ({x:.3f}, {y:.3f}) misses the surface")
        z = l1 * p[:, 0, 2] + l2 * p[:, 1, 2] + l3 * p[:, 2, 2]
        t = int(np.flatnonzero(inside)[np.argmax(z[inside])])
        hit = np.array([x, y, z[t]])
        corners = [int(i) for i in self.tris[t]]
        cand = sorted(set(corners) | {w for i in corners for w in self.adj[i]})
        cand = [i for i in cand if i not in exclude
                and (side == 0 or side * self.v[i, 0] > 0)]
        def key(i: int) -> tuple[float, float, int]:
            in_view = round(float(np.hypot(self.v[i, 0] - x, self.v[i, 1] - y)), 9)
            return in_view, float(np.linalg.norm(self.v[i] - hit)), i
        return min(cand, key=key)


def midline_profile(surf: Surface) -> list[int]:
    """Midline (x == 0 exactly, true for both meshes) vertices of the surface, top to bottom."""
    mid = [i for i in surf.used if surf.v[i, 0] == 0.0]
    if len(mid) < 10:
        raise ValueError("no midline vertices: the rules need an exactly symmetric mesh")
    return sorted(mid, key=lambda i: (-surf.v[i, 1], i))


def first_turn(values: list[float], find_max: bool) -> int:
    """Index (>= 1) of the first local maximum (or minimum) along a sequence."""
    s = 1.0 if find_max else -1.0
    for k in range(1, len(values)):
        if s * values[k] >= s * values[k - 1] and (k + 1 == len(values)
                                                   or s * values[k + 1] < s * values[k]):
            return k
    raise ValueError("the profile has no turn")


# --- rules shared by both faces ------------------------------------------------------------------

def lip_points(surf: Surface, p: dict[str, int], up_in: list[int], lo_in: list[int],
               up_out: list[int], lo_out: list[int]) -> None:
    """2.6-2.9 and 8.5-8.8 (arc-length midpoints) and 8.9/8.10 (Cupid's bow) from the four lip
    contours. Each contour runs from the right corner (2.5/8.4, -X) to the left (2.4/8.3, +X)."""
    v = surf.v
    for chain, mid, left, right in ((up_in, "2.2", "2.6", "2.7"), (lo_in, "2.3", "2.8", "2.9"),
                                    (up_out, "8.1", "8.5", "8.6"), (lo_out, "8.2", "8.7", "8.8")):
        k = chain.index(p[mid])
        p[left] = surf.arc_midpoint(chain[k:])         # midline point -> left corner
        p[right] = surf.arc_midpoint(chain[:k + 1])    # right corner -> midline point
    # 8.10 (left) / 8.9 (right) high points of Cupid's bow: the highest outer-upper-lip vertex
    # strictly between 8.1 and each corner
    k = up_out.index(p["8.1"])
    p["8.10"] = max(up_out[k + 1:-1], key=lambda i: (v[i, 1], -i))
    p["8.9"] = max(up_out[1:k], key=lambda i: (v[i, 1], -i))


def lid_points(surf: Surface, p: dict[str, int],
               lids: dict[str, tuple[list[int], list[int]]]) -> None:
    """3.1-3.4: arc-length midpoints of the upper/lower inner eyelid contours (corner to corner)."""
    for s, (upper, lower) in lids.items():
        up, lo = ("3.1", "3.3") if s == "L" else ("3.2", "3.4")
        p[up] = surf.arc_midpoint(upper)
        p[lo] = surf.arc_midpoint(lower)


def brow_points(surf: Surface, p: dict[str, int], brows: dict[str, list[int]]) -> None:
    """4.3/4.4: the highest vertex of each brow contour, strictly between its corners."""
    for s, chain in brows.items():
        p["4.3" if s == "L" else "4.4"] = max(chain[1:-1], key=lambda i: (surf.v[i, 1], -i))


def nose_points(surf: Surface, p: dict[str, int], profile: list[int]) -> None:
    """9.3 and 9.15 on the midline profile (needs 3.11 and 8.1)."""
    v = surf.v
    # 9.3 nose tip (pronasale): the most anterior midline vertex between the eyes and the mouth
    nose = [i for i in profile if v[p["8.1"], 1] < v[i, 1] < v[p["3.11"], 1]]
    p["9.3"] = max(nose, key=lambda i: (v[i, 2], -i))
    # 9.15 bottom middle edge of the nose (subnasale): the concave corner of the profile between
    # 9.3 and 8.1, i.e. the midline vertex there farthest from the chord 9.3-8.1
    a, b = v[p["9.3"]], v[p["8.1"]]
    u = (b - a) / np.linalg.norm(b - a)
    between = profile[profile.index(p["9.3"]) + 1: profile.index(p["8.1"])]
    p["9.15"] = max(between, key=lambda i: (float(np.linalg.norm(np.cross(v[i] - a, u))), -i))


def alar_points(surf: Surface, p: dict[str, int]) -> None:
    """9.1/9.2 nostril outer border (widest point of the ala): the most lateral vertex between
    the heights of 9.15 and 9.3 that lies in front of the alar base 9.5/9.4 (z >= its z), which
    leaves out the alar-facial groove and the cheek behind it."""
    v = surf.v
    used = set(p.values())
    lo, hi = v[p["9.15"], 1], v[p["9.3"], 1]
    for fdp, base, sx in (("9.1", "9.5", 1.0), ("9.2", "9.4", -1.0)):
        cand = [i for i in surf.used if lo <= v[i, 1] <= hi and v[i, 2] >= v[p[base], 2]
                and sx * v[i, 0] > 0 and i not in used]
        p[fdp] = max(cand, key=lambda i: (sx * v[i, 0], -i))
        used.add(p[fdp])


def chin_points(surf: Surface, p: dict[str, int], profile: list[int]) -> None:
    """2.10 and 2.1, walking down the midline profile from 8.2.

    Each step stops at the first local extremum, so a neck below the chin (ICT) does not matter.
    """
    v = surf.v
    below = [p["8.2"]] + [i for i in profile if v[i, 1] < v[p["8.2"], 1]]
    # mentolabial sulcus: the first local minimum of z below the lower lip
    k = first_turn([v[i, 2] for i in below], find_max=False)
    # 2.10 chin boss (pogonion): the next local maximum of z
    k += first_turn([v[i, 2] for i in below[k:]], find_max=True)
    p["2.10"] = below[k]
    # 2.1 bottom of the chin (menton): where the profile turns from the chin's front to its
    # underside, the next local maximum of (z - y), i.e. the extreme point along (0, -1, +1);
    # on a face that ends at the chin (MediaPipe) it is the lowest midline vertex
    k += first_turn([v[i, 2] - v[i, 1] for i in below[k:]], find_max=True)
    p["2.1"] = below[k]


def proportional_points(surf: Surface, p: dict[str, int], profile: list[int],
                        jaw: dict[str, list[int]]) -> None:
    """Points without a contour to follow, placed by one set of front-view proportions on both
    faces (after the CANDIDE-3 feature-point layout, Ahlberg 2001, appendix B) and snapped to the
    front-most surface (`Surface.front`). `jaw[s]` is the jaw-line contour of side s ('L'/'R').

    Needs 2.1, 3.1-3.4, 3.7, 3.8, 3.11, 3.12, 4.1, 4.2, 8.3, 8.4, 9.3 and 9.15.
    """
    v = surf.v
    used = set(p.values())

    def put(fdp: str, vertex: int) -> None:
        if vertex in used:
            raise ValueError(f"{fdp}: vertex {vertex} already holds another FDP")
        p[fdp] = vertex
        used.add(vertex)

    def x(fdp: str) -> float:
        return float(v[p[fdp], 0])

    def y(fdp: str) -> float:
        return float(v[p[fdp], 1])

    # nasion: the deepest (least +Z) midline vertex between the inner brow corners and 9.3
    y_brow = 0.5 * (y("4.1") + y("4.2"))
    nasion = min((i for i in profile if y("9.3") < v[i, 1] < y_brow), key=lambda i: (v[i, 2], i))
    y_nasion = float(v[nasion, 1])
    sides = {
        # side: sign, reference FDPs (outer eye corner, inner eye corner, upper lid, lower lid,
        # outer lip corner), FDPs placed (upper outer lid, lower outer lid, cheek bone, cheek,
        # nose bone upper edge, nose bone lower edge, chin corner, jaw corner)
        "L": (+1, ("3.7", "3.11", "3.1", "3.3", "8.3"),
              ("3.13", "3.9", "5.3", "5.1", "9.7", "9.13", "2.11", "2.13")),
        "R": (-1, ("3.12", "3.8", "3.2", "3.4", "8.4"),
              ("3.14", "3.10", "5.4", "5.2", "9.6", "9.14", "2.12", "2.14")),
    }
    for s, (sx, (eye_out, eye_in, lid_up, lid_lo, mouth), names) in sides.items():
        outer_up, outer_lo, cheekbone, cheek, bone_up, bone_lo, chin_corner, jaw_corner = names
        irisd = y(lid_up) - y(lid_lo)                   # IRISD0 of this eye (section C)
        # 3.13/3.14, 3.9/3.10 outer eyelid: a quarter IRISD0 above/below the inner-lid centre
        put(outer_up, surf.front(x(lid_up), y(lid_up) + 0.25 * irisd, used, sx))
        put(outer_lo, surf.front(x(lid_lo), y(lid_lo) - 0.25 * irisd, used, sx))
        # 5.3/5.4 cheek bone: x half way from the lid centre to the outer eye corner; y 60 % of
        # the way from the outer eye corner down to the nose base (9.15)
        put(cheekbone, surf.front(0.5 * (x(lid_up) + x(eye_out)),
                                  y(eye_out) + 0.6 * (y("9.15") - y(eye_out)), used, sx))
        # 5.1/5.2 cheek centre: x half way from the outer lip corner to the outer eye corner;
        # at the height of the lip corner
        put(cheek, surf.front(0.5 * (x(mouth) + x(eye_out)), y(mouth), used, sx))
        # 9.7/9.6 upper edge of the nose bone: at the nasion's height, just off the midline
        # (0.17 x the inner eye corner's x; on a coarse mesh the nearest off-midline vertex)
        put(bone_up, surf.front(0.17 * x(eye_in), y_nasion, used, sx))
        # 9.13/9.14 lower edge of the nose bone, side: x half the inner eye corner's; y 43 % of
        # the way from the nasion down to 9.3
        put(bone_lo, surf.front(0.5 * x(eye_in), y_nasion + 0.43 * (y("9.3") - y_nasion), used, sx))
        # jaw line below the lip corner, this side
        chain = [i for i in jaw[s] if sx * v[i, 0] > 0 and v[i, 1] < y(mouth) and i not in used]
        # 2.11/2.12 chin corner: the jaw-line vertex at 0.7 x the lip corner's x
        put(chin_corner, min(chain, key=lambda i: (abs(v[i, 0] - 0.7 * x(mouth)), i)))
        # 2.13/2.14 jaw corner: the jaw-line vertex lateral of the lip corner at 36 % of the way
        # from the lip corner's height down to 2.1
        level = y(mouth) + 0.36 * (y("2.1") - y(mouth))
        put(jaw_corner, min((i for i in chain if sx * v[i, 0] > sx * x(mouth) and i not in used),
                            key=lambda i: (abs(v[i, 1] - level), i)))
    # 9.12 middle lower edge of the nose bone: midline, a third of the way from the nasion to 9.3
    put("9.12", surf.front(0.0, y_nasion + (y("9.3") - y_nasion) / 3.0, used))


# --- ICT FaceKit ---------------------------------------------------------------------------------

def load_ict(data: Path) -> tuple[Surface, np.ndarray, list[list[int]], list[int]]:
    """The sample mesh as a Surface over its face sub-mesh (sample indexing), the full OBJ's
    vertices and faces, and the iBUG-68 landmark ids in sample indexing."""
    folder = data / "ict-facekit"
    verts, faces, mats = read_obj(folder / "generic_neutral_mesh.obj")
    if len(verts) != ICT_FULL_VERTICES:
        raise ValueError(f"ICT: expected {ICT_FULL_VERTICES} vertices, found {len(verts)}")
    keep = [*range(ICT_FACE[0], ICT_FACE[1] + 1), *range(ICT_EYEBALLS[0], ICT_EYEBALLS[1] + 1)]
    by_material = sorted({i for f, m in zip(faces, mats) if m in ICT_SAMPLE_MATERIALS for i in f})
    if by_material != keep:
        raise ValueError("ICT: the vertex ranges and the sample materials select other vertices")
    face = [[ict_full_to_sample(i) for i in f] for f, m in zip(faces, mats) if m == "M_Face"]
    surf = Surface(verts[keep], face)
    ids = json.loads((folder / "vertex_indices.json").read_text("utf-8"))["idx_to_landmark_verts"]
    if len(ids) != 68:
        raise ValueError("ICT: idx_to_landmark_verts must hold 68 ids")
    return surf, verts, faces, [ict_full_to_sample(i) for i in ids]


def sclera_front_pole(verts: np.ndarray, faces: list[list[int]], lo: int, hi: int) -> int:
    """Front pole of a UV-sphere sclera (full indexing): of the two vertices shared by the most
    faces (the poles), the one with the larger z."""
    count: dict[int, int] = {}
    for f in faces:
        if all(lo <= i <= hi for i in f):
            for i in f:
                count[i] = count.get(i, 0) + 1
    poles = sorted(count, key=lambda i: (-count[i], i))[:2]
    return max(poles, key=lambda i: (verts[i, 2], -i))


def ict_points(surf: Surface, full_verts: np.ndarray, full_faces: list[list[int]],
               b: list[int]) -> dict[str, int]:
    """All FDPs on the ICT sample mesh; b[k] = sample vertex of iBUG-68 landmark k.

    iBUG numbers from image-left, i.e. the subject's right: iBUG 0 (jaw start), 36 (eye corner)
    and 48 (lip corner) lie at -X, the face's right (asserted by check_sides).
    """
    loops = surf.boundary_loops()
    if sorted(len(loop) for loop in loops) != [42, 42, 74, 204]:
        raise ValueError("ICT: expected the face's boundary = outline + mouth hole + 2 eye holes")
    p: dict[str, int] = {}
    # Lips: inner contour = lip contact line (iBUG 60-67), outer = vermilion border (48-59).
    # The upper inner contour runs on one edge ring round the mouth hole, the lower on the next.
    p["2.2"], p["2.3"], p["2.4"], p["2.5"] = b[62], b[66], b[64], b[60]
    p["8.1"], p["8.2"], p["8.3"], p["8.4"] = b[51], b[57], b[54], b[48]
    lip_points(surf, p,
               surf.path([b[60], b[61], b[62], b[63], b[64]]),
               surf.path([b[60], b[67], b[66], b[65], b[64]]),
               surf.path(b[48:55]),
               surf.path([b[48], b[59], b[58], b[57], b[56], b[55], b[54]]))
    # Eyes: left eye (+X) = iBUG 42 (inner corner) .. 45 (outer); right eye = 39 (inner) .. 36
    p["3.7"], p["3.11"], p["3.12"], p["3.8"] = b[45], b[42], b[36], b[39]
    lid_points(surf, p, {
        "L": (surf.path([b[42], b[43], b[44], b[45]]), surf.path([b[42], b[47], b[46], b[45]])),
        "R": (surf.path([b[39], b[38], b[37], b[36]]), surf.path([b[39], b[40], b[41], b[36]])),
    })
    # Pupils, on the eyeball mesh: the front pole of each sclera (cornea) sphere, on the eye's
    # axis in front of the iris's pupil hole. Not the most +Z iris vertex: the iris is a whole
    # inner sphere with a pupil hole, the eyes look ~6 deg outward, and its most +Z vertex sits
    # on the iris rim 0.33 cm medial of the pupil.
    for fdp, (lo, hi) in (("3.5", ICT_SCLERA["L"]), ("3.6", ICT_SCLERA["R"])):
        p[fdp] = ict_full_to_sample(sclera_front_pole(full_verts, full_faces, lo, hi))
    # Brows: left = iBUG 22 (inner) .. 26 (outer); right = 21 (inner) .. 17 (outer)
    p["4.1"], p["4.5"], p["4.2"], p["4.6"] = b[22], b[26], b[21], b[17]
    brow_points(surf, p, {"L": surf.path(b[22:27]), "R": surf.path(b[17:22][::-1])})
    # Nose: 9.5/9.4 bottom left/right edge = iBUG 35/31, the lateral ends of the nose base
    profile = midline_profile(surf)
    nose_points(surf, p, profile)
    p["9.5"], p["9.4"] = b[35], b[31]
    alar_points(surf, p)
    # Chin and jaw: the jaw line is iBUG 0..8 (right, ear to chin) and 16..8 (left)
    chin_points(surf, p, profile)
    proportional_points(surf, p, profile, {"L": surf.path(b[8:17]), "R": surf.path(b[0:9])})
    return p


# --- MediaPipe canonical face --------------------------------------------------------------------

# MediaPipe Face Mesh contours (landmark ids), each checked below to be an edge chain of the mesh.
MP_LIPS_UPPER_INNER = [78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308]
MP_LIPS_LOWER_INNER = [78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308]
MP_LIPS_UPPER_OUTER = [61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291]
MP_LIPS_LOWER_OUTER = [61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291]
MP_EYELIDS = {  # (upper, lower), inner corner -> outer corner
    "L": ([362, 398, 384, 385, 386, 387, 388, 466, 263],
          [362, 382, 381, 380, 374, 373, 390, 249, 263]),
    "R": ([133, 173, 157, 158, 159, 160, 161, 246, 33],
          [133, 155, 154, 153, 145, 144, 163, 7, 33]),
}
MP_BROWS_UPPER = {"L": [336, 296, 334, 293, 300], "R": [107, 66, 105, 63, 70]}  # inner -> outer
MP_NOSE_BASE = {"L": [2, 326, 327], "R": [2, 97, 98]}                            # 9.15 -> alar base


def mediapipe_points(surf: Surface) -> dict[str, int]:
    """All FDPs on the MediaPipe canonical face (no eyeballs: no 3.5/3.6)."""
    v = surf.v
    for chain in (MP_LIPS_UPPER_INNER, MP_LIPS_LOWER_INNER, MP_LIPS_UPPER_OUTER,
                  MP_LIPS_LOWER_OUTER, *MP_EYELIDS["L"], *MP_EYELIDS["R"],
                  *MP_BROWS_UPPER.values(), *MP_NOSE_BASE.values()):
        bad = [(a, b) for a, b in zip(chain, chain[1:]) if not surf.has_edge(a, b)]
        if bad:
            raise ValueError(f"MediaPipe: {bad} are not mesh edges")
    loops = surf.boundary_loops()
    if len(loops) != 1:
        raise ValueError("MediaPipe: expected one boundary loop (mouth and eyes closed over)")
    p: dict[str, int] = {}
    p["2.2"], p["2.3"], p["2.4"], p["2.5"] = 13, 14, 308, 78
    p["8.1"], p["8.2"], p["8.3"], p["8.4"] = 0, 17, 291, 61
    lip_points(surf, p, MP_LIPS_UPPER_INNER, MP_LIPS_LOWER_INNER,
               MP_LIPS_UPPER_OUTER, MP_LIPS_LOWER_OUTER)
    p["3.7"], p["3.11"], p["3.12"], p["3.8"] = 263, 362, 33, 133
    lid_points(surf, p, MP_EYELIDS)
    # brows: the upper brow contour, which matches the height of ICT's iBUG brow points
    p["4.1"], p["4.5"] = MP_BROWS_UPPER["L"][0], MP_BROWS_UPPER["L"][-1]
    p["4.2"], p["4.6"] = MP_BROWS_UPPER["R"][0], MP_BROWS_UPPER["R"][-1]
    brow_points(surf, p, MP_BROWS_UPPER)
    profile = midline_profile(surf)
    nose_points(surf, p, profile)
    # 9.5/9.4: the lateral end of the nose-base contour from 9.15, where the ala meets the lip
    if MP_NOSE_BASE["L"][0] != p["9.15"]:
        raise ValueError("MediaPipe: the nose-base contour does not start at 9.15")
    p["9.5"], p["9.4"] = MP_NOSE_BASE["L"][-1], MP_NOSE_BASE["R"][-1]
    alar_points(surf, p)
    chin_points(surf, p, profile)
    # jaw line = the mesh's outer boundary (the face oval) below the eyes
    (oval,) = loops
    k = oval.index(p["2.1"])
    oval = oval[k:] + oval[:k]
    below_eyes = [i for i in oval if v[i, 1] < v[p["3.7"], 1]]
    proportional_points(surf, p, profile, {"L": below_eyes, "R": below_eyes})
    return p


# --- checks and output ---------------------------------------------------------------------------

# (left, right) pairs; every FDP not listed is a midline point.
PAIRS = {"2.4": "2.5", "2.6": "2.7", "2.8": "2.9", "2.11": "2.12", "2.13": "2.14",
         "3.1": "3.2", "3.3": "3.4", "3.5": "3.6", "3.7": "3.12", "3.9": "3.10", "3.11": "3.8",
         "3.13": "3.14", "4.1": "4.2", "4.3": "4.4", "4.5": "4.6", "5.1": "5.2", "5.3": "5.4",
         "8.3": "8.4", "8.5": "8.6", "8.7": "8.8", "8.10": "8.9", "9.1": "9.2", "9.5": "9.4",
         "9.7": "9.6", "9.13": "9.14"}
LEFT, RIGHT = set(PAIRS), set(PAIRS.values())


def check_sides(name: str, surf: Surface, p: dict[str, int]) -> None:
    """Left FDPs at +X, right ones at -X, the rest at x = 0; pairs are mirror images; no vertex
    holds two FDPs."""
    problems = []
    for fdp, i in p.items():
        x = surf.v[i, 0]
        if (fdp in LEFT and not x > 0) or (fdp in RIGHT and not x < 0) \
                or (fdp not in LEFT | RIGHT and x != 0.0):
            problems.append(f"{fdp} at x = {x:+.4f}")
    for left, right in PAIRS.items():
        if left in p and surf.mirror[p[left]] != p[right]:
            problems.append(f"{left}/{right} are not mirror images")
    if len(set(p.values())) != len(p):
        problems.append("two FDPs share a vertex")
    if problems:
        raise ValueError(f"{name}: " + "; ".join(problems))


def write(root: Path, name: str, mesh: str, comment: str, points: dict[str, int],
          n_vertices: int) -> None:
    order = sorted(points, key=lambda k: tuple(int(t) for t in k.split(".")))
    doc = {"version": 1, "mesh": mesh, "comment": comment, "points": {k: points[k] for k in order}}
    path = root / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    sys.stdout.write(f"{name}: {len(points)} FDPs, mesh {mesh} ({n_vertices} vertices)\n")


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent.parent
    ap = argparse.ArgumentParser(description="Derive the sample's FDP landmark files.")
    ap.add_argument("--root", type=Path, default=here, help="project root to write into")
    ap.add_argument("--data", type=Path, default=here.parent / "shared" / "data",
                    help="the shared data folder (default: ../shared/data from the project root)")
    args = ap.parse_args(argv)

    ict, full_verts, full_faces, ibug = load_ict(args.data)
    ict_p = ict_points(ict, full_verts, full_faces, ibug)
    check_sides("ICT", ict, ict_p)

    mp_obj = args.data / "mediapipe-canonical-face" / "canonical_face_model.obj"
    mp_verts, mp_faces, _ = read_obj(mp_obj)
    mp = Surface(mp_verts, mp_faces)
    mp_p = mediapipe_points(mp)
    check_sides("MediaPipe", mp, mp_p)

    how = "tools/derive_landmarks.py, rules in docs/landmarks.md"
    write(args.root, "configs/sample/ict_face.landmarks.json", "ict_face",
          "ICT FaceKit generic_neutral_mesh.obj restricted to Face + both eyeballs (OBJ vertices "
          "0-9408 then 21451-24590, file order): iBUG-68 ids from vertex_indices.json plus "
          f"geometric rules; {how}", ict_p, len(ict.v))
    write(args.root, "tests/data/ict_full.landmarks.json", "generic_neutral_mesh",
          "ICT FaceKit generic_neutral_mesh.obj, all 26719 vertices: the points of "
          f"configs/sample/ict_face.landmarks.json in full-OBJ indexing; {how}",
          {k: ict_sample_to_full(i) for k, i in ict_p.items()}, len(full_verts))
    write(args.root, "configs/sample/mediapipe_face.landmarks.json", "mediapipe_face",
          "MediaPipe canonical_face_model.obj (vertex i = Face Mesh landmark i): landmark ids "
          f"checked on the geometry plus the geometric rules used for ICT; {how}",
          mp_p, len(mp_verts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
