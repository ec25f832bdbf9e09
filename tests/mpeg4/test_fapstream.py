"""ASCII FAP stream files (reference section E): the real files in shared/data, format variants,
malformed input, and the writer (write > read is lossless)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fmc_pipeline.errors import AssetError, FmcError, OutputError
from fmc_pipeline.mpeg4 import (
    ExpressionFap,
    FapFrame,
    FapStream,
    VisemeFap,
    format_fap,
    parse_fap,
    read_fap,
    write_fap,
)

# Real files come from the ``shared_data`` fixture (tests/conftest.py): the folder
# Path(__file__).resolve().parents[2].parent / "shared" / "data"; if it is missing the tests FAIL.
FAP_FOLDERS = ("xface-mpeg4/Faps", "vreng-faps", "greta-faps")


def mask_line(*faps: int, width: int = 68) -> str:
    return " ".join("1" if n in faps else "0" for n in range(1, width + 1))


def span(a: int, b: int) -> set[int]:
    return set(range(a, b + 1))


XFACE = "C:\\Users\\balci\\Work\\FACE\\exml2fap\\files\\TempFile"
XFACE_BASE = span(3, 18) | span(23, 26) | span(39, 42) | span(48, 60) | {63}
VRENG_EMOTION = span(31, 38) | span(51, 60)

# Counted in the files with awk/sed, independently of the reader: relative path ->
# (version, header name, fps, frames, file's first frame number, FAPs masked in frame 0).
REAL_FILES = {
    "xface-mpeg4/Faps/anger.fap": ("2.1", XFACE, 25, 108, 0, XFACE_BASE | {19, 20} | span(31, 38)),
    "xface-mpeg4/Faps/beg.fap": ("2.1", XFACE, 25, 107, 0, XFACE_BASE | span(31, 38)),
    "xface-mpeg4/Faps/disgust.fap": ("2.1", XFACE, 25, 107, 0,
                                     XFACE_BASE | span(31, 38) | {61, 62}),
    "xface-mpeg4/Faps/fear.fap": ("2.1", XFACE, 25, 107, 0, XFACE_BASE | span(19, 22)
                                  | span(31, 38)),
    "xface-mpeg4/Faps/happy-for.fap": ("2.1", XFACE, 25, 107, 0, XFACE_BASE),
    "xface-mpeg4/Faps/hate.fap": ("2.1", XFACE, 25, 107, 0, XFACE_BASE | span(31, 38) | {61, 62}),
    "xface-mpeg4/Faps/joy.fap": ("2.1", XFACE, 25, 108, 0, XFACE_BASE | span(19, 22)),
    "xface-mpeg4/Faps/pride.fap": ("2.1", XFACE, 25, 107, 0, XFACE_BASE),
    "xface-mpeg4/Faps/test.fap": ("2.1", XFACE, 25, 43, 0, XFACE_BASE | {19, 20} | span(31, 38)),
    "vreng-faps/anger.fap": ("2.1", "anger.fap", 10, 23, 0, VRENG_EMOTION),
    "vreng-faps/eyes.fap": ("2.0", "eyes.fap", 2, 52, 1, span(19, 26)),
    "vreng-faps/fear.fap": ("2.1", "fear.fap", 10, 14, 0, VRENG_EMOTION),
    "vreng-faps/jag.fap": ("2.0", "jag", 5, 169, 0, span(3, 68)),
    "vreng-faps/joy.fap": ("2.1", "joy.fap", 10, 20, 0, VRENG_EMOTION),
    "vreng-faps/sad.fap": ("2.1", "sad.fap", 10, 14, 0, VRENG_EMOTION),
    "vreng-faps/surp.fap": ("2.1", "surprise.fap", 10, 15, 0, VRENG_EMOTION),
    **{f"greta-faps/AU_Interpolation_{n}.fap": ("2.1", f"AU Interpolation_{n}.fap", 25, 1, 0,
                                                span(19, 22)) for n in range(1130, 1136)},
}


# ------------------------------------------------------------------------ the real files

def test_every_fap_file_in_shared_data_is_listed(shared_data):
    found = {str(p.relative_to(shared_data)) for folder in FAP_FOLDERS
             for p in (shared_data / folder).glob("*.fap")}
    assert found == set(REAL_FILES)


@pytest.mark.parametrize("relative", sorted(REAL_FILES))
def test_real_file_reads(shared_data, relative):
    version, name, fps, n_frames, first, masked0 = REAL_FILES[relative]
    stream = read_fap(shared_data / relative)
    assert (stream.version, stream.name, stream.fps, stream.first_frame) == (version, name, fps,
                                                                             first)
    assert stream.n_frames == n_frames
    assert [f.index for f in stream.frames] == list(range(n_frames))  # 0-based, no gaps
    frame0 = stream.frames[0]
    assert set(frame0.values) == masked0
    assert frame0.viseme is None and frame0.expression is None  # no file masks FAP 1 or 2
    assert sum(frame0.mask) == len(masked0)
    matrix = stream.low_level_matrix()
    assert matrix.shape == (n_frames, 68)
    assert np.isnan(matrix[:, :2]).all()
    assert (~np.isnan(matrix[0])).sum() == len(masked0)


def test_joy_counts_and_values(shared_data):
    stream = read_fap(shared_data / "xface-mpeg4/Faps/joy.fap")
    assert stream.n_frames == 108 and len(stream.frames[0].values) == 42
    # line 5 of the file:
    # "1 0 8 10 1 1 8 8 10 10 3 3 0 0 0 0 0 3 3 1 1 0 0 -3 -3 0 0 2 2 0 0 -3 8 ..."
    frame1 = stream.frames[1].values
    assert (frame1[3], frame1[4], frame1[5], frame1[6], frame1[12]) == (0, 8, 10, 1, 3)
    assert (frame1[25], frame1[26], frame1[41], frame1[42]) == (-3, -3, 2, 2)
    assert (frame1[48], frame1[49], frame1[50], frame1[51], frame1[63]) == (0, 0, -3, 8, 0)
    assert all(isinstance(v, float) for v in frame1.values())
    # open_jaw (unidirectional) is negative in frames 78 and 79 only
    jaw = stream.low_level_matrix()[:, 2]
    assert list(np.flatnonzero(jaw < 0)) == [78, 79] and jaw[78] == -5 and jaw[79] == -6


def test_beg_blink_changes_the_mask(shared_data):
    stream = read_fap(shared_data / "xface-mpeg4/Faps/beg.fap")
    eyelid = [f.values.get(19) for f in stream.frames[28:36]]
    assert eyelid == [None, 0, 512, 1024, 1024, 512, 0, None]  # masked in for frames 29..34
    assert stream.masked_counts()[19] == 6 and stream.masked_counts()[3] == 107


def test_vreng_one_based_v20(shared_data):
    stream = read_fap(shared_data / "vreng-faps/eyes.fap")
    assert stream.version == "2.0" and stream.first_frame == 1
    last = stream.frames[-1]
    assert last.index == 51  # the file's frame 52
    assert [last.values[n] for n in range(19, 27)] == [-500, -500, 100, 100, 0, 0, -100, -100]
    # values are kept raw (VREng's /20 for 2.0 is not applied) ...
    assert stream.scaled(1 / 20).frames[-1].values[19] == -25
    # ... and time runs from 0 at the first frame
    assert stream.times()[0] == 0 and stream.times()[-1] == pytest.approx(51 / 2)


def test_vreng_crlf_tabs(shared_data):
    raw = (shared_data / "vreng-faps/jag.fap").read_bytes()
    assert b"\r\n" in raw and b"\t" in raw  # the variant this file stands for
    stream = read_fap(shared_data / "vreng-faps/jag.fap")
    first, last = stream.frames[0].values, stream.frames[-1].values
    assert (first[3], first[4], first[5], first[48], first[49], first[50]) == (
        57, 26, -114, -7716, 2665, -1389)
    assert (last[3], last[48]) == (271, -186)


def test_greta_69_entry_mask_and_name_with_space(shared_data):
    path = shared_data / "greta-faps/AU_Interpolation_1130.fap"
    assert len(path.read_text().splitlines()[1].split()) == 69
    stream = read_fap(path)
    assert stream.name == "AU Interpolation_1130.fap"
    assert stream.frames[0].values == {19: 313, 20: 313, 21: 66, 22: 66}


def test_real_file_round_trip(shared_data, tmp_path):
    stream = read_fap(shared_data / "vreng-faps/eyes.fap")
    out = tmp_path / "eyes.fap"
    write_fap(out, stream)
    back = read_fap(out)
    assert back.version == "2.1" and back.first_frame == 0 and back.name == "eyes.fap"
    assert back.frames == stream.frames
    greta = read_fap(shared_data / "greta-faps/AU_Interpolation_1131.fap")
    write_fap(out, greta)
    assert read_fap(out).name == "AU_Interpolation_1131.fap"  # no spaces in a written name


# ------------------------------------------------------------------------ format variants

def test_variants_comments_crlf_tabs_blank_lines():
    text = ("# made by hand\r\n2.2\tmy  face\t30 2\r\n\r\n# frame 0\r\n"
            f"{mask_line(3, 19)}\r\n0\t100\t-20\r\n{mask_line(3)}\r\n   # indented comment\r\n"
            "1 50\r\n")
    stream = parse_fap(text)
    assert (stream.version, stream.name, stream.fps) == ("2.2", "my  face", 30)
    assert stream.frames == (FapFrame(0, {3: 100, 19: -20}), FapFrame(1, {3: 50}))


def test_header_takes_fps_and_count_from_the_end():
    stream = parse_fap(f"2.1 a name 25 10 with 25 1\n{mask_line(3)}\n0 1\n")
    assert stream.name == "a name 25 10 with" and stream.fps == 25 and stream.n_frames == 1
    bare = parse_fap(f"2.0 12.5 1\n{mask_line(3)}\n0 1\n")  # no name at all
    assert bare.name == "" and bare.fps == 12.5


def test_one_based_frames_with_gaps():
    text = (f"2.1 gaps 25 5\n{mask_line(3)}\n1 10\n{mask_line(3)}\n2 20\n"
            f"{mask_line(4)}\n5 -7\n")
    stream = parse_fap(text)
    assert stream.first_frame == 1
    assert [f.index for f in stream.frames] == [0, 1, 4]
    assert stream.has_gaps and list(stream.indices()) == [0, 1, 4]
    # header count = number of frames present is accepted too
    assert parse_fap(text.replace("25 5", "25 3")).n_frames == 3
    filled = stream.filled()
    assert [f.index for f in filled.frames] == [0, 1, 2, 3, 4]
    assert filled.frames[2].values == {3: 20} and filled.frames[4].values == {4: -7}
    matrix = stream.low_level_matrix()
    assert matrix[0, 2] == 10 and np.isnan(matrix[2, 2]) and matrix[2, 3] == -7


def test_float_values_kept():
    stream = parse_fap(f"2.1 f 25 1\n{mask_line(3, 4, 5)}\n0 10.5 -3e2 .25\n")
    assert stream.frames[0].values == {3: 10.5, 4: -300.0, 5: 0.25}


def test_high_level_payloads():
    # the constructed frame of reference E2: viseme 1 blended 63 with 0, joy at 40, open_jaw 100
    text = f"2.1 example 25 1\n{mask_line(1, 2, 3)}\n0 1 0 63 0 1 40 0 0 0 0 100\n"
    frame = parse_fap(text).frames[0]
    assert frame.viseme == (1, 0, 63, 0) and frame.viseme.blend == 63
    assert frame.expression == ExpressionFap(1, 40, 0, 0, 0, 0)
    assert frame.expression.intensity1 == 40
    assert frame.values == {3: 100}
    assert frame.mask[:4] == (1, 1, 1, 0)
    assert parse_fap(text.replace(" 63 ", " 63.0 ")).frames[0].viseme.blend == 63  # atoi-like


def test_empty_stream():
    stream = parse_fap("2.1 nothing 25 0\n")
    assert stream.n_frames == 0 and stream.low_level_matrix().shape == (0, 68)
    assert parse_fap(format_fap(stream)) == FapStream("2.1", "nothing", 25, ())


# ------------------------------------------------------------------------ malformed files

GOOD_MASK = mask_line(3, 4)
MALFORMED = [
    ("header missing", f"{GOOD_MASK}\n0 1 2\n", 1, "header missing"),
    ("header short", "2.1 25\n", 1, "header missing or short"),
    ("empty", "# only a comment\n\n", 1, "empty"),
    ("bap version", f"3.1 body 25 1\n{GOOD_MASK}\n0 1 2\n", 1, "BAP"),
    ("bad version", f"1.0 x 25 1\n{GOOD_MASK}\n0 1 2\n", 1, "unsupported FAP file version"),
    ("bad fps", f"2.1 x fast 1\n{GOOD_MASK}\n0 1 2\n", 1, "fps"),
    ("zero fps", f"2.1 x 0 1\n{GOOD_MASK}\n0 1 2\n", 1, "fps"),
    ("bad count", f"2.1 x 25 one\n{GOOD_MASK}\n0 1 2\n", 1, "frame count"),
    ("short mask", f"2.1 x 25 1\n{' '.join(['0'] * 67)}\n0\n", 2, "67 entries, expected 68"),
    ("69th is 1", f"2.1 x 25 1\n{mask_line(3, 69, width=69)}\n0 1\n", 2, "69th is 1"),
    ("mask token", f"2.1 x 25 1\n{GOOD_MASK.replace('1', '2', 1)}\n0 1 2\n", 2, "not 0 or 1"),
    ("missing value", f"2.1 x 25 1\n{GOOD_MASK}\n0 1\n", 3, "missing values: 1 values"),
    ("extra value", f"2.1 x 25 1\n{GOOD_MASK}\n0 1 2 3\n", 3, "too many values"),
    ("non-numeric", f"2.1 x 25 1\n{GOOD_MASK}\n0 1 abc\n", 3,
     "token 3 'abc' is not a (finite) number"),
    ("nan", f"2.1 x 25 1\n{GOOD_MASK}\n0 1 nan\n", 3, "not a (finite) number"),
    ("overflow", f"2.1 x 25 1\n{GOOD_MASK}\n0 1 1e400\n", 3, "not a (finite) number"),
    ("bad frame no", f"2.1 x 25 1\n{GOOD_MASK}\n-1 1 2\n", 3, "frame number '-1'"),
    ("wrong count", f"# c\n2.1 x 25 3\n{GOOD_MASK}\n0 1 2\n{GOOD_MASK}\n1 1 2\n", 2,
     "header says 3 frames, the file holds 2, numbered 0..1"),
    ("truncated", f"2.1 x 25 2\n{GOOD_MASK}\n0 1 2\n{GOOD_MASK}\n", 4, "without a value line"),
    ("decreasing", f"2.1 x 25 2\n{GOOD_MASK}\n3 1 2\n{GOOD_MASK}\n2 1 2\n", 5,
     "frame number 2 after 3"),
    ("viseme range", f"2.1 x 25 1\n{mask_line(1)}\n0 1 0 64 0\n", 3, "viseme_blend must be"),
    ("expression float", f"2.1 x 25 1\n{mask_line(2)}\n0 1 40.5 0 0 0 0\n", 3,
     "expression_intensity1 must be an integer"),
    ("value line lost", f"2.1 x 25 2\n{GOOD_MASK}\n{GOOD_MASK}\n0 1 2\n", 3,
     "looks like a mask line"),
    ("greta-style fap1", f"2.1 x 25 1\n{mask_line(1, 3)}\n0 5 100\n", 3,
     "one token per FAP, as Greta and VREng write"),
]


@pytest.mark.parametrize("text, line, fragment", [c[1:] for c in MALFORMED],
                         ids=[c[0] for c in MALFORMED])
def test_malformed_names_file_and_line(tmp_path, text, line, fragment):
    path = tmp_path / "bad.fap"
    path.write_text(text)
    with pytest.raises(AssetError) as info:
        read_fap(path)
    message = str(info.value)
    assert message.startswith(f"{path}: line {line}: "), message
    assert fragment in message
    assert isinstance(info.value, FmcError) and info.value.file == str(path)


def test_missing_file_and_binary(tmp_path):
    with pytest.raises(AssetError, match="cannot read FAP file"):
        read_fap(tmp_path / "absent.fap")
    binary = tmp_path / "bin.fap"
    binary.write_bytes(b"2.1 x 25 1\n\0\0\0")
    with pytest.raises(AssetError, match=r"line 2: binary data"):
        read_fap(binary)


# ------------------------------------------------------------------------ data model

def test_frame_validation():
    with pytest.raises(AssetError, match="3..68"):
        FapFrame(0, {1: 5})
    with pytest.raises(AssetError, match="finite"):
        FapFrame(0, {3: math.inf})
    with pytest.raises(AssetError, match="viseme_select1"):
        FapFrame(0, viseme=(15, 0, 0, 0))
    with pytest.raises(AssetError, match="needs 6 fields"):
        FapFrame(0, expression=(1, 2, 3))
    with pytest.raises(AssetError, match="non-negative"):
        FapFrame(-1)
    frame = FapFrame(2, {5: 1, 3: 2}, viseme=(1, 2, 3, 0))
    assert list(frame.values) == [3, 5] and isinstance(frame.viseme, VisemeFap)
    with pytest.raises(AssetError, match="increase"):
        FapStream("2.1", "x", 25, (FapFrame(1), FapFrame(1)))
    with pytest.raises(AssetError, match="fps"):
        FapStream("2.1", "x", -1)


# ------------------------------------------------------------------------ writer

def test_writer_exact_text(tmp_path):
    stream = FapStream("2.0", "two words\tname", 25.0, (
        FapFrame(0, {3: 100.0, 4: -2.5}, viseme=(1, 0, 63, 0)),
        FapFrame(1, {68: 7.0}, expression=(1, 40, 0, 0, 0, 0)),
    ), first_frame=1)
    path = tmp_path / "out" / "s.fap"
    write_fap(path, stream)
    lines = path.read_text().split("\n")
    assert lines[0] == "2.1 two_words_name 25 2"
    assert lines[1] == mask_line(1, 3, 4) and len(lines[1].split()) == 68
    assert lines[2] == "0 1 0 63 0 100 -2.5"
    assert lines[3] == mask_line(2, 68)
    assert lines[4] == "1 1 40 0 0 0 0 7"
    assert lines[5] == "" and len(lines) == 6  # LF-terminated, nothing else
    assert b"\r" not in path.read_bytes()
    assert [p.name for p in path.parent.iterdir()] == ["s.fap"]  # no temp file left
    assert read_fap(path).frames == stream.frames
    assert format_fap(FapStream("2.1", "", 29.97, ())).startswith("2.1 unnamed 29.97 0")


def test_writer_refuses_gaps(tmp_path):
    stream = FapStream("2.1", "g", 25, (FapFrame(0, {3: 1}), FapFrame(2, {3: 2})))
    with pytest.raises(OutputError, match="skips frame 1.*filled"):
        write_fap(tmp_path / "g.fap", stream)
    assert not (tmp_path / "g.fap").exists()
    write_fap(tmp_path / "g.fap", stream.filled())
    assert read_fap(tmp_path / "g.fap").n_frames == 3


def test_writer_unwritable(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match="cannot write FAP file"):
        write_fap(blocker / "s.fap", FapStream("2.1", "x", 25))


values = st.one_of(st.integers(-100_000, 100_000).map(float),
                   st.floats(allow_nan=False, allow_infinity=False, width=64))
frame_bodies = st.tuples(
    st.dictionaries(st.integers(3, 68), values, max_size=12),
    st.none() | st.tuples(st.integers(0, 14), st.integers(0, 14), st.integers(0, 63),
                          st.integers(0, 1)),
    st.none() | st.tuples(st.integers(0, 6), st.integers(0, 63), st.integers(0, 6),
                          st.integers(0, 63), st.integers(0, 1), st.integers(0, 1)),
)
names = st.text(st.characters(blacklist_categories=("Z", "C")), min_size=1, max_size=20)
fps_values = st.one_of(st.integers(1, 120).map(float),
                       st.floats(0.01, 1000, allow_nan=False, allow_infinity=False))


@st.composite
def streams(draw):
    bodies = draw(st.lists(frame_bodies, max_size=8))
    frames = tuple(FapFrame(k, v, vis, exp) for k, (v, vis, exp) in enumerate(bodies))
    return FapStream("2.1", draw(names), draw(fps_values), frames, 0)


@settings(max_examples=150, deadline=None)
@given(streams())
def test_write_read_is_lossless(tmp_path_factory, stream):
    path = tmp_path_factory.mktemp("rt") / "s.fap"
    write_fap(path, stream)
    back = read_fap(path)
    assert back == stream
    assert all(type(v) is float for f in back.frames for v in f.values.values())
    matrix, expected = back.low_level_matrix(), stream.low_level_matrix()
    assert np.array_equal(matrix, expected, equal_nan=True)
