"""Where MPEG-4 defines a feature point by the face's shape, the rule that finds it on the mesh.

MediaPipe reads a face from its shading, so its landmark rays land on the front faces of the
lips and lids, beside the nose tip's extremum, in the alar groove: a few per cent of the
eye-corner distance from the points the standard defines by the geometry (decision 017). Each
rule here takes the combined point :mod:`.detect` found and moves it onto that geometry: the
nose tip (9.3), the nose base (9.15), the alae (9.1/9.2), the inner-lip mid-points at the slit
(2.2/2.3), the inner-lip corners in the fold (2.4/2.5), the outer eye corners at the opening's
end (3.7/3.12) and the lids' mid-points on its edges (3.1-3.4). Every rule keeps the detected
point when it finds no clear answer (the opening closed over by the mesh, teeth in the way,
an answer farther than LIP_REACH), and works on meshes wound inside out (``outside``). The eye
rules look past the open shells a production head lays over its eyes (lashes, occlusion).

A combined point is ``(point (3,), views used, spread, how it was placed, MediaPipe index)``;
``scale`` is the face's eye-corner distance, ``on_skin`` (F,) bool per triangle.
"""

from __future__ import annotations

import numpy as np

from ..geometry import boundary_vertices
from .render import Hits, Scene

# x eye-corner distance: how far behind the surface in front of it an opening's edge may lie
# (behind a ray's hit, the lips' chord or a lid column's front end; detect.py's opening snap too)
SLIT_DEPTH = 0.1
NOSE_REACH = 0.25           # x eye-corner distance: the nose tip is the most frontal skin
#                             vertex this near the detected one (decision 017)
NOSE_BASE_RAYS = 41         # rays along the chord nose tip - upper lip that find 9.15
LIP_SLIT_RAYS = 81          # rays along the chord 8.1 - 8.2 that find the slit (0.2-0.3 % of
#                             the eye-corner distance apart: a closed slit is a few rays wide),
#                             and along each column of CORNER_SPAN below (0.2 % apart)
LIP_REACH = 0.1             # x eye-corner distance: how far a lip or eye point found by the
#                             geometry may lie from the detected one (the moves measured were
#                             0-4 %; decision 017, eighth round)
CORNER_SPAN = 0.08          # x eye-corner distance: a column of rays through a detected inner
#                             lip corner (or beside an outer eye corner) reaches this far above
#                             and below it ...
LIP_CORNER_FOLD = 0.01      # ... and finds a lip fold there if it is this much deeper than the
#                             column's ends (set a priori; 0.005 placed the same corners on
#                             all 9 faces measured, 0.02 on 8: decision 017, eighth round)
# The outer eye corners' columns, as fractions of the way from the inner corner to the detected
# outer one (0.0125 of an eye's width is about 0.4 % of the eye-corner distance).
EYE_END_STEPS = tuple(np.round(np.arange(0.6, 1.30001, 0.0125), 4))
_EYES = (("3.7", "3.11"), ("3.12", "3.8"))  # (outer, inner) corner of the face's left, right eye
_LIDS = (("3.1", "3.3"), ("3.2", "3.4"))    # (upper, lower) lid mid-point of the left, right eye
ALA_REACH = 0.25            # x eye-corner distance: the ala (9.1/9.2) is searched this near
#                             the detected point ...
ALA_SLACK = 0.02            # ... and no more than this lateral of it (decision 017)


def refine(scene: Scene, combined: dict, on_skin: np.ndarray, skin_vertices: np.ndarray,
           up: np.ndarray, gaze: np.ndarray, scale: float, *, outside: float) -> dict:
    """``combined`` with every rule applied whose inputs were detected, in order: a rule may
    use the points an earlier one placed (the lip corners need the slit)."""
    combined = dict(combined)
    if "9.3" in combined:
        combined["9.3"] = nose_tip(scene.vertices, skin_vertices, combined["9.3"], gaze,
                                   NOSE_REACH * scale)
    if all(f in combined for f in ("9.15", "9.3", "8.1")):
        combined["9.15"] = nose_base(scene, on_skin, combined, up, gaze, outside=outside)
    for wing, base, side in (("9.1", "9.5", 1.0), ("9.2", "9.4", -1.0)):
        if all(f in combined for f in (wing, base, "9.15", "9.3")):
            combined[wing] = ala(scene.vertices, skin_vertices, combined, wing, base,
                                 side * np.cross(up, gaze), up, gaze, scale)
    if all(f in combined for f in ("2.2", "2.3", "8.1", "8.2")):
        slit = lip_slit(scene, on_skin, combined, up, gaze, scale, outside=outside)
        combined.update(slit)
        if "2.2" in slit and "2.3" in slit:  # a mouth whose slit is seen: its corners' folds
            combined.update(lip_corners(scene, on_skin, combined, up, gaze, scale,
                                        outside=outside))
    eyes, on_eye_skin = without_open_shells(scene, on_skin)
    combined.update(eye_outer_corners(eyes, on_eye_skin, combined, up, gaze, scale,
                                      outside=outside))
    combined.update(lid_edges(eyes, on_eye_skin, combined, up, gaze, scale, outside=outside))
    return combined


def without_open_shells(scene: Scene, on_skin: np.ndarray) -> tuple[Scene, np.ndarray]:
    """The scene the eye rules cast into, and its ``on_skin``: the skin and every closed mesh
    (the eyeballs), without the open shells a production head lays over and around its eyes
    (lashes, occlusion and tear-line meshes, a cornea). A column of rays across a lid meets a
    lash or an occlusion shell before the lid margin and is no longer across a single opening,
    so on ICT's full head neither eye rule fired (decision 017, tenth round). The mouth's rules
    keep the whole scene: the slit is seen into a mouth bag, which is open too. A mesh with
    no open shell besides its skin is returned as it is."""
    faces, component = scene.faces, scene.components
    opened = np.unique(component[boundary_vertices(faces, len(scene.vertices))])
    keep = on_skin | ~np.isin(component[faces[:, 0]], opened)
    if keep.all():
        return scene, on_skin
    return Scene(scene.vertices, faces[keep]), on_skin[keep]


def nose_tip(vertices: np.ndarray, skin: np.ndarray, placed: tuple, gaze: np.ndarray,
             reach: float) -> tuple:
    """9.3 is defined by the geometry (MPEG-4: the nose tip): the most frontal skin vertex
    within ``reach`` of the detected point. MediaPipe's landmark 4 sits a few per cent of the
    eye-corner distance above it and wanders with the view; the extremum does not."""
    centre, count, spread, _, index = placed
    near = skin[np.linalg.norm(vertices[skin] - centre, axis=1) <= reach]
    if not len(near):
        return placed
    tip = vertices[near[np.argmax(vertices[near] @ gaze)]]
    return tip, count, spread, "most frontal", index


def nose_base(scene: Scene, on_skin: np.ndarray, combined: dict, up: np.ndarray,
              gaze: np.ndarray, rays: int = NOSE_BASE_RAYS, *, outside: float) -> tuple:
    """9.15 is the concave corner of the midline profile between the nose tip 9.3 and the
    upper lip 8.1 (subnasale; the rule the sample's points were derived by, docs/landmarks.md).
    Rays from the front and below (45 degrees: the corner faces that way) through the chord
    9.3-8.1, the hit deepest behind the chord. MediaPipe's landmark 2 lands on the columella or
    the lip, up to 13 % of the eye-corner distance off (identity 1004); rays through the
    chord see only the midline's outside, never the inside of a nostril (decision 017)."""
    placed = combined["9.15"]
    tip, lip = combined["9.3"][0], combined["8.1"][0]
    chord = lip - tip
    length = float(np.linalg.norm(chord))
    if length <= 0:
        return placed
    chord = chord / length
    direction = -(gaze - up) / np.linalg.norm(gaze - up)
    along = tip + np.outer(np.linspace(0.05, 0.95, rays), lip - tip)
    hits = scene.cast(along - direction * 2 * length, np.tile(direction, (rays, 1)))
    ok = _landed(hits, on_skin, outside=outside)
    if not ok.any():
        return placed
    rel = hits.point[ok] - tip
    across = rel - np.outer(rel @ chord, chord)
    outward = gaze - chord * float(gaze @ chord)  # in the profile's plane, out of the face
    depth = -(across @ (outward / np.linalg.norm(outward)))
    if depth.max() <= 0.01 * length:
        return placed  # no concave corner: keep the detected point
    _, count, spread, _, index = placed
    return hits.point[ok][int(np.argmax(depth))], count, spread, "nose base", index


def ala(vertices: np.ndarray, skin: np.ndarray, combined: dict, fdp: str, base: str,
        outward: np.ndarray, up: np.ndarray, gaze: np.ndarray, scale: float) -> tuple:
    """9.1/9.2 (nostril outer border) is the widest point of the ala: the most lateral skin
    vertex between the heights of 9.15 and 9.3 in front of the alar base 9.5/9.4 (the rule the
    sample's points were derived by, docs/landmarks.md), within ALA_REACH of the detected point
    and at most ALA_SLACK more lateral than it. MediaPipe's 331/102 sit in the alar-facial
    groove, up to 11 % of the eye-corner distance off (median 7 % over the faces measured),
    mostly behind the ala; the bound keeps out a cheek that bulges in front of a detected base
    that is too deep (identity 1002) (decision 017)."""
    placed = combined[fdp]
    point = vertices[skin]
    low, high = sorted((float(combined["9.15"][0] @ up), float(combined["9.3"][0] @ up)))
    lateral = point @ outward
    near = ((np.linalg.norm(point - placed[0], axis=1) <= ALA_REACH * scale)
            & (point @ up >= low) & (point @ up <= high)
            & (point @ gaze >= float(combined[base][0] @ gaze))
            & (lateral <= float(placed[0] @ outward) + ALA_SLACK * scale))
    if not near.any():
        return placed
    _, count, spread, _, index = placed
    return point[np.flatnonzero(near)[np.argmax(lateral[near])]], count, spread, "ala", index


def _landed(hits: Hits, on_skin: np.ndarray, *, outside: float) -> np.ndarray:
    """Which rays met the skin from the outside (``outside``: -1 for a mesh wound inside out,
    as _place finds it): not an eyeball, a tooth, the inside of the head, or nothing."""
    landed = (hits.triangle >= 0) & (hits.facing * outside > 0)
    landed[landed] &= on_skin[hits.triangle[landed]]
    return landed


def lip_slit(scene: Scene, on_skin: np.ndarray, combined: dict, up: np.ndarray,
             gaze: np.ndarray, scale: float, rays: int = LIP_SLIT_RAYS, *,
             outside: float) -> dict:
    """2.2/2.3 are the middle points of the inner lip contours (MPEG-4): where the lips part or
    meet in the midline. MediaPipe's 13/14 lie on that line in the image, but a ray through
    them lands on the lip's front face, up to 4 % of the eye-corner distance in front of it
    (the identities). Rays from the front through the chord 8.1-8.2 find it (_slit_edges).
    Both points take the sideways position of the middle of the detected inner-lip corners
    2.4/2.5, the contours' ends (each its own detected one where a corner is missing): on a
    remesh of ICT's person 1006 MediaPipe read 13/14 2.5 % of the eye-corner distance to the
    side, and the clone followed (decision 017, twelfth round). Each takes the nearest skin
    vertex on its own side of the slit (a coarse mesh has no vertex on the midline), within
    LIP_REACH of that point. On lips welded along one crease row both cannot have it (each
    FDP is its own vertex): one takes the next row."""
    found = _slit_edges(scene, on_skin, combined["8.1"][0], combined["8.2"][0], up, gaze,
                        scale, rays, outside=outside)
    if found is None:
        return {}
    edges, slit = found
    skin = np.unique(scene.faces[on_skin])
    return _edge_vertices(scene, skin, float(slit @ up), _at_corners_middle(combined, up, gaze),
                          edges, {"2.2": 1.0, "2.3": -1.0}, up, gaze, scale, "lip slit",
                          keep_sideways=True)


def _at_corners_middle(combined: dict, up: np.ndarray, gaze: np.ndarray) -> dict:
    """``combined`` with 2.2/2.3 moved sideways to the middle of the corners 2.4/2.5."""
    if "2.4" not in combined or "2.5" not in combined:
        return combined
    sideways = np.cross(up, gaze)
    sideways /= np.linalg.norm(sideways)
    middle = (combined["2.4"][0] + combined["2.5"][0]) / 2
    moved = dict(combined)
    for fdp in ("2.2", "2.3"):
        point, *rest = combined[fdp]
        moved[fdp] = (point + sideways * float((middle - point) @ sideways), *rest)
    return moved


def _edge_vertices(scene: Scene, skin: np.ndarray, cut: float, combined: dict, edges: dict,
                   sides: dict, up: np.ndarray, gaze: np.ndarray, scale: float,
                   how: str, *, keep_sideways: bool) -> dict:
    """Each FDP of ``sides`` (+1: above the height ``cut``, -1: below it) takes the nearest skin
    vertex on its own side to its edge point, within LIP_REACH of its point in ``combined``
    (for the lips, the detected point moved to the corners' middle); a vertex
    on the cut (a crease row) belongs to both sides. ``keep_sideways``: the edge point moved to
    that point's sideways position first (a coarse mesh has no vertex on the midline
    the slit's rays run down)."""
    sideways = np.cross(up, gaze)
    sideways /= np.linalg.norm(sideways)
    height = scene.vertices[skin] @ up - cut
    placed = {}
    for fdp, sign in sides.items():
        centre, count, spread, _, index = combined[fdp]
        target = edges[fdp]
        if keep_sideways:
            target = target + sideways * float((centre - target) @ sideways)
        side = skin[sign * height >= -1e-6 * scale]
        if not len(side):
            continue
        vertex = side[np.argmin(np.linalg.norm(scene.vertices[side] - target, axis=1))]
        if np.linalg.norm(scene.vertices[vertex] - centre) <= LIP_REACH * scale:
            placed[fdp] = (scene.vertices[vertex], count, spread, how, index)
    return placed


def _slit_edges(scene: Scene, on_skin: np.ndarray, top: np.ndarray, bottom: np.ndarray,
                up: np.ndarray, gaze: np.ndarray, scale: float, rays: int, outside: float):
    """The slit between the lips on the chord ``top``-``bottom`` (8.1-8.2), seen from the
    front: ({"2.2": upper edge, "2.3": lower edge}, the slit's point), or None. Where one run
    of rays passes into the mouth (misses the skin: teeth and tongue are other meshes, or it
    sees the skin's inside) the edges are the hits either side of it; where every ray lands
    (lips closed) both are the deepest hit. Either must lie more than 1 % of the chord and at
    most SLIT_DEPTH behind the chord (not the back of a mouth cavity that is part of the
    skin). None for lips upside down, an end of the chord off the skin, or more than one run
    (skin between the lips)."""
    length = float(np.linalg.norm(bottom - top))
    if length <= 0 or float((top - bottom) @ up) <= 0:
        return None
    chord = (bottom - top) / length
    along = top + np.outer(np.linspace(0.05, 0.95, rays), bottom - top)
    hits = scene.cast(along + gaze * 2 * length, np.tile(-gaze, (rays, 1)))  # from in front
    landed = _landed(hits, on_skin, outside=outside)
    if not (landed[0] and landed[-1]):
        return None
    rel = hits.point - top
    across = rel - np.outer(rel @ chord, chord)
    outward = gaze - chord * float(gaze @ chord)
    depth = -(across @ (outward / np.linalg.norm(outward)))  # behind the chord
    missed = np.flatnonzero(~landed)
    if not len(missed):
        deepest = int(np.argmax(depth))
        upper = lower = deepest
        slit = hits.point[deepest]
    elif len(missed) == missed[-1] - missed[0] + 1:
        upper, lower = missed[0] - 1, missed[-1] + 1
        slit = along[(missed[0] + missed[-1]) // 2]
    else:
        return None
    if not all(0.01 * length < depth[i] <= SLIT_DEPTH * scale for i in (upper, lower)):
        return None
    return {"2.2": hits.point[upper], "2.3": hits.point[lower]}, slit


def _column(scene: Scene, on_skin: np.ndarray, point: np.ndarray, up: np.ndarray,
            gaze: np.ndarray, scale: float, rays: int, *, outside: float):
    """A vertical column of rays from the front through ``point``, CORNER_SPAN above and below
    it: (hits, the first and last ray of the one run that did not land on the skin, or None
    when all did). None for the whole answer when an end of the column missed or more than one
    run did (the column is not across a single opening)."""
    span = np.linspace(-CORNER_SPAN, CORNER_SPAN, rays) * scale
    # from one eye-corner distance in front of the point, far outside any lip or lid
    hits = scene.cast(point + gaze * scale + np.outer(span, up), np.tile(-gaze, (rays, 1)))
    landed = _landed(hits, on_skin, outside=outside)
    missed = np.flatnonzero(~landed)
    if not (landed[0] and landed[-1]) or (len(missed) and
                                          len(missed) != missed[-1] - missed[0] + 1):
        return None
    return hits, (missed[0], missed[-1]) if len(missed) else None


def lip_corners(scene: Scene, on_skin: np.ndarray, combined: dict, up: np.ndarray,
                gaze: np.ndarray, scale: float, rays: int = LIP_SLIT_RAYS, *,
                outside: float) -> dict:
    """2.4/2.5, the inner lip contour's corners, lie in the fold where the lips meet; the rays
    through MediaPipe's 308/78 meet the lips first, up to 3 % of the eye-corner distance in
    front of it (decision 017, eighth round). A column of rays from the front through the
    detected corner (_column) finds the fold: the deepest hit of the column's middle half if
    it is LIP_CORNER_FOLD deeper than the column's ends. Where the column passes into an open
    mouth the lips do not meet there yet: columns further out along the mouth (from the slit
    2.2-2.3 through the corner), 1 % of the eye-corner distance apart, are tried until one is
    closed. The skin vertex nearest the fold is then taken (_assign); a corner with no fold
    within LIP_REACH stays as detected."""
    placed = {}
    middle = slice(rays // 4, rays - rays // 4)
    slit = (combined["2.2"][0] + combined["2.3"][0]) / 2
    for fdp in ("2.4", "2.5"):
        if fdp not in combined:
            continue
        centre, count, spread, _, index = combined[fdp]
        out = (centre - slit) - gaze * float((centre - slit) @ gaze)
        out /= max(float(np.linalg.norm(out)), 1e-12)
        for step in np.arange(0.0, LIP_REACH + 1e-9, 0.01):
            point = centre + out * step * scale
            column = _column(scene, on_skin, point, up, gaze, scale, rays, outside=outside)
            if column is None or column[1] is None:
                break
        if column is None or column[1] is not None:
            continue  # off the lips, or open all the way
        hits = column[0]
        depth = -((hits.point - point) @ gaze)
        deepest = middle.start + int(np.argmax(depth[middle]))
        if depth[deepest] - max(depth[0], depth[-1]) <= LIP_CORNER_FOLD * scale:
            continue
        fold = hits.point[deepest]
        if np.linalg.norm(fold - centre) <= LIP_REACH * scale:
            placed[fdp] = (fold, count, spread, "lip fold", index)
    return placed


def eye_outer_corners(scene: Scene, on_skin: np.ndarray, combined: dict, up: np.ndarray,
                      gaze: np.ndarray, scale: float, rays: int = LIP_SLIT_RAYS, *,
                      outside: float) -> dict:
    """3.7/3.12, the outer eye corners, are where the lids meet at the lateral end of the eye
    opening (ICT's are on the lid-margin ring, docs/landmarks.md); MediaPipe's 263/33 rays land
    up to 5 % of the eye-corner distance beside it. Columns of rays (_column) are cast at
    EYE_END_STEPS of the way from the inner corner through the detected outer one; the corner
    is the middle of the last column, going out, whose rays pass into the opening (onto an
    eyeball or through a hole), if the next one is closed; columns before the first that
    crosses the opening (too short for a wide-open eye's middle) are passed over. An end not
    seen keeps the point: eyes closed over by the mesh (MediaPipe's face), a column after that
    not across a single opening (something other than an open shell in the way: refine casts
    the eye rules without lashes and occlusion meshes, without_open_shells), an opening still
    open at the last step, or a corner farther than LIP_REACH. The inner corners keep theirs:
    the medial canthus lies on the skin medial of the opening's end (docs/landmarks.md), and
    moving them too was worse (decision 017)."""
    placed = {}
    for outer, inner in _EYES:
        if outer not in combined or inner not in combined:
            continue
        corner, start = combined[outer][0], combined[inner][0]
        end, seen = None, False
        for step in EYE_END_STEPS:
            column = _column(scene, on_skin, start + step * (corner - start), up, gaze, scale,
                             rays, outside=outside)
            if column is None:  # not across a single opening (a lash, a lid's edge) ...
                if not seen:
                    continue  # ... not yet: too short for the eye's middle, as it opens wide
                end = None
                break  # ... after open ones: unseen
            seen = True
            if column[1] is None:
                if end is not None:
                    break  # the opening's end, seen: the first closed column after open ones
                continue
            hits, run = column
            end = (hits.point[run[0] - 1] + hits.point[run[1] + 1]) / 2
        else:
            end = None  # still open at the last step: the end was not seen
        if end is not None and np.linalg.norm(end - corner) <= LIP_REACH * scale:
            _, count, spread, _, index = combined[outer]
            placed[outer] = (end, count, spread, "eye end", index)
    return placed


def lid_edges(scene: Scene, on_skin: np.ndarray, combined: dict, up: np.ndarray,
              gaze: np.ndarray, scale: float, rays: int = LIP_SLIT_RAYS, *,
              outside: float) -> dict:
    """3.1-3.4, the lids' mid-points, are on the lid margins: the edges of the eye opening.
    As for the lips (lip_slit), a column of rays from the front through the middle of the
    detected upper and lower point (_column) finds them: the hits just above and below the run
    that passes into the opening (onto the eyeball), each no more than SLIT_DEPTH behind the
    column's front end. Both take the column's sideways position, the middle of the two
    detected points (MediaPipe's sideways reading of a lid moves with the tessellation: 3.2 on
    the ICT face and its 200 % remesh 2.5 % of the eye-corner distance apart), and each the
    nearest skin vertex on its own side of the opening, within LIP_REACH of its detected point
    (decision 017, ninth round: chosen on the warp and remesh_50 clones, each detected upright
    and turned). Eyes closed over by the mesh, or a column not across a single opening
    (something in the way that is not an open shell: without_open_shells), keep their
    points."""
    skin = np.unique(scene.faces[on_skin])
    placed = {}
    for upper, lower in _LIDS:
        if upper not in combined or lower not in combined:
            continue
        middle = (combined[upper][0] + combined[lower][0]) / 2
        column = _column(scene, on_skin, middle, up, gaze, scale, rays, outside=outside)
        if column is None or column[1] is None:
            continue
        hits, (first, last) = column  # the rays run from below the point to above it
        depth = -((hits.point - middle) @ gaze)
        front = min(depth[0], depth[-1])
        edges = {upper: hits.point[last + 1], lower: hits.point[first - 1]}
        if max(depth[last + 1], depth[first - 1]) - front > SLIT_DEPTH * scale:
            continue
        cut = float((edges[upper] + edges[lower]) @ up) / 2
        placed.update(_edge_vertices(scene, skin, cut, combined, edges,
                                     {upper: 1.0, lower: -1.0}, up, gaze, scale, "lid edge",
                                     keep_sideways=False))
    return placed
