"""The OBJ adapter keeps the file's vertex order, groups and extras; errors carry line numbers."""

from pathlib import Path

import numpy as np
import pytest

from fmc_pipeline.errors import AssetError, OutputError
from fmc_pipeline.io import ReadOptions, read_face, write_face
from fmc_pipeline.io.obj import ObjDocument, read_obj, shape_file_path, write_obj
from fmc_pipeline.model import BlendShape, FaceAsset, Mesh

DATA = Path(__file__).parents[2].parent / "shared" / "data"
ICT = DATA / "ict-facekit"
ICT_NEUTRAL = ICT / "generic_neutral_mesh.obj"
MEDIAPIPE = DATA / "mediapipe-canonical-face" / "canonical_face_model.obj"
ICT_MATERIALS = {"M_Face", "M_BackHead", "M_GumsTongue", "M_Teeth", "M_ScleraLeft", "M_IrisLeft",
                 "M_ScleraRight", "M_IrisRight", "M_LacrimalFluid", "M_EyeBlend",
                 "M_EyeOcclusion", "M_EyeLashes"}
FACE_VERTICES = 9409  # ICT README: face region = vertices [0:9408], polygons [0:9229]

# ../shared/data is part of the test set-up: the shared_data fixture fails (never skips) without it
needs_ict = needs_mediapipe = pytest.mark.usefixtures("shared_data")


def ict_shapes() -> dict[str, Path]:
    return {p.stem: p for p in sorted(ICT.glob("*.obj")) if p != ICT_NEUTRAL}


@pytest.fixture(scope="module")
def ict():
    return read_obj(ICT_NEUTRAL, ReadOptions(blendshapes=ict_shapes()))


@pytest.fixture(scope="module")
def ict_face():
    return read_obj(ICT_NEUTRAL, ReadOptions(mesh=["M_Face"], blendshapes=ict_shapes()))


def write(tmp_path: Path, text: str, name: str = "m.obj", newline: str = "\n") -> Path:
    path = tmp_path / name
    path.write_bytes(text.replace("\n", newline).encode())
    return path


def read(path: Path, **options) -> FaceAsset:
    return read_obj(path, ReadOptions(**options))


def shape(asset: FaceAsset, name: str) -> BlendShape:
    return next(s for s in asset.blendshapes if s.name == name)


TRIANGLE = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"


# ------------------------------------------------------------------------------- real data


@needs_ict
def test_ict_neutral_keeps_every_v_line_in_order(ict):
    mesh = ict.mesh
    assert mesh.vertex_count == 26_719
    assert len(mesh.face_vertex_counts) == 26_384
    assert np.bincount(mesh.face_vertex_counts).tolist() == [0, 0, 0, 548, 25_836]
    np.testing.assert_array_equal(mesh.points[0], [0, -2.48251, 11.8387])
    assert ict.format == "obj" and isinstance(ict.document, ObjDocument)
    assert len(ict.document.texcoord_lines) == 28_911


@needs_ict
def test_ict_materials_are_groups_and_face_is_its_readme_block(ict):
    groups = ict.mesh.groups
    assert set(groups) == ICT_MATERIALS
    np.testing.assert_array_equal(groups["M_Face"], np.arange(FACE_VERTICES))
    np.testing.assert_array_equal(groups["M_Teeth"], np.arange(17_039, 21_451))  # README table


@needs_ict
def test_ict_blendshapes_are_deltas_from_the_neutral(ict):
    assert [s.name for s in ict.blendshapes] == list(ict_shapes())
    jaw = shape(ict, "jawOpen")
    moving = jaw.moving_vertices(1e-4)
    assert len(moving) > 1000
    assert np.abs(jaw.deltas).max() > 1.0
    assert jaw.metadata["source"] == str(ICT / "jawOpen.obj")
    blink = shape(ict, "eyeBlink_L").moving_vertices(1e-4)
    assert 0 < len(blink) < len(moving)


@needs_ict
def test_ict_face_selection_keeps_indices_and_deltas(ict, ict_face):
    mesh = ict_face.mesh
    assert mesh.vertex_count == FACE_VERTICES
    assert len(mesh.face_vertex_counts) == 9_230
    np.testing.assert_array_equal(ict_face.document.source_vertex_indices,
                                  np.arange(FACE_VERTICES))
    np.testing.assert_array_equal(mesh.points, ict.mesh.points[:FACE_VERTICES])
    assert list(mesh.groups) == ["M_Face"]
    np.testing.assert_array_equal(shape(ict_face, "jawOpen").deltas,
                                  shape(ict, "jawOpen").deltas[:FACE_VERTICES])


@needs_ict
def test_ict_selection_by_string_and_through_the_registry():
    asset = read_face(ICT_NEUTRAL, ReadOptions(mesh="M_Teeth"))
    assert asset.mesh.vertex_count == 4_412
    np.testing.assert_array_equal(asset.document.source_vertex_indices, np.arange(17_039, 21_451))
    np.testing.assert_array_equal(asset.mesh.groups["M_Teeth"], np.arange(4_412))


@needs_ict
def test_ict_unknown_group_lists_the_available_ones():
    with pytest.raises(AssetError, match=r"no group named 'Face'; available: .*M_Face") as err:
        read(ICT_NEUTRAL, mesh=["Face"])
    assert err.value.file == str(ICT_NEUTRAL)


@needs_mediapipe
def test_mediapipe_vertex_i_is_line_i():
    mesh = read(MEDIAPIPE).mesh
    assert mesh.vertex_count == 468
    assert mesh.face_vertex_counts.tolist() == [3] * 898
    lines = MEDIAPIPE.read_text().splitlines()[:468]
    assert all(line.startswith("v ") for line in lines)
    expected = np.array([[float(x) for x in line.split()[1:4]] for line in lines])
    np.testing.assert_array_equal(mesh.points, expected)


# ------------------------------------------------------------------------------ syntax cases


def test_negative_indices_are_relative_to_the_vertices_so_far(tmp_path):
    path = write(tmp_path, TRIANGLE + "f -3 -2 -1\nv 1 1 0\nf -3 -1 -2\n")
    mesh = read(path).mesh
    assert mesh.face_vertex_indices.tolist() == [0, 1, 2, 1, 3, 2]


def test_all_corner_forms_and_mixed_files(tmp_path):
    text = (TRIANGLE + "v 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n"
            "f 1/1 2/2 3/3\nf 2//1 4//1 3//1\nf 1/1/1 2/2/1 4/3/1\nf 1 2 4\n")
    asset = read(write(tmp_path, text))
    assert asset.mesh.face_vertex_indices.tolist() == [0, 1, 2, 1, 3, 2, 0, 1, 3, 0, 1, 3]
    doc = asset.document
    assert doc.face_texcoords.tolist() == [0, 1, 2, -1, -1, -1, 0, 1, 2, -1, -1, -1]
    assert doc.face_normals.tolist() == [-1, -1, -1, 0, 0, 0, 0, 0, 0, -1, -1, -1]


@pytest.mark.parametrize("form", ["{v}", "{v}/{v}", "{v}//{v}", "{v}/{v}/{v}"])
def test_uniform_corner_forms(tmp_path, form):
    corners = " ".join(form.format(v=i) for i in (1, 2, 3))
    text = TRIANGLE + "vt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\nvn 0 0 1\nvn 0 0 1\n" + f"f {corners}\n"
    assert read(write(tmp_path, text)).mesh.face_vertex_indices.tolist() == [0, 1, 2]


def test_quads_and_ngons_stay_polygons(tmp_path):
    text = ("v 0 0 0\nv 1 0 0\nv 2 1 0\nv 1 2 0\nv 0 1 0\nv 3 3 0\n"
            "f 1 2 3 4 5\nf 2 3 6 4\nf 1 2 5\n")
    mesh = read(write(tmp_path, text)).mesh
    assert mesh.face_vertex_counts.tolist() == [5, 4, 3]
    assert len(mesh.triangles()) == 3 + 2 + 1


def test_w_colours_comments_unknown_statements_are_ignored(tmp_path):
    text = ("# header\n\nmtllib a.mtl\nv 0 0 0 1.0\nv 1 0 0 0.5 0.5 0.5\n  v 0 1 0 # tail\n"
            "vp 0.1 0.2\ncstype bspline\ns 1\nl 1 2\nf 1 2 3 # done\n")
    asset = read(write(tmp_path, text))
    np.testing.assert_array_equal(asset.mesh.points, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert asset.document.vertex_tails == {0: "1.0", 1: "0.5 0.5 0.5"}
    assert asset.document.mtllibs == ["mtllib a.mtl"]


def test_line_continuations_join_and_keep_line_numbers(tmp_path):
    text = "v 0 \\\n 0 0\nv 1 0 0\nv 0 1 \\\n0\nf 1 2 \\\n 3\nf 1 2 x\n"
    path = write(tmp_path, text)
    with pytest.raises(AssetError, match=r"line 8: bad face vertex 'x'"):
        read(path)
    path.write_text(text.replace("f 1 2 x\n", ""))
    mesh = read(path).mesh
    np.testing.assert_array_equal(mesh.points, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert mesh.face_vertex_indices.tolist() == [0, 1, 2]


def test_crlf_reads_like_lf(tmp_path):
    text = "o thing\r\nusemtl skin\n" + TRIANGLE + "v 1 1 0\nf 1/1 2/1 3/1\nf 2 4 3\nvt 0 0\n"
    lf = read(write(tmp_path, text, "lf.obj")).mesh
    crlf = read(write(tmp_path, text, "crlf.obj", newline="\r\n")).mesh
    np.testing.assert_array_equal(lf.points, crlf.points)
    np.testing.assert_array_equal(lf.face_vertex_indices, crlf.face_vertex_indices)
    assert crlf.groups.keys() == {"thing", "skin"} and crlf.name == "thing"


def test_o_g_usemtl_become_groups_and_select_non_contiguous_vertices(tmp_path):
    text = ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nv 1 1 0\nv 2 0 0\n"
            "o head\ng skin left\nusemtl mat\nf 1 2 3\n"
            "g eye\nf 2 5 6\n"
            "o other\ng\nusemtl mat2\nf 4 5 6\n")
    asset = read(write(tmp_path, text))
    groups = {k: v.tolist() for k, v in asset.mesh.groups.items()}
    assert groups == {"head": [0, 1, 2, 4, 5], "skin": [0, 1, 2], "left": [0, 1, 2],
                      "mat": [0, 1, 2, 4, 5], "eye": [1, 4, 5], "other": [3, 4, 5],
                      "mat2": [3, 4, 5]}
    eye = read(write(tmp_path, text), mesh=["eye", "skin"])
    assert eye.document.source_vertex_indices.tolist() == [0, 1, 2, 4, 5]
    np.testing.assert_array_equal(eye.mesh.points, asset.mesh.points[[0, 1, 2, 4, 5]])
    assert eye.mesh.face_vertex_indices.tolist() == [0, 1, 2, 1, 3, 4]
    assert {k: v.tolist() for k, v in eye.mesh.groups.items()} == {
        "head": [0, 1, 2, 3, 4], "skin": [0, 1, 2], "left": [0, 1, 2], "mat": [0, 1, 2, 3, 4],
        "eye": [1, 3, 4]}


def test_the_first_kind_of_group_that_splits_the_file_gives_its_meshes(tmp_path):
    """ObjDocument.mesh_pieces: objects, else groups, else materials, the first that splits
    the file into pieces sharing no vertex; overlapping groups are no pieces."""
    quads = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nv 6 5 5\nv 5 6 5\nv 9 9 9\n"

    def pieces(text):
        return [(n, v.tolist()) for n, v in read(write(tmp_path, quads + text))
                .document.mesh_pieces()]

    # objects split it (their groups overlap: 'g skin' in both)
    assert pieces("o head\ng skin\nf 1 2 3\no hat\ng skin\nf 4 5 6\nf 5 6 7\n") == [
        ("head", [0, 1, 2]), ("hat", [3, 4, 5, 6])]
    # one object: the groups split it
    assert pieces("o all\ng a\nf 1 2 3\ng b\nf 4 5 6 7\n") == [("a", [0, 1, 2]),
                                                                   ("b", [3, 4, 5, 6])]
    # materials meeting at a seam (vertex 3) and a face in two groups: no pieces
    assert pieces("usemtl a\nf 1 2 3\nusemtl b\nf 3 4 5\nf 5 6 7\n") == []
    assert pieces("g a b\nf 1 2 3\ng c\nf 4 5 6 7\n") == []
    # a vertex no face uses, or a face under no name: no pieces
    assert pieces("o a\nf 1 2 3\no b\nf 4 5 6\n") == []
    assert pieces("f 1 2 3\no b\nf 4 5 6 7\n") == []
    # a read of some groups is one mesh
    selected = read(write(tmp_path, quads + "o a\nf 1 2 3\no b\nf 4 5 6 7\n"), mesh="b")
    assert selected.document.mesh_pieces() == []


@needs_ict
def test_ict_materials_share_seams_so_its_obj_is_one_mesh(ict):
    assert ict.document.mesh_pieces() == []  # M_Face and M_BackHead share the seam's vertices


def test_selecting_nothing_or_in_a_file_without_groups_is_an_error(tmp_path):
    path = write(tmp_path, TRIANGLE + "usemtl skin\nf 1 2 3\n")
    with pytest.raises(AssetError, match=r"mesh: empty selection; available: skin"):
        read(path, mesh=[])
    path = write(tmp_path, TRIANGLE + "f 1 2 3\n")
    with pytest.raises(AssetError, match=r"no group named 'skin'; available: \(none"):
        read(path, mesh="skin")


def test_a_file_without_faces_is_a_point_cloud(tmp_path):
    mesh = read(write(tmp_path, TRIANGLE)).mesh
    assert mesh.vertex_count == 3 and mesh.face_vertex_counts.size == 0 and mesh.groups == {}


# ------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("text, message", [
    (TRIANGLE + "f 1 2 4\n", r"line 4: vertex index 4 is out of range \(3 defined\)"),
    (TRIANGLE + "f 0 1 2\n", r"line 4: vertex index 0 is out of range"),
    ("v 0 0 0\nv 1 0 0\nf -1 -2 -3\nv 0 1 0\n", r"line 3: vertex index -3 is out of range \(2 "),
    (TRIANGLE + "vt 0 0\nf 1/1 2/2 3/1\n", r"line 5: texture coordinate index 2 is out of range"),
    (TRIANGLE + "f 1//2 2//2 3//2\n", r"line 4: normal index 2 is out of range \(0 defined\)"),
    ("v 0 0 0\nv 1 zero 0\nv 0 1 0\n", r"line 2: non-numeric vertex coordinate in '1 zero 0'"),
    ("v 0 0 0\nv 1,5 0 0\n", r"line 2: non-numeric vertex coordinate"),
    ("# c\nv 0 0 0\n\nv 1 nan 0\n", r"line 4: non-finite vertex coordinate '1 nan 0'"),
    ("v 0 0 0\nv 1 0 inf\n", r"line 2: non-finite vertex coordinate"),
    ("v 0 0 0\nv 1 0\n", r"line 2: 'v' needs x y z, got 2 numbers"),
    ("", r"no vertices"),
    ("# only a comment\nmtllib x.mtl\n", r"no vertices"),
    (TRIANGLE + "f 1 2 3\nf 1 2\n", r"line 5: face has 2 vertices, a polygon needs at least 3"),
    (TRIANGLE + "f 1/1/1/1 2 3\n", r"line 4: bad face vertex '1/1/1/1'"),
    (TRIANGLE + "f 1 2 3.5\n", r"line 4: bad face vertex '3.5'"),
    (TRIANGLE + "f /1 2 3\n", r"line 4: bad face vertex '/1'"),
    (TRIANGLE + "f 1 2 \u00b2\n", r"line 4: bad face vertex '\u00b2'"),
    (TRIANGLE + "f 1/1 2/1 3/x\n", r"line 4: bad face vertex '3/x'"),
    (TRIANGLE + "f 1 2 99999999999999999999\n", r"line 4: bad face vertex '9999"),
])
def test_bad_input_names_file_and_line(tmp_path, text, message):
    path = write(tmp_path, text, "bad.obj")
    with pytest.raises(AssetError, match=message) as err:
        read(path)
    assert str(err.value).startswith(f"{path}: ") and "\n" not in str(err.value)


def test_crlf_errors_count_lines_the_same(tmp_path):
    path = write(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", newline="\r\n")
    with pytest.raises(AssetError, match=r"line 4: vertex index 9"):
        read(path)


def test_blendshape_vertex_count_mismatch_names_both(tmp_path):
    neutral = write(tmp_path, TRIANGLE + "f 1 2 3\n", "neutral.obj")
    extra = write(tmp_path, TRIANGLE + "v 9 9 9\n", "extra.obj")
    with pytest.raises(AssetError, match=r"extra\.obj: blendshape has 4 vertices but the neutral "
                                         r".*neutral\.obj has 3"):
        read(neutral, blendshapes={"smile": extra})


def test_blendshape_missing_or_bad_file_is_named(tmp_path):
    neutral = write(tmp_path, TRIANGLE + "f 1 2 3\n", "neutral.obj")
    with pytest.raises(AssetError, match=r"nope\.obj: blendshape file not found"):
        read(neutral, blendshapes={"smile": tmp_path / "nope.obj"})
    bad = write(tmp_path, "v 0 0 0\nv 1 0 0\n# x\nv 0 nan 0\n", "bad.obj")
    with pytest.raises(AssetError, match=r"bad\.obj: line 4: non-finite"):
        read(neutral, blendshapes={"smile": bad})
    short = write(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1\n", "short.obj")
    with pytest.raises(AssetError, match=r"short\.obj: line 3: 'v' needs x y z"):
        read(neutral, blendshapes={"smile": short})


def test_blendshape_reads_only_v_lines_with_the_selection(tmp_path):
    neutral = write(tmp_path, TRIANGLE + "v 5 5 5\ng a\nf 1 2 3\ng b\nf 2 3 4\n", "n.obj")
    moved = write(tmp_path, "v 0 0 1\r\nv 1 0 0 1.0\r\nv 0 1 0\r\nv 5 5 7\r\nf junk\r\n", "s.obj")
    full = read(neutral, blendshapes={"up": moved})
    np.testing.assert_array_equal(full.blendshapes[0].deltas,
                                  [[0, 0, 1], [0, 0, 0], [0, 0, 0], [0, 0, 2]])
    part = read(neutral, mesh="a", blendshapes={"up": str(moved)})
    np.testing.assert_array_equal(part.blendshapes[0].deltas, [[0, 0, 1], [0, 0, 0], [0, 0, 0]])


# ---------------------------------------------------------------------------------- writing


def test_shape_file_names_are_sanitised(tmp_path):
    assert shape_file_path(tmp_path / "face.obj", "jawOpen") == tmp_path / "face_jawOpen.obj"
    assert shape_file_path(tmp_path / "face.obj", "smile left/1").name == "face_smile_left_1.obj"
    assert shape_file_path(tmp_path / "f.obj", "../x:é").name == "f_.._x__.obj"


@needs_ict
def test_ict_round_trip_reproduces_the_source_files(ict, tmp_path):
    paths = write_face(tmp_path / "face.obj", ict)
    assert paths == [tmp_path / "face.obj", *(shape_file_path(tmp_path / "face.obj", n)
                                                for n in ict_shapes())]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)
    _assert_same_but_v_numbers(ICT_NEUTRAL, paths[0])
    _assert_same_but_v_numbers(ICT / "jawOpen.obj", tmp_path / "face_jawOpen.obj")
    back = read_obj(paths[0], ReadOptions(blendshapes={
        n: shape_file_path(paths[0], n) for n in ict_shapes()}))
    _assert_same_asset(back, ict)


def _assert_same_but_v_numbers(source: Path, written: Path):
    """Line for line the same, but the v numbers' formatting and the mtllib path, which must
    still reach the source's material library from where the file was written."""
    a, b = source.read_text().split("\n"), written.read_text().split("\n")
    assert len(a) == len(b)
    for x, y in zip(a, b):
        if x.startswith("v "):
            assert [float(t) for t in x.split()[1:]] == [float(t) for t in y.split()[1:]]
        elif x.startswith("mtllib"):
            assert ((written.parent / y.split()[1]).resolve()
                    == (source.parent / x.split()[1]).resolve())
        else:
            assert x == y


def _assert_same_asset(back: FaceAsset, asset: FaceAsset):
    np.testing.assert_array_equal(back.mesh.face_vertex_counts, asset.mesh.face_vertex_counts)
    np.testing.assert_array_equal(back.mesh.face_vertex_indices, asset.mesh.face_vertex_indices)
    np.testing.assert_allclose(back.mesh.points, asset.mesh.points, rtol=2.0**-24, atol=0)
    assert [s.name for s in back.blendshapes] == [s.name for s in asset.blendshapes]
    scale = np.abs(asset.mesh.points).max()
    for got, want in zip(back.blendshapes, asset.blendshapes):
        np.testing.assert_allclose(got.deltas, want.deltas, rtol=0, atol=scale * 2.0**-23)


@needs_ict
def test_ict_face_selection_writes_its_own_vt_and_material(ict_face, tmp_path):
    out = tmp_path / "face.obj"
    write_face(out, ict_face)
    text = out.read_text()
    library = next(x for x in text.splitlines() if x.startswith("mtllib")).split()[1]
    assert (out.parent / library).resolve() == (ICT / "ICTFaceModelMaterial.mtl").resolve()
    assert "usemtl M_Face\n" in text
    assert "M_BackHead" not in text
    back = read_obj(out, ReadOptions(blendshapes={"jawOpen": shape_file_path(out, "jawOpen")}))
    assert list(back.mesh.groups) == ["M_Face"]
    np.testing.assert_array_equal(back.mesh.face_vertex_indices, ict_face.mesh.face_vertex_indices)
    used = np.unique(ict_face.document.face_texcoords[: ict_face.mesh.face_vertex_indices.size])
    assert len(back.document.texcoord_lines) == len(used)
    src, dst = ict_face.document, back.document
    corners = slice(0, ict_face.mesh.face_vertex_indices.size)  # M_Face is the first block
    original_vt = [src.texcoord_lines[i] for i in src.face_texcoords[corners]]
    written_vt = [dst.texcoord_lines[i] for i in dst.face_texcoords]
    assert original_vt == written_vt
    np.testing.assert_allclose(back.blendshapes[0].deltas, shape(ict_face, "jawOpen").deltas,
                               atol=1e-6)


def test_plain_mesh_round_trip_keeps_polygons_and_shapes(tmp_path):
    rng = np.random.default_rng(3)
    points = rng.normal(size=(6, 3)) * 10
    mesh = Mesh(points, [5, 4, 3], [0, 1, 2, 3, 4, 1, 2, 5, 3, 0, 1, 4], name="m")
    shapes = (BlendShape("smile left/1", rng.normal(size=(6, 3))),
              BlendShape("b", np.zeros((6, 3))))
    asset = FaceAsset(mesh, shapes)
    paths = write_obj(tmp_path / "out.obj", asset, {})
    assert [p.name for p in paths] == ["out.obj", "out_smile_left_1.obj", "out_b.obj"]
    back = read_obj(paths[0], ReadOptions(blendshapes={"smile left/1": paths[1], "b": paths[2]}))
    _assert_same_asset(back, asset)
    assert back.mesh.face_vertex_counts.tolist() == [5, 4, 3]


def test_float32_values_round_trip_exactly(tmp_path):
    points = np.random.default_rng(4).normal(size=(50, 3)).astype(np.float32) * 1e3
    mesh = Mesh(points.astype(np.float64), [3], [0, 1, 2])
    write_obj(tmp_path / "f.obj", FaceAsset(mesh), {})
    back = read(tmp_path / "f.obj").mesh.points
    np.testing.assert_array_equal(back.astype(np.float32), points)


def test_kept_document_preserves_extras_crlf_and_edited_points(tmp_path):
    text = ("# made by hand\nmtllib a.mtl\no head\nv 0 0 0 1 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n"
            "vt 0 0\nvt 1 0\nvn 0 0 1\ng skin\nusemtl mat\ns 1\nf 1/1/1 2/2/1 3/1/1\n"
            "usemtl other\nf 2/2/1 4/1/1 3/1/1\nl 1 2\n")
    source = write(tmp_path, text, "src.obj", newline="\r\n")
    asset = read(source)
    edited = FaceAsset(asset.mesh.with_points(asset.mesh.points + 0.5), (), asset.path, "obj",
                       asset.document)
    write_obj(tmp_path / "out.obj", edited, {})
    expected = text.replace("v 0 0 0 1 0 0", "v 0.5 0.5 0.5 1 0 0").replace(
        "v 1 0 0\n", "v 1.5 0.5 0.5\n").replace("v 0 1 0", "v 0.5 1.5 0.5").replace(
        "v 1 1 0", "v 1.5 1.5 0.5")
    assert (tmp_path / "out.obj").read_bytes() == expected.replace("\n", "\r\n").encode()


def test_changed_topology_drops_the_document(tmp_path):
    asset = read(write(tmp_path, TRIANGLE + "v 1 1 0\nvt 0 0\nusemtl m\nf 1/1 2/1 3/1\n"))
    mesh = Mesh(asset.mesh.points, [3, 3], [0, 1, 2, 1, 3, 2])
    write_obj(tmp_path / "out.obj", FaceAsset(mesh, document=asset.document), {})
    text = (tmp_path / "out.obj").read_text()
    assert "vt" not in text and "usemtl" not in text and "f 2 4 3\n" in text


def test_unwritable_folder_raises_output_error_and_writes_nothing(tmp_path):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")
    asset = FaceAsset(Mesh(np.eye(3), [3], [0, 1, 2]), (BlendShape("s", np.ones((3, 3))),))
    with pytest.raises(OutputError, match=r"not_a_folder/out\.obj: cannot write"):
        write_face(blocker / "out.obj", asset)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["not_a_folder"]


def test_failure_on_a_later_file_leaves_existing_outputs_untouched(tmp_path):
    (tmp_path / "out.obj").write_text("old neutral")
    (tmp_path / "out_s.obj").mkdir()  # a folder where the blendshape file should go
    asset = FaceAsset(Mesh(np.eye(3), [3], [0, 1, 2]), (BlendShape("s", np.ones((3, 3))),))
    with pytest.raises(OutputError, match=r"out_s\.obj: a folder is in the way"):
        write_obj(tmp_path / "out.obj", asset, {})
    assert (tmp_path / "out.obj").read_text() == "old neutral"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.obj", "out_s.obj"]


def test_failure_while_staging_a_later_file_changes_nothing(tmp_path):
    """A shape file name too long for the file system fails after the neutral was staged."""
    (tmp_path / "out.obj").write_text("old neutral")
    long_name = "s" * 237  # out_<name>.obj fits in 255 bytes, its staging name does not
    asset = FaceAsset(Mesh(np.eye(3), [3], [0, 1, 2]), (BlendShape(long_name, np.ones((3, 3))),))
    with pytest.raises(OutputError, match=r"cannot write: File name too long"):
        write_obj(tmp_path / "out.obj", asset, {})
    assert (tmp_path / "out.obj").read_text() == "old neutral"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.obj"]


def test_clashing_shape_names_and_overwriting_inputs_are_refused(tmp_path):
    mesh = Mesh(np.eye(3), [3], [0, 1, 2])
    ones = np.ones((3, 3))
    clash = FaceAsset(mesh, (BlendShape("a b", ones), BlendShape("a_b", ones)))
    with pytest.raises(OutputError, match="same file name"):
        write_obj(tmp_path / "out.obj", clash, {})
    source = write(tmp_path, TRIANGLE + "f 1 2 3\n", "src.obj")
    with pytest.raises(OutputError, match="would overwrite an input"):
        write_obj(source, read(source), {})
    assert not list(tmp_path.glob("out*"))


def test_written_obj_still_finds_its_material_library(tmp_path):
    """mtllib is rewritten relative to where the output lands, so materials stay linked."""
    source = tmp_path / "in" / "face.obj"
    source.parent.mkdir()
    (source.parent / "mat.mtl").write_text("newmtl skin\n")
    source.write_text("mtllib mat.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl skin\nf 1 2 3\n")
    asset = read_obj(source, ReadOptions())
    out = tmp_path / "deep" / "out" / "face.obj"
    write_obj(out, asset, {})
    line = next(x for x in out.read_text().splitlines() if x.startswith("mtllib"))
    assert (out.parent / line.split()[1]).resolve() == (source.parent / "mat.mtl").resolve()
    selected = read_obj(source, ReadOptions(mesh="skin"))
    write_obj(out, selected, {})
    line = next(x for x in out.read_text().splitlines() if x.startswith("mtllib"))
    assert (out.parent / line.split()[1]).resolve() == (source.parent / "mat.mtl").resolve()
