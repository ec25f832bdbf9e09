"""Vertices with no honest counterpart on the source: the volumetric extension (known answers on
hand-made points) and, on ICT's full head cloned from ICT's face, the mouth that no longer tears.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fmc_pipeline.cloning.clone import CloneSettings, Face, PartPair, clone
from fmc_pipeline.cloning.interior import MouthFrame, extension_weights, honest, sides
from fmc_pipeline.evaluate import edges_of, stretch
from fmc_pipeline.io import ReadOptions, read_face
from fmc_pipeline.landmarks import fitting_fdps, load_landmarks

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "configs" / "sample"
ICT = REPO.parent / "shared" / "data" / "ict-facekit"


def test_a_uniform_motion_extends_unchanged_near_and_fades_to_exactly_nothing():
    grid = np.array([[x, y, 0.0] for x in range(-5, 6) for y in range(-5, 6)], float)
    near = np.array([[0.0, 0.0, 0.1], [2.0, 1.0, -0.05]])
    far = np.array([[0.0, 0.0, 3.01], [0.0, 0.0, 9.0]])
    interior = np.vstack([near, far])
    zeros = np.zeros(len(interior), dtype=np.int8)
    weights = extension_weights(interior, grid, zeros, np.zeros(len(grid), np.int8),
                                width=0.5, fade=1.0)
    motion = np.tile([0.0, 0.3, 0.0], (len(grid), 1))
    moved = weights @ motion
    # rows sum to the fade factor exp(-(r/fade)^2): a constant field stays constant near...
    np.testing.assert_allclose(moved[0], [0, 0.3 * np.exp(-0.01), 0], rtol=1e-12)
    np.testing.assert_allclose(moved[1], [0, 0.3 * np.exp(-0.0025), 0], rtol=1e-12)
    # ...and beyond 3 x fade of the honest surface it is exactly 0
    assert (moved[2:] == 0).all()


def test_each_side_of_the_mouth_takes_its_own_sides_motion():
    """Upper lip moving up, lower lip (the jaw) down: a mouth-bag vertex just below the slit
    goes down with the jaw, one just above goes up; no vertex blends the two."""
    frame = MouthFrame(np.zeros(3), np.array([0.0, 1.0, 0.0]), radius=5.0)
    lips = np.array([[x, y, 0.0] for x in np.linspace(-2, 2, 9) for y in (0.2, 0.4, -0.2, -0.4)])
    motion = np.where(lips[:, 1:2] > 0, [0.0, 0.1, 0.0], [0.0, -1.0, 0.0])
    bag = np.array([[0.0, 0.05, -0.5], [0.0, -0.05, -0.5], [1.0, -0.3, -1.0]])
    weights = extension_weights(bag, lips, frame.side(bag), frame.side(lips), width=0.3,
                                fade=2.0)
    moved = weights @ motion
    assert moved[0, 1] > 0 and moved[1, 1] < 0 and moved[2, 1] < 0
    nearest = np.array([[0.0, 0.2, 0.0], [0.0, -0.2, 0.0]])  # on each one's own side
    fade = np.exp(-(np.linalg.norm(bag[:2] - nearest, axis=1) / 2.0) ** 2)
    np.testing.assert_allclose(moved[0, 1], 0.1 * fade[0], rtol=1e-9)  # only the upper side
    np.testing.assert_allclose(moved[1, 1], -1.0 * fade[1], rtol=1e-9)  # only the lower side
    # outside the radius both sides lend
    assert frame.side(np.array([[0.0, 9.0, 0.0]]))[0] == 0


def test_an_eye_socket_is_split_by_lid_side_and_the_sides_join_at_the_corners():
    """An eye (label 2) beside the mouth: socket vertices behind the upper lid take the upper
    lid's motion (a blink: down), behind the lower lid the lower's (still); past the corners
    the side rule fades out (strength 0) and both lids lend."""
    corners = np.array([[-1.5, 0.0, 0.0], [1.5, 0.0, 0.0]])
    eye = MouthFrame(np.zeros(3), np.array([0.0, 1.0, 0.0]), 3.0, corners, label=2)
    mouth = MouthFrame(np.array([0.0, -8.0, 0.0]), np.array([0.0, 1.0, 0.0]), 4.0)
    lids = np.array([[x, y, 0.0] for x in np.linspace(-1.4, 1.4, 8) for y in (0.3, -0.3)])
    motion = np.where(lids[:, 1:2] > 0, [0.0, -0.8, 0.0], [0.0, 0.0, 0.0])
    socket = np.array([[0.0, 0.1, -0.6], [0.0, -0.1, -0.6], [2.2, 0.1, -0.6]])
    label, strength = sides([eye, mouth], socket)
    assert label.tolist() == [2, -2, 2]
    np.testing.assert_allclose(strength, [1.0, 1.0, 0.0])
    honest_label, _ = sides([eye, mouth], lids)
    weights = extension_weights(socket, lids, label, honest_label, width=0.3, fade=2.0,
                                strength=strength)
    moved = weights @ motion
    assert moved[0, 1] < -0.5 and moved[1, 1] == 0.0  # each lid's own side
    assert -0.8 < moved[2, 1] < 0  # beyond the corner: both lids lend
    # the mouth's frame labels its own side (+-1), the eye's never reach it
    assert sides([eye, mouth], np.array([[0.0, -7.5, 0.0]]))[0].tolist() == [1]


def test_on_the_surface_a_vertex_is_honest_whatever_its_normal():
    distance = np.array([0.0, 0.001, 0.05, 0.05, 0.3])
    cosine = np.array([-1.0, -0.5, 0.9, 0.1, 1.0])
    assert honest(distance, cosine, max_distance=0.25).tolist() == [True, True, True, False,
                                                                      False]


@pytest.fixture(scope="module")
def ict_head_jaw():
    """ICT's face (the sample) cloned onto ICT's full head, jawOpen, interior off and on."""
    if not ICT.is_dir():
        pytest.fail(f"{ICT} is missing: the tests need ../shared/data beside the checkout")
    source = read_face(SAMPLE / "ict_face.glb")
    source_marks = load_landmarks(SAMPLE / "ict_face.landmarks.json")
    head = read_face(ICT / "generic_neutral_mesh.obj",
                     ReadOptions(blendshapes={"jawOpen": ICT / "jawOpen.obj"}))
    head_marks = load_landmarks(REPO / "tests" / "data" / "ict_full.landmarks.json").points
    jaw = {s.name: s.deltas for s in source.blendshapes}["jawOpen"]
    eyes = {"eyes": np.arange(9409, 12549)}
    out = {}
    teeth = {"teeth": head.mesh.groups["M_Teeth"]}
    # bound (the paper), extended, and extended with the teeth (the source has none) as a
    # rigid part without a source part
    for key, enabled, parts in ((False, False, {}), (True, True, {}), ("teeth", True, teeth)):
        out[key] = clone(Face(source.mesh.points, source.mesh.triangles(), source_marks.points,
                              eyes, "source"),
                         Face(head.mesh.points, head.mesh.triangles(), head_marks, parts,
                              "target"),
                         [("jawOpen", jaw)], fitting_fdps(source_marks),
                         CloneSettings(interior=enabled), [PartPair(p) for p in parts])
    return head, out


def test_the_mouth_bag_no_longer_tears_on_jaw_open(ict_head_jaw):
    head, results = ict_head_jaw
    edges = edges_of(head.mesh.triangles())
    parts = {"gums_tongue": head.mesh.groups["M_GumsTongue"], "face": head.mesh.groups["M_Face"]}
    reference = stretch(head.mesh.points, edges, head.blendshapes[0].deltas, parts)
    bound = stretch(head.mesh.points, edges, results[False].deltas["jawOpen"], parts)
    extended = stretch(head.mesh.points, edges, results[True].deltas["jawOpen"], parts)
    # Bound to the lips, the tongue and gums tear into curtains: 2x ICT's own worst stretch
    # there; extended from their own side of the mouth, a quarter of it.
    assert bound["gums_tongue"] > 1.5 * reference["gums_tongue"]
    assert extended["gums_tongue"] < 0.5 * reference["gums_tongue"]
    assert extended["face"] == pytest.approx(reference["face"], rel=1e-4)  # the face: as ICT
    assert results[True].report["interior_vertices"] > 5000
    assert results[False].report["interior_vertices"] == 0


def test_away_from_the_source_face_the_head_moves_less_than_bound(ict_head_jaw):
    """Bound, the back of the skull follows whatever face triangle it reaches; extended, the
    motion fades with the distance from the honest skin (exactly 0 beyond 3 x fade: the unit
    test above; ICT's skull ends within that)."""
    head, results = ict_head_jaw
    ens0 = results[True].report["fapu"]["target"]["ens0"]
    face = read_face(SAMPLE / "ict_face.glb").mesh.points[:9409]
    far = cKDTree(face).query(head.mesh.points)[0] > 1.75 * ens0
    assert far.sum() > 100  # the back of the skull (ICT: ENS0 = 4.8 cm)
    bound = np.linalg.norm(results[False].deltas["jawOpen"][far], axis=1)
    extended = np.linalg.norm(results[True].deltas["jawOpen"][far], axis=1)
    assert extended.max() < 0.25 * bound.max()


def test_teeth_the_source_lacks_move_tooth_by_tooth_rigidly_with_their_side(ict_head_jaw):
    """Each of ICT's 32 teeth is one piece: bound to the lips, jawOpen stretches them 69x into
    curtains; as a rigid part without a source part each stays a solid tooth, the lower ones
    going down with the jaw as ICT's own do, the upper ones staying with the skull."""
    head, results = ict_head_jaw
    teeth = head.mesh.groups["M_Teeth"]
    edges = edges_of(head.mesh.triangles())
    bound = stretch(head.mesh.points, edges, results[False].deltas["jawOpen"], {"t": teeth})
    solid = stretch(head.mesh.points, edges, results["teeth"].deltas["jawOpen"], {"t": teeth})
    assert bound["t"] > 10 and solid["t"] == pytest.approx(1.0, abs=1e-9)
    reference = head.blendshapes[0].deltas[teeth]
    cloned = results["teeth"].deltas["jawOpen"][teeth]
    lower = reference[:, 1] < -0.5  # ICT's own jawOpen takes the lower teeth down > 5 mm
    assert lower.sum() > 1000 and (~lower).sum() > 1000
    assert (cloned[lower, 1] < -0.5).mean() > 0.95
    assert np.abs(cloned[~lower]).max() < 0.5 * np.abs(cloned[lower]).max()
