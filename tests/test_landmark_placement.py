"""The geometric steps of landmark placement (fmc_pipeline/landmarks/detect.py), on meshes
whose answer is known by construction; no model runs here (test_landmark_detect.py runs it)."""

from __future__ import annotations

import numpy as np

from fmc_pipeline.landmarks import detect, rules
from fmc_pipeline.landmarks.render import Camera


def _grid(step: float = 0.05, half: float = 1.0) -> np.ndarray:
    axis = np.arange(-half, half + step / 2, step)
    x, y = np.meshgrid(axis, axis)
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def test_the_nose_tip_is_the_most_frontal_skin_vertex_within_reach():
    points = _grid()
    bump = np.exp(-((points[:, 0] - 0.2) ** 2 + (points[:, 1] + 0.1) ** 2) / 0.05)
    far = 2.0 * np.exp(-((points[:, 0] + 0.8) ** 2 + (points[:, 1] - 0.8) ** 2) / 0.01)
    points[:, 2] = bump + far  # a higher bump 1.3 away must not be taken
    skin = np.arange(len(points))
    placed = (np.array([0.05, 0.05, 0.8]), 5, 0.01, "nearest vertex", 4)
    tip, count, spread, how, index = rules.nose_tip(points, skin, placed,
                                                      np.array([0.0, 0.0, 1.0]), 0.5)
    assert np.allclose(tip, [0.2, -0.1, 1.0], atol=1e-9)
    assert (count, spread, how, index) == (5, 0.01, "most frontal", 4)
    # nothing within reach: the detected point stays
    assert rules.nose_tip(points, skin, (np.array([5.0, 5.0, 0.0]), 1, 0.0, "x", 4),
                            np.array([0.0, 0.0, 1.0]), 0.5)[3] == "x"


def test_an_opening_edge_is_not_taken_from_the_back_of_the_head():
    """A face plane at z = 0 with a square hole, the back of the head at z = -1 behind it (one
    mesh, as a remeshed skin is): a ray through the hole that meets nothing must snap to the
    hole's rim, not to the back vertex that happens to lie on the ray."""
    front = _grid()
    front = front[~((np.abs(front[:, 0]) < 0.09) & (np.abs(front[:, 1]) < 0.09))]
    back = _grid() + [0.0, 0.0, -1.0]
    vertices = np.concatenate([front, back])
    pool = np.arange(len(vertices))
    origin, direction = np.array([0.0, 0.05, 5.0]), np.array([0.0, 0.0, -1.0])
    up, scale, nothing = np.array([0.0, 1.0, 0.0]), 1.0, np.full(3, np.nan)
    unbounded = detect._beside_ray(vertices, pool, origin, direction, up, 1.0, 0.03)
    assert vertices[unbounded][2] == -1.0  # the failure the bound prevents
    stop = detect._stop(vertices, pool, nothing, origin, direction, scale)
    assert 5.0 < stop < 6.0  # past the face's depth (5 along the ray), before the back (6)
    assert detect._beside_ray(vertices, pool, origin, direction, up, 1.0, 0.03, stop) is None
    rim = detect._beside_ray(vertices, pool, origin, direction, up, 1.0, 0.06, stop)
    assert np.allclose(vertices[rim][1:], [0.1, 0.0])  # the upper rim, on the face
    # a ray that hit something (an eyeball at depth 5.2) bounds it SLIT_DEPTH past the hit
    eyeball = np.array([0.0, 0.05, -0.2])
    assert np.isclose(detect._stop(vertices, pool, eyeball, origin, direction, scale),
                      5.2 + detect.SLIT_DEPTH)


def test_brow_rays_start_from_their_landmark_moved_across_the_image():
    """Image right is the face's left in a front view; the shift scales with the view's
    eye-corner span."""
    vertices = _grid()
    gaze, up = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    camera = Camera.looking(gaze, up, vertices, size=64)
    assert np.allclose(camera.right, np.cross(up, gaze))  # the face's left
    rng = np.random.default_rng(3)
    origins, directions = camera.rays(rng.uniform(0, 64, 478), rng.uniform(0, 64, 478))
    moved, moved_directions = detect._shifted_rays(camera, origins, directions)
    assert moved.shape == (478 + len(detect.BIAS), 3)
    assert np.array_equal(moved[:478], origins)
    assert np.allclose(moved_directions, -gaze)
    span = np.linalg.norm(origins[263] - origins[33])
    for k, (fdp, (x, y)) in enumerate(detect.BIAS.items()):
        shift = moved[478 + k] - origins[detect.MEDIAPIPE_INDEX[fdp]]
        assert np.allclose(shift, span * (x * camera.right + y * camera.up))
    # every brow point moves up (MediaPipe puts them low); the ray table points at the copies
    assert all(y > 0 for _, y in detect.BIAS.values())
    assert {detect._RAY[f] for f in detect.BIAS} == set(range(478, 478 + len(detect.BIAS)))


def _slit_face():
    """A face plane (z = 0, 0.05 apart) with a mouth slit |x| < 0.275, |y| < 0.04: its rim is
    x = +-0.3 at the ends and y = +-0.05 above and below."""
    step, half = 0.05, 1.0
    count = int(round(2 * half / step)) + 1
    axis = np.linspace(-half, half, count)
    x, y = np.meshgrid(axis, axis)
    grid = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    keep = ~((np.abs(grid[:, 0]) < 0.275) & (np.abs(grid[:, 1]) < 0.04))
    index = np.full(len(grid), -1)
    index[keep] = np.arange(keep.sum())
    faces = []
    for row in range(count - 1):
        for col in range(count - 1):
            a, b = row * count + col, row * count + col + 1
            c, d = a + count, b + count
            if min(index[[a, b, c, d]]) >= 0:
                faces += [(index[a], index[b], index[d]), (index[a], index[d], index[c])]
    return grid[keep], np.array(faces)


def _hits_at(scene, rays_per_view: list[dict[int, tuple[float, float]]]) -> detect._Hits:
    """One view per dict: ray index -> (x, y) of a ray along -z; every other ray misses."""
    hits = detect._Hits()
    count = 478 + len(detect.BIAS)
    for rays in rays_per_view:
        origins = np.tile([50.0, 50.0, 5.0], (count, 1))
        for ray, (x, y) in rays.items():
            origins[ray] = [x, y, 5.0]
        directions = np.tile([0.0, 0.0, -1.0], (count, 1))
        hits.add_view(scene.cast(origins, directions), origins, directions)
    return hits


def test_a_corner_keeps_its_skin_hits_and_a_contour_point_pools_them_with_the_rim():
    """2.4 (inner lip corner): two views land on the skin past the slit's end, three look
    through the slit; the skin hits give the corner (the rim beside the rays through it would
    be the upper or lower lip, 0.1 from it). 2.2 (upper inner lip): three views through the slit
    snap to the upper rim at x = 0, 0.05, 0.1, two land on the skin above at x = 0.1, 0.15;
    the median of all five is at x = 0.1 (of the rim alone it would be 0.05)."""
    from fmc_pipeline.landmarks.render import Scene

    vertices, faces = _slit_face()
    scene = Scene(vertices, faces)
    corner, lip = detect._RAY["2.4"], detect._RAY["2.2"]
    views = [{corner: (0.31, 0.01), lip: (0.1, 0.07)}, {corner: (0.31, -0.01), lip: (0.15, 0.07)},
             {corner: (0.2, 0.0), lip: (0.0, 0.0)}, {corner: (0.2, 0.01), lip: (0.05, 0.0)},
             {corner: (0.2, -0.01), lip: (0.1, 0.0)}]
    points, diagnostics, _ = detect._place(scene, _hits_at(scene, views), 1.0,
                                           np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    assert np.allclose(vertices[points["2.4"]], [0.3, 0.0, 0.0])
    assert diagnostics["2.4"].snapped == "nearest vertex"
    assert diagnostics["2.4"].views == 2
    assert np.allclose(vertices[points["2.2"]], [0.1, 0.05, 0.0])
    assert diagnostics["2.2"].snapped == "opening boundary"


def test_the_nose_base_is_the_deepest_point_behind_the_chord_from_nose_tip_to_upper_lip():
    """A midline profile (y up, z out of the face) extruded across x: nose tip (0.5, 1.0),
    subnasale corner (0.2, 0.6), upper lip (0.0, 0.8). A dent beside the midline (x = 0.6, a
    "nostril") is deeper but not on the chord's plane, so the rays do not see it."""
    from fmc_pipeline.landmarks.render import Scene

    profile = np.array([[0.9, 0.4], [0.5, 1.0], [0.2, 0.6], [0.0, 0.8], [-0.5, 0.4]])
    ys = np.concatenate([np.linspace(a[0], b[0], 13)[:-1] for a, b in zip(profile, profile[1:])]
                        + [profile[-1:, 0]])
    zs = np.interp(-ys, -profile[:, 0], profile[:, 1])
    xs = np.linspace(-1.0, 1.0, 21)
    x, row = np.meshgrid(xs, np.arange(len(ys)))
    vertices = np.stack([x.ravel(), ys[row.ravel()], zs[row.ravel()]], axis=1)
    dent = (np.abs(vertices[:, 0] - 0.6) < 0.15) & (np.abs(vertices[:, 1] - 0.2) < 0.15)
    vertices[dent, 2] -= 0.5
    faces = []
    for r in range(len(ys) - 1):
        for c in range(len(xs) - 1):
            a, b = r * len(xs) + c, r * len(xs) + c + 1
            faces += [(a, b + len(xs), b), (a, a + len(xs), b + len(xs))]
    scene = Scene(vertices, np.array(faces))
    up, gaze = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    facing = scene.face_normals[:, 2].mean()
    assert facing > 0  # the profile's triangles face the viewer
    combined = {"9.3": (np.array([0.0, 0.5, 1.0]), 9, 0.0, "most frontal", 4),
                "8.1": (np.array([0.0, 0.0, 0.8]), 9, 0.0, "nearest vertex", 0),
                "9.15": (np.array([0.0, 0.35, 0.85]), 7, 0.01, "nearest vertex", 2)}
    on_skin = np.ones(len(scene.faces), dtype=bool)
    point, count, spread, how, index = rules.nose_base(scene, on_skin, combined, up, gaze,
                                                         outside=1.0)
    assert np.allclose(point, [0.0, 0.2, 0.6], atol=0.02)
    assert (count, spread, how, index) == (7, 0.01, "nose base", 2)
    # no corner behind the chord (a straight stretch of the profile): the detected point stays
    straight = {**combined, "9.3": (np.array([0.0, 0.0, 0.8]), 9, 0.0, "most frontal", 4),
                "8.1": (np.array([0.0, -0.4, 0.48]), 9, 0.0, "nearest vertex", 0)}
    assert rules.nose_base(scene, on_skin, straight, up, gaze, outside=1.0)[3] == "nearest vertex"


def test_the_ala_is_the_widest_nose_point_in_front_of_its_base_and_near_the_detected_one():
    """A nose ridge z = 1 - (x / 0.3)^2 (|x| < 0.3) on a cheek at z = 0, 0.02 apart; the alar
    base 9.5 at depth 0.2: the widest vertex in front of it is x = 0.26 (0.3 sqrt(0.8) = 0.268).
    A cheek bump in front of the base at x = 0.32-0.4 (a detected base too deep lets it in) lies
    beyond the detected point + ALA_SLACK and is not taken; heights outside 9.15-9.3 are not
    searched."""
    axis = np.round(np.arange(-0.6, 0.6001, 0.02), 6)
    x, y = np.meshgrid(axis, axis)
    vertices = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    ridge = np.abs(vertices[:, 0]) < 0.3
    vertices[ridge, 2] = 1 - (vertices[ridge, 0] / 0.3) ** 2
    cheek = (vertices[:, 0] >= 0.32) & (vertices[:, 0] <= 0.4)
    vertices[cheek, 2] = 0.4
    skin = np.arange(len(vertices))
    up, gaze, left = np.eye(3)[1], np.eye(3)[2], np.eye(3)[0]
    combined = {"9.1": (np.array([0.25, 0.0, 0.3]), 6, 0.01, "nearest vertex", 331),
                "9.5": (np.array([0.2, -0.1, 0.2]), 8, 0.01, "nearest vertex", 327),
                "9.15": (np.array([0.0, -0.1, 0.8]), 5, 0.0, "nose base", 2),
                "9.3": (np.array([0.0, 0.1, 1.0]), 9, 0.0, "most frontal", 4)}
    point, count, spread, how, index = rules.ala(vertices, skin, combined, "9.1", "9.5", left,
                                                   up, gaze, 1.0)
    assert np.isclose(point[0], 0.26) and -0.1 <= point[1] <= 0.1
    assert (count, spread, how, index) == (6, 0.01, "ala", 331)
    # the mirror side: outward is -left
    mirrored = {f: (c[0] * [-1, 1, 1], *c[1:]) for f, c in combined.items()}
    assert np.isclose(rules.ala(vertices, skin, mirrored, "9.1", "9.5", -left, up, gaze,
                                  1.0)[0][0], -0.26)
    # nothing in front of the base within reach: the detected point stays
    deep = {**combined, "9.5": (np.array([0.2, -0.1, 2.0]), 8, 0.01, "nearest vertex", 327)}
    assert rules.ala(vertices, skin, deep, "9.1", "9.5", left, up, gaze, 1.0)[3] == \
        "nearest vertex"



def _lips(gap: bool, between: str = "", flip: bool = False):
    """Two lips in profile (y up, z out of the face; about a tenth of the eye-corner distance
    tall each), extruded across x (0.05 apart): from the outer mid-points (y = +-0.11) each
    bulges to z = 0.53 and rolls back to z = 0.5 at the slit, the rows y = +-0.01 with a gap
    into the mouth between them for |x| < 0.25 (nothing behind it), or one crease row y = 0
    without. ``between``: "skin" puts a strip of the same mesh across the middle of the gap (a
    tongue modelled into the head), "teeth" a separate mesh there; returns (vertices, faces,
    on_skin). ``flip`` winds every triangle the other way (a mesh inside out)."""
    xs = np.round(np.arange(-0.3, 0.3001, 0.05), 6)
    ys = np.round(np.arange(-0.12, 0.12001, 0.005), 6)
    inner = 0.01 if gap else 0.0
    ys = ys[np.abs(ys) >= inner - 1e-9]
    zs = 0.5 + 0.03 * np.sin(np.pi * (np.abs(ys) - inner) / (0.12 - inner))
    x, row = np.meshgrid(xs, np.arange(len(ys)))
    vertices = np.stack([x.ravel(), ys[row.ravel()], zs[row.ravel()]], axis=1)
    faces = []
    for r in range(len(ys) - 1):
        for c in range(len(xs) - 1):
            if ys[r] < 0 < ys[r + 1] and max(abs(xs[c]), abs(xs[c + 1])) < 0.26:
                continue  # the gap; the lips join at its ends (one skin)
            a = r * len(xs) + c
            faces += [(a, a + 1, a + len(xs)), (a + 1, a + len(xs) + 1, a + len(xs))]
    skin_faces = len(faces)
    if between:
        start = len(vertices)
        strip = [(x0, y0, 0.45) for y0 in (-0.003, 0.003) for x0 in xs]
        vertices = np.concatenate([vertices, strip])
        faces += [(start + c, start + c + 1, start + len(xs) + c) for c in range(len(xs) - 1)]
        faces += [(start + c + 1, start + len(xs) + c + 1, start + len(xs) + c)
                  for c in range(len(xs) - 1)]
        if between == "skin":
            skin_faces = len(faces)
    faces = np.array(faces)[:, ::-1] if flip else np.array(faces)
    return vertices, faces, np.arange(len(faces)) < skin_faces


def _lip_points(gap: bool = True):
    inner = 0.01 if gap else 0.0
    def at(y):
        return np.array([0.0, y, 0.5 + 0.03 * np.sin(np.pi * (abs(y) - inner) / (0.12 - inner))])
    return {"8.1": (at(0.11), 9, 0.0, "nearest vertex", 0),
            "8.2": (at(-0.11), 9, 0.0, "nearest vertex", 17),
            "2.2": (at(0.03) + [0.03, 0, 0], 8, 0.01, "nearest vertex", 13),
            "2.3": (at(-0.03) + [-0.03, 0, 0], 7, 0.02, "opening boundary", 14)}


def test_the_inner_lip_mid_points_are_the_edges_of_the_slit_in_the_midline_profile():
    """MediaPipe's 13/14 rays land on the lips' front faces; 2.2/2.3 are where the lips part.
    Through a gap they are its upper and lower edge rows, at the sideways place of the corners'
    middle (without corners, each at its own detected one); teeth (another mesh) in the gap
    change nothing; lips that meet are found at the crease. Skin between the lips (two runs into
    the mouth), lips the wrong way round, a chord whose end is off the lips, or a slit too deep
    or too shallow behind the chord leave the points as detected."""
    from fmc_pipeline.landmarks.render import Scene

    up, gaze = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    vertices, faces, on_skin = _lips(gap=True)
    scene = Scene(vertices, faces)
    assert scene.face_normals[:, 2].min() > 0  # every triangle faces the viewer
    combined = _lip_points()
    placed = rules.lip_slit(scene, on_skin, combined, up, gaze, 1.0, outside=1.0)
    assert np.allclose(placed["2.2"][0], [0.05, 0.01, 0.5])
    assert np.allclose(placed["2.3"][0], [-0.05, -0.01, 0.5])
    assert placed["2.2"][1:] == (8, 0.01, "lip slit", 13)
    assert placed["2.3"][1:] == (7, 0.02, "lip slit", 14)
    vertices, faces, teeth = _lips(gap=True, between="teeth")
    placed = rules.lip_slit(Scene(vertices, faces), teeth, combined, up, gaze, 1.0, outside=1.0)
    assert np.allclose(placed["2.2"][0], [0.05, 0.01, 0.5])
    assert np.allclose(placed["2.3"][0], [-0.05, -0.01, 0.5])
    # the same mesh wound inside out, told so (as _place finds it)
    vertices, faces, _ = _lips(gap=True, flip=True)
    inside_out = Scene(vertices, faces)
    assert rules.lip_slit(inside_out, on_skin, combined, up, gaze, 1.0, outside=1.0) == {}
    placed = rules.lip_slit(inside_out, on_skin, combined, up, gaze, 1.0, outside=-1.0)
    assert np.allclose(placed["2.2"][0], [0.05, 0.01, 0.5])

    # with the corners detected, both take the sideways place of their middle: here the
    # midline, then 0.05 to the left (MPEG-4: the middle points of the inner lip contours)
    corners = {**combined, "2.4": (np.array([0.25, 0.0, 0.5]), 9, 0.0, "nearest vertex", 308),
               "2.5": (np.array([-0.25, 0.0, 0.5]), 9, 0.0, "nearest vertex", 78)}
    placed = rules.lip_slit(scene, on_skin, corners, up, gaze, 1.0, outside=1.0)
    assert np.allclose(placed["2.2"][0], [0.0, 0.01, 0.5])
    assert np.allclose(placed["2.3"][0], [0.0, -0.01, 0.5])
    corners["2.5"] = (np.array([-0.15, 0.0, 0.5]), *corners["2.5"][1:])
    placed = rules.lip_slit(scene, on_skin, corners, up, gaze, 1.0, outside=1.0)
    assert np.allclose(placed["2.2"][0], [0.05, 0.01, 0.5])
    assert np.allclose(placed["2.3"][0], [0.05, -0.01, 0.5])

    vertices, faces, closed = _lips(gap=False)
    crease = Scene(vertices, faces)
    placed = rules.lip_slit(crease, closed, _lip_points(gap=False), up, gaze, 1.0, outside=1.0)
    assert np.allclose(placed["2.2"][0], [0.05, 0.0, 0.5])
    assert np.allclose(placed["2.3"][0], [-0.05, 0.0, 0.5])

    vertices, faces, tongue = _lips(gap=True, between="skin")
    assert rules.lip_slit(Scene(vertices, faces), tongue, combined, up, gaze, 1.0,
                            outside=1.0) == {}
    upside_down = {**combined, "8.1": combined["8.2"], "8.2": combined["8.1"]}
    assert rules.lip_slit(scene, on_skin, upside_down, up, gaze, 1.0, outside=1.0) == {}
    off_the_lips = {**combined, "8.1": (np.array([0.0, 0.2, 0.5]), 9, 0.0, "x", 0)}
    assert rules.lip_slit(scene, on_skin, off_the_lips, up, gaze, 1.0, outside=1.0) == {}
    # the slit 0.008 behind the chord: more than SLIT_DEPTH at a tenth of the scale, and less
    # than 1 % of the chord if the chord is moved 0.006 back
    assert rules.lip_slit(scene, on_skin, combined, up, gaze, 0.05, outside=1.0) == {}
    behind = {**combined, **{f: (combined[f][0] - [0, 0, 0.006], *combined[f][1:])
                             for f in ("8.1", "8.2")}}
    assert rules.lip_slit(scene, on_skin, behind, up, gaze, 1.0, outside=1.0) == {}
    far = {**combined, "2.2": (np.array([0.03, 0.03, 0.65]), 8, 0.01, "nearest vertex", 13)}
    assert "2.2" not in rules.lip_slit(scene, on_skin, far, up, gaze, 1.0,
                                         outside=1.0)  # LIP_REACH

    # and _place applies it: rays at MediaPipe's 13/14 on the lips' front faces
    rays = {detect._RAY["8.1"]: (0.0, 0.11), detect._RAY["8.2"]: (0.0, -0.11),
            detect._RAY["2.2"]: (0.03, 0.03), detect._RAY["2.3"]: (-0.03, -0.03)}
    points, diagnostics, _ = detect._place(scene, _hits_at(scene, [rays] * 3), 1.0, up, gaze)
    assert np.allclose(scene.vertices[points["2.2"]], [0.05, 0.01, 0.5])
    assert np.allclose(scene.vertices[points["2.3"]], [-0.05, -0.01, 0.5])
    assert diagnostics["2.2"].snapped == diagnostics["2.3"].snapped == "lip slit"
    # inside out, _place finds the outside itself
    points, diagnostics, _ = detect._place(inside_out, _hits_at(inside_out, [rays] * 3), 1.0,
                                           up, gaze)
    assert np.allclose(inside_out.vertices[points["2.2"]], [0.05, 0.01, 0.5])
    # closed lips: the slit is the crease; welded there, one point takes the next row (each
    # FDP its own vertex); a corner's ray on the upper lip moves into the crease
    rays[detect._RAY["2.4"]] = (0.2, 0.005)
    points, diagnostics, _ = detect._place(crease, _hits_at(crease, [rays] * 3), 1.0, up, gaze)
    lips = sorted(round(float(crease.vertices[points[f]][1]), 6) for f in ("2.2", "2.3"))
    assert lips in ([0.0, 0.005], [-0.005, 0.0])
    assert crease.vertices[points["2.2"]][1] > crease.vertices[points["2.3"]][1]
    assert np.allclose(crease.vertices[points["2.4"]], [0.2, 0.0, 0.5])
    assert diagnostics["2.4"].snapped == "lip fold"


def test_an_inner_lip_corner_moves_back_into_the_fold_where_the_lips_meet():
    """The rays through MediaPipe's corners meet the lips in front of the fold. A column of
    rays through the detected corner finds it: a crease deeper than the column's ends; where
    the column still passes into an open mouth, the first column further out that does not
    (where the lips meet); on a smooth bulge, or a fold beyond LIP_REACH, the corner stays."""
    from fmc_pipeline.landmarks.render import Scene

    up, gaze = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    slit = {f: (np.array([0.0, 0.0, 0.5]), 9, 0.0, "lip slit", 0) for f in ("2.2", "2.3")}
    vertices, faces, on_skin = _lips(gap=True)
    gap = Scene(vertices, faces)
    corner = (np.array([0.2, 0.0, 0.52]), 6, 0.01, "nearest vertex", 308)
    placed = rules.lip_corners(gap, on_skin, {**slit, "2.4": corner}, up, gaze, 1.0, outside=1.0)
    assert 0.25 <= placed["2.4"][0][0] <= 0.27 and abs(placed["2.4"][0][1]) <= 0.01
    assert np.isclose(placed["2.4"][0][2], 0.5)
    assert placed["2.4"][1:] == (6, 0.01, "lip fold", 308)
    vertices, faces, closed = _lips(gap=False)
    crease = Scene(vertices, faces)
    above = {**slit, "2.5": (np.array([-0.2, 0.01, 0.52]), 6, 0.01, "nearest vertex", 78)}
    assert np.allclose(rules.lip_corners(crease, closed, above, up, gaze, 1.0,
                                           outside=1.0)["2.5"][0],
                       [-0.2, 0.0, 0.5], atol=1e-6)
    # the upper lip's bulge seen by a column half as tall: no fold
    bulge = {**slit, "2.4": (np.array([0.2, 0.06, 0.53]), 6, 0.01, "nearest vertex", 308)}
    assert rules.lip_corners(crease, closed, bulge, up, gaze, 0.5, outside=1.0) == {}
    far = {**slit, "2.4": (np.array([0.2, 0.0, 0.65]), 6, 0.01, "nearest vertex", 308)}
    assert rules.lip_corners(gap, on_skin, far, up, gaze, 1.0, outside=1.0) == {}


EYE_FIRST = rules.EYE_END_STEPS[0]


def _eye(hole: bool = True, lash: bool = False, height: float = 0.05):
    """A face plane z = 0 (0.02 apart) with an almond eye opening |y| < height (1 - u^2),
    u = (x - 0.5) / 0.25: its ends at x = 0.25 and 0.75. Behind it an eyeball plane at z = -0.2,
    another mesh (not skin); ``lash``: a separate strip in front of the upper lid's outer end
    (x 0.68-0.85, y 0.065-0.095), as lashes are."""
    axis = np.round(np.arange(-0.1, 1.1001, 0.02), 6)
    x, y = np.meshgrid(axis, np.round(np.arange(-0.3, 0.3001, 0.02), 6))
    face = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    cols = len(axis)
    faces = []
    for r in range(x.shape[0] - 1):
        for c in range(cols - 1):
            a = r * cols + c
            for tri in ((a, a + 1, a + cols + 1), (a, a + cols + 1, a + cols)):
                cx, cy = face[list(tri), :2].mean(axis=0)
                u = (cx - 0.5) / 0.25
                if hole and abs(u) < 1 and abs(cy) < height * (1 - u * u):
                    continue
                faces.append(tri)
    skin_faces = len(faces)
    ball = np.array([[0.2, -0.2, -0.2], [0.8, -0.2, -0.2], [0.8, 0.2, -0.2], [0.2, 0.2, -0.2]])
    vertices = np.concatenate([face, ball])
    n = len(face)
    faces += [(n, n + 1, n + 2), (n, n + 2, n + 3)]
    if lash:
        strip = [[0.68, 0.065, 0.05], [0.85, 0.065, 0.05], [0.85, 0.095, 0.05], [0.68, 0.095, 0.05]]
        n = len(vertices)
        vertices = np.concatenate([vertices, strip])
        faces += [(n, n + 1, n + 2), (n, n + 2, n + 3)]
    on_skin = np.arange(len(faces)) < skin_faces
    return vertices, np.array(faces), on_skin


def test_an_outer_eye_corner_is_the_lateral_end_of_the_eye_opening():
    """Columns of rays from the inner corner out through the detected outer one pass onto the
    eyeball until the opening ends: the corner is there, whether it was detected inside the
    opening or beyond its end; a closed eye, or an end too far from the detected point, leaves
    the point as detected."""
    from fmc_pipeline.landmarks.render import Scene

    up, gaze = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    vertices, faces, on_skin = _eye()
    scene = Scene(vertices, faces)
    inner = (np.array([0.27, 0.0, 0.0]), 9, 0.0, "nearest vertex", 362)
    for detected_x in (0.7, 0.79):  # short of the end, and beyond it
        outer = (np.array([detected_x, 0.005, 0.0]), 8, 0.01, "nearest vertex", 263)
        placed = rules.eye_outer_corners(scene, on_skin, {"3.7": outer, "3.11": inner}, up,
                                           gaze, 1.0, outside=1.0)
        assert abs(placed["3.7"][0][0] - 0.75) < 0.02 and abs(placed["3.7"][0][1]) < 0.01
        assert placed["3.7"][1:] == (8, 0.01, "eye end", 263)
    assert "3.11" not in placed  # the inner corner keeps its point
    far = (np.array([0.95, 0.0, 0.0]), 8, 0.01, "nearest vertex", 263)
    assert rules.eye_outer_corners(scene, on_skin, {"3.7": far, "3.11": inner}, up, gaze,
                                     1.0, outside=1.0) == {}
    # the right eye's pair, and the same at half the size
    placed = rules.eye_outer_corners(scene, on_skin, {"3.12": outer, "3.8": inner}, up, gaze,
                                       1.0, outside=1.0)
    assert abs(placed["3.12"][0][0] - 0.75) < 0.02
    half = Scene(vertices * 0.5, faces)
    halved = {f: (c[0] * 0.5, *c[1:]) for f, c in (("3.7", outer), ("3.11", inner))}
    placed = rules.eye_outer_corners(half, on_skin, halved, up, gaze, 0.5, outside=1.0)
    assert abs(placed["3.7"][0][0] - 0.375) < 0.01
    # an end not seen leaves the point: lashes over the columns, or still open at the last step
    lashes_vertices, lashes_faces, lashes_skin = _eye(lash=True)
    near_end = (np.array([0.74, 0.005, 0.0]), 8, 0.01, "nearest vertex", 263)
    assert rules.eye_outer_corners(Scene(lashes_vertices, lashes_faces), lashes_skin,
                                     {"3.7": near_end, "3.11": inner}, up, gaze, 1.0,
                                     outside=1.0) == {}
    # ... which refine, casting the eye rules without the open shells, sees through
    refined = rules.refine(Scene(lashes_vertices, lashes_faces),
                           {"3.7": near_end, "3.11": inner}, lashes_skin,
                           np.unique(lashes_faces[lashes_skin]), up, gaze, 1.0, outside=1.0)
    assert refined["3.7"][3] == "eye end" and abs(refined["3.7"][0][0] - 0.75) < 0.02
    short = (np.array([0.6, 0.0, 0.0]), 8, 0.01, "nearest vertex", 263)
    assert rules.eye_outer_corners(scene, on_skin, {"3.7": short, "3.11": inner}, up, gaze,
                                     1.0, outside=1.0) == {}
    # an eye wide open in the middle: the first columns (0.08 above and below) do not reach
    # across it and are passed over until one does
    wide_vertices, wide_faces, wide_skin = _eye(height=0.12)
    wide = Scene(wide_vertices, wide_faces)
    first = rules._column(wide, wide_skin, inner[0] + EYE_FIRST * (outer[0] - inner[0]), up,
                          gaze, 1.0, rules.LIP_SLIT_RAYS, outside=1.0)
    assert first is None
    placed = rules.eye_outer_corners(wide, wide_skin, {"3.7": outer, "3.11": inner}, up, gaze,
                                     1.0, outside=1.0)
    assert abs(placed["3.7"][0][0] - 0.75) < 0.02 and abs(placed["3.7"][0][1]) < 0.01
    closed = Scene(*_eye(hole=False)[:2])
    assert rules.eye_outer_corners(closed, _eye(hole=False)[2], {"3.7": outer, "3.11": inner},
                                     up, gaze, 1.0, outside=1.0) == {}
    # and _place applies it (the eyeball is another mesh, so not the skin)
    rays = {detect._RAY["3.7"]: (0.79, 0.005), detect._RAY["3.11"]: (0.22, 0.0)}
    points, diagnostics, _ = detect._place(scene, _hits_at(scene, [rays] * 3), 1.0, up, gaze)
    assert diagnostics["3.7"].snapped == "eye end"
    assert abs(scene.vertices[points["3.7"]][0] - 0.75) < 0.02


def test_the_lid_mid_points_are_the_edges_of_the_eye_opening_above_and_below_them():
    """A column of rays through the middle of the detected upper and lower lid points passes
    onto the eyeball between the lid margins: each point takes the opening's rim vertex on its
    own side, keeping its sideways position, whether it was detected on the lid or inside the
    opening; a closed eye leaves them as detected."""
    from fmc_pipeline.landmarks.render import Scene

    up, gaze = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    vertices, faces, on_skin = _eye()
    scene = Scene(vertices, faces)
    skin_faces = faces[on_skin]
    edges = np.sort(np.concatenate([skin_faces[:, [0, 1]], skin_faces[:, [1, 2]],
                                    skin_faces[:, [2, 0]]]), axis=1)
    unique, uses = np.unique(edges, axis=0, return_counts=True)
    rim = set(unique[uses == 1].ravel().tolist())  # the opening's boundary (and the outline)
    combined = {"3.1": (np.array([0.52, 0.07, 0.0]), 9, 0.0, "nearest vertex", 386),
                "3.3": (np.array([0.52, -0.03, 0.0]), 8, 0.0, "opening boundary", 374)}
    placed = rules.lid_edges(scene, on_skin, combined, up, gaze, 1.0, outside=1.0)
    upper, lower = placed["3.1"][0], placed["3.3"][0]
    assert np.isclose(upper[0], 0.52) and np.isclose(lower[0], 0.52)
    assert 0.0 < upper[1] < 0.07 and -0.07 < lower[1] < 0.0
    for point in (upper, lower):
        assert int(np.flatnonzero(np.all(np.isclose(vertices, point), axis=1))[0]) in rim
    assert placed["3.1"][1:] == (9, 0.0, "lid edge", 386)
    assert placed["3.3"][1:] == (8, 0.0, "lid edge", 374)
    # detected at different sideways positions (the right eye's pair): both take the column's,
    # midway between them, where neither was detected
    apart = {"3.2": (np.array([0.50, 0.07, 0.0]), 9, 0.0, "nearest vertex", 159),
             "3.4": (np.array([0.58, -0.03, 0.0]), 8, 0.0, "nearest vertex", 145)}
    placed = rules.lid_edges(scene, on_skin, apart, up, gaze, 1.0, outside=1.0)
    right_upper, right_lower = placed["3.2"][0], placed["3.4"][0]
    assert np.isclose(right_upper[0], 0.54) and np.isclose(right_lower[0], 0.54)
    assert 0.03 < right_upper[1] < 0.07 and -0.07 < right_lower[1] < -0.03  # the margins
    closed_vertices, closed_faces, closed_skin = _eye(hole=False)
    assert rules.lid_edges(Scene(closed_vertices, closed_faces), closed_skin, combined, up,
                             gaze, 1.0, outside=1.0) == {}
    # and _place applies it
    rays = {detect._RAY["3.1"]: (0.52, 0.07), detect._RAY["3.3"]: (0.52, -0.03)}
    points, diagnostics, _ = detect._place(scene, _hits_at(scene, [rays] * 3), 1.0, up, gaze)
    assert diagnostics["3.1"].snapped == diagnostics["3.3"].snapped == "lid edge"
    assert np.allclose(vertices[points["3.1"]], upper)


def test_the_eye_rules_cast_without_the_open_shells_a_head_lays_over_its_eyes():
    """Open meshes other than the skin (lashes, occlusion shells; here the lash strip and the
    eyeball plane of _eye) are left out of the eye rules' scene, closed ones (an eyeball
    sphere) and the skin kept; a scene with no open shell comes back as it is."""
    import trimesh

    from fmc_pipeline.landmarks.render import Scene

    vertices, faces, on_skin = _eye(lash=True)
    ball = trimesh.creation.icosphere(subdivisions=1, radius=0.1)
    closed = np.asarray(ball.faces) + len(vertices)
    vertices = np.concatenate([vertices, np.asarray(ball.vertices) + [0.5, 0.0, -0.3]])
    faces = np.concatenate([faces, closed])
    on_skin = np.concatenate([on_skin, np.zeros(len(closed), bool)])
    scene = Scene(vertices, faces)
    kept, kept_skin = rules.without_open_shells(scene, on_skin)
    assert len(kept.faces) == on_skin.sum() + len(closed)  # the plane and strip (4) are gone
    assert kept_skin.sum() == on_skin.sum() and not kept_skin[-len(closed):].any()
    assert np.array_equal(kept.faces[-len(closed):], closed)
    bare = Scene(vertices, faces[on_skin | (np.arange(len(faces)) >= len(faces) - len(closed))])
    assert rules.without_open_shells(bare, kept_skin)[0] is bare
