"""Landmark detection measured: ``python -m benchmarks.landmarks [--quick]``.

1. Accuracy: per FDP, the distance from the detected vertex to the known one in units of the
   eye-corner distance |3.7 - 3.12| (median and worst over the required FDPs, median over all),
   on the ICT sample face, the full ICT head (../shared/data/ict-facekit) and the MediaPipe
   canonical face, upright (512 px views, the default, and 256 px), in metres instead of
   centimetres, turned 90 degrees and lying on its back; and upright on the six ICT FaceKit
   identities (other people in ICT's topology, so the sample's points are their known points),
   cut to the sample's face region and eyes and as whole heads (``full_head_*``: every part, with
   the full head's known points).
   The brow offsets (detect.BIAS) were chosen on the ICT sample face and identities 1001-1003:
   the rows say so; identities 1004-1006, the full head and the MediaPipe face are held out.
2. What it costs the clone: benchmark cases (benchmarks/cases.py) cloned with the known
   feature points, with points detected on both faces, and with the source's known points and
   the target's detected ones (a rigged source, a new target); motion error side by side, and
   how differently the two detections miss (the median "disagreement" of the two faces' offsets
   from their known points, in each face's frame: what the clone's error follows). Then the
   same detections repeated with both faces turned by a small random rotation (``--turns``,
   within TURN_DEGREES about each axis; the points found are vertex indices, so the clone runs
   on the faces as they are): a face exported a degree off is the same face, yet MediaPipe
   reads a slightly different image, and a clone's error moves with it. The median and range
   of the ratio over the turns say what a ratio at one pose is worth (decision 017, ninth
   round).
3. Time: ``import mediapipe`` on its own, then detection of a ~10k-vertex head (ICT remeshed
   to 10,000 skin vertices plus its eyes), median of 3 runs after a first one that builds the
   model; wall clock and CPU time.

Prints tables and writes benchmarks/results/landmarks-latest.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # python benchmarks/landmarks.py
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    __package__ = "benchmarks"

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from fmc_pipeline.cloning.clone import CloneSettings, Face, clone  # noqa: E402
from fmc_pipeline.config import CloningOptions  # noqa: E402
from fmc_pipeline.evaluate import evaluate  # noqa: E402
from fmc_pipeline.io import read_face  # noqa: E402
from fmc_pipeline.landmarks import REQUIRED_FDPS, load_landmarks  # noqa: E402
from fmc_pipeline.landmarks.detect import BIAS, BROW_OUTWARD, detect_landmarks  # noqa: E402

from .cases import CASES, ROOT, SAMPLE, _with_eyes, remeshed_ict  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
DEFAULTS = CloneSettings()  # the tool's clone settings (--smoothing changes one)
# as a run fits detected points (cloning.detected_smoothing and detected_mouth_corners,
# pipeline.settings_from)
DETECTED = dataclasses.replace(DEFAULTS, **CloningOptions().detected_settings(True))
SHARED = ROOT.parent / "shared" / "data"
FACES = {
    "ict_face": (SAMPLE / "ict_face.glb", SAMPLE / "ict_face.landmarks.json"),
    "ict_full_head": (SHARED / "ict-facekit" / "generic_neutral_mesh.obj",
                      ROOT / "tests" / "data" / "ict_full.landmarks.json"),
    "mediapipe_face": (SAMPLE / "mediapipe_face.obj", SAMPLE / "mediapipe_face.landmarks.json"),
}
POSES = {  # name: (rotation, scale, render size)
    "upright": (None, 1.0, 512),
    "upright, 256 px views": (None, 1.0, 256),
    "in metres": (None, 0.01, 512),
    "turned 90 deg": (Rotation.from_euler("y", 90, degrees=True), 1.0, 512),
    "lying on its back": (Rotation.from_euler("x", -90, degrees=True), 1.0, 512),
}
PEOPLE = tuple(range(1001, 1007))
CHOSEN_ON = ("ict_face", "person_1001", "person_1002", "person_1003")  # detect.BIAS
MOTION_CASES = ("self_mediapipe", "warp", "remesh_50", "remesh_200", "paper_size",
                *(f"people_{k}" for k in range(1001, 1007)), "head_60_warp1", "head_40_warp2")
QUICK_POSES = ("upright", "lying on its back")
QUICK_PEOPLE = (1004,)
QUICK_CASES = ("self_mediapipe", "warp")
TURNS = 5           # detections per case in the turned repeats: upright and 4 turned (--turns)
TURN_DEGREES = 1.0  # each turn: uniform in +-1 degree about x, y and z (seeded)
TURN_SEED = 7


def errors(vertices: np.ndarray, known: dict[str, int], found: dict[str, int]) -> dict:
    scale = float(np.linalg.norm(vertices[known["3.7"]] - vertices[known["3.12"]]))
    return {f: float(np.linalg.norm(vertices[found[f]] - vertices[known[f]])) / scale
            for f in known if f in found}


def summary(error: dict) -> dict:
    required = [error[f] for f in REQUIRED_FDPS if f in error]
    worst = max(REQUIRED_FDPS, key=lambda f: error.get(f, -1.0))
    return {"required_median": statistics.median(required), "required_worst": max(required),
            "required_worst_fdp": worst, "all_median": statistics.median(error.values()),
            "missing": [f for f in REQUIRED_FDPS if f not in error]}


def accuracy(poses: list[str], people: tuple[int, ...] = PEOPLE) -> list[dict]:
    rows = []
    for name, (mesh_path, points_path) in FACES.items():
        asset = read_face(mesh_path)
        known = dict(load_landmarks(points_path).points)
        vertices, triangles = asset.mesh.points, asset.mesh.triangles()
        for pose in poses:
            rotation, scale, size = POSES[pose]
            posed = vertices if rotation is None else vertices @ rotation.as_matrix().T
            started = time.perf_counter()
            found = detect_landmarks(posed * scale, triangles, size=size)
            seconds = time.perf_counter() - started
            # the posed vertices: the offsets are in the frame the detection found on them
            rows.append(_accuracy_row(name, posed * scale, pose, seconds, found, known))
    if "upright" in poses:
        from .cases import ict, identity_points

        data = ict()
        for person in people:
            vertices = identity_points(person)
            started = time.perf_counter()
            found = detect_landmarks(vertices, data.triangles)
            rows.append(_accuracy_row(f"person_{person}", vertices, "upright",
                                      time.perf_counter() - started, found,
                                      dict(data.landmarks)))
        # the same people's whole heads, every part as ICT's full head has them (lashes,
        # occlusion shells, mouth socket, teeth): a production head nobody here cut
        from .cases import identity_head

        head_path, head_points = FACES["ict_full_head"]
        head_mesh, head_known = read_face(head_path).mesh, dict(load_landmarks(head_points).points)
        for person in people:
            vertices = identity_head(person)
            started = time.perf_counter()
            found = detect_landmarks(vertices, head_mesh.triangles())
            rows.append(_accuracy_row(f"full_head_{person}", vertices, "upright",
                                      time.perf_counter() - started, found, head_known))
    return rows


def _accuracy_row(name, vertices, pose, seconds, found, known) -> dict:
    error = errors(vertices, known, found.points)
    row = {"face": name, "vertices": len(vertices), "pose": pose, "seconds": seconds,
           "views_searched": found.views_searched, "chosen_on": name in CHOSEN_ON,
           **summary(error), "per_fdp": error,
           "offsets": {f: o.tolist() for f, o in
                       offsets(vertices, known, found, tuple(error)).items()}}
    print(f"  {name} / {pose}: {100 * row['required_median']:.2f} % median, "
          f"{100 * row['required_worst']:.2f} % worst ({row['required_worst_fdp']}), "
          f"{seconds:.1f} s", flush=True)
    return row


def _case(name: str):
    """A benchmark case by name: benchmarks/cases.py's, or a production head
    (benchmarks/head.py; ``head_*``: the avatars benchmark's two, every part of ICT's full head
    remeshed, the whole warped, a hat; its points detected on the whole multi-part mesh)."""
    if name in CASES:
        return CASES[name]()
    from . import avatars, cases, head

    spec = {s["name"]: s for s in (avatars.TUNING, avatars.HELD_OUT)}[name]
    return head.build(head.remesh_parts(spec["share"], spec["seed"]), head.SHAPES,
                      getattr(cases, spec["warp"]))


def clone_scores(case, source_points: dict, target_points: dict,
                 settings: CloneSettings = DEFAULTS) -> dict[str, float]:
    """Motion error of the clone on the case's skin, and on its mouth's inside where it has
    one (a production head's ``interior``)."""
    fdps = tuple(f for f in case.fit_fdps if f in source_points and f in target_points)
    source = Face(case.source.points, case.source.triangles, source_points, case.source.parts,
                  case.source.label)
    target = Face(case.target.points, case.target.triangles, target_points, case.target.parts,
                  case.target.label)
    result = clone(source, target, case.shapes, fdps, settings, parts=case.parts)
    scored = {"skin": case.skin}
    if hasattr(case, "interior"):
        scored["interior"] = case.interior
    return {where: float(evaluate(case.target.points, case.reference, result.deltas,
                                  vertices=vertices)["overall"]["motion"])
            for where, vertices in scored.items()}


def _motion(case, source_points: dict, target_points: dict,
            settings: CloneSettings = DEFAULTS) -> float:
    return clone_scores(case, source_points, target_points, settings)["skin"]


def offsets(vertices: np.ndarray, known: dict[str, int], found, fdps) -> dict:
    """FDP -> (3,) the detected point minus the known one in the face's own frame (left, up,
    gaze), in eye-corner distances."""
    scale = float(np.linalg.norm(vertices[known["3.7"]] - vertices[known["3.12"]]))
    frame = np.stack([np.cross(found.up, found.gaze), found.up, found.gaze])
    return {f: frame @ (vertices[found.points[f]] - vertices[known[f]]) / scale
            for f in fdps if f in known and f in found.points}


def disagreement(case, source, target) -> float:
    """Median over the fitted FDPs of how differently the two detections miss: |offset on the
    source - offset on the target|, each in its face's frame and eye-corner distance. A clone
    follows this, not the accuracy: points detected on the source and copied by index onto the
    warp case's target (same mesh) cost 1.27 % motion error against 1.20 % with the known ones,
    while detected on each face they cost 3.18 % (decision 017)."""
    a = offsets(case.source.points, dict(case.source.landmarks), source, case.fit_fdps)
    b = offsets(case.target.points, dict(case.target.landmarks), target, case.fit_fdps)
    return float(np.median([np.linalg.norm(a[f] - b[f]) for f in a if f in b]))


def motion(names: list[str], settings: CloneSettings = DEFAULTS,
           detected_settings: CloneSettings = DETECTED, turns: int = 1) -> list[dict]:
    """Per case: motion error with the known points (``settings``) and with detected ones
    (``detected_settings``: a run fits detected points with cloning.detected_smoothing): on
    both faces (what a run with a typed source and a detected target does too, detect_both), on
    the target only (that run with detect_both: false) and on the source only (a typed target
    keeps its own points and its lip corners)."""
    rows = []
    for name in names:
        case = _case(name)
        source_found = detect_landmarks(case.source.points, case.source.triangles)
        target_found = detect_landmarks(case.target.points, case.target.triangles)
        detected_source, detected_target = source_found.points, target_found.points
        known_scores = clone_scores(case, dict(case.source.landmarks),
                                    dict(case.target.landmarks), settings)
        known = known_scores["skin"]
        missing = sorted(set(REQUIRED_FDPS) - (set(detected_source) & set(detected_target)))
        detected_scores = (None if missing else
                           clone_scores(case, detected_source, detected_target,
                                        detected_settings))
        detected = None if detected_scores is None else detected_scores["skin"]
        target_missing = sorted(set(REQUIRED_FDPS) - set(detected_target))
        target_only = (None if target_missing
                       else _motion(case, dict(case.source.landmarks), detected_target,
                                    detected_settings))
        source_missing = sorted(set(REQUIRED_FDPS) - set(detected_source))
        source_only = (None if source_missing
                       else _motion(case, detected_source, dict(case.target.landmarks),
                                    dataclasses.replace(detected_settings,
                                                        mouth_corners="points")))
        error = errors(case.target.points, dict(case.target.landmarks), detected_target)
        rows.append({"case": name, "known_motion": known, "detected_motion": detected,
                     "ratio": detected / known if detected is not None and known > 1e-9
                     else None, "missing": missing,
                     "target_detected_motion": target_only,
                     "target_ratio": target_only / known
                     if target_only is not None and known > 1e-9 else None,
                     "source_detected_motion": source_only,
                     "target_required_median": summary(error)["required_median"],
                     "disagreement": disagreement(case, source_found, target_found)})
        if "interior" in known_scores:  # upright only
            rows[-1]["interior_known_motion"] = known_scores["interior"]
            rows[-1]["interior_detected_motion"] = (None if detected_scores is None
                                                    else detected_scores["interior"])
        if turns > 1 and detected is not None and target_only is not None and known > 1e-9:
            rows[-1]["turned"] = _turned(case, known, (detected / known, target_only / known),
                                         turns_of(turns), detected_settings)
        shown = f"{detected:.2f} %" if detected is not None else f"not placed: {missing}"
        turned = rows[-1].get("turned")
        over = ("" if turned is None else
                f"; over {turns} turns {_band(turned['median'], turned['range'])} on both, "
                f"{_band(turned['target_median'], turned['target_range'])} on the target")
        print(f"  {name}: motion {known:.2f} % known, {shown} detected on both, "
              f"{target_only if target_only is None else round(target_only, 2)} % detected "
              f"on the target{over}", flush=True)
    return rows


def _turned(case, known: float, upright: tuple, rotations: list[np.ndarray],
            detected_settings: CloneSettings) -> dict:
    """The upright ratios (detected on both faces, on the target only) and those with both faces
    detected turned by each further rotation (module docstring, 2); median and range of each."""
    both, target_only = [upright[0]], [upright[1]]
    for rotation in rotations[1:]:
        source = detect_landmarks(case.source.points @ rotation.T, case.source.triangles).points
        target = detect_landmarks(case.target.points @ rotation.T, case.target.triangles).points
        if set(REQUIRED_FDPS) - set(source) or set(REQUIRED_FDPS) - set(target):
            both.append(None)
            target_only.append(None)
            continue
        both.append(_motion(case, source, target, detected_settings) / known)
        target_only.append(_motion(case, dict(case.source.landmarks), target,
                                   detected_settings) / known)
    row = {"turns": len(rotations), "degrees": TURN_DEGREES, "ratios": both,
           "target_ratios": target_only}
    for key in ("ratios", "target_ratios"):
        found = [r for r in row[key] if r is not None]
        row[key.replace("ratios", "median")] = statistics.median(found) if found else None
        row[key.replace("ratios", "range")] = [min(found), max(found)] if found else None
    return row


def turns_of(turns: int) -> list[np.ndarray]:
    """(3, 3) rotations: the identity (upright, as the motion part detects), then ``turns - 1``
    seeded turns, each uniform within TURN_DEGREES about x, y and z (the same every run)."""
    rng = np.random.default_rng(TURN_SEED)
    return [np.eye(3)] + [
        Rotation.from_euler("xyz", rng.uniform(-TURN_DEGREES, TURN_DEGREES, 3),
                            degrees=True).as_matrix() for _ in range(turns - 1)]


def _band(median, extent) -> str:
    return "-" if median is None else f"{median:.2f}x ({extent[0]:.2f}-{extent[1]:.2f})"


def timing(runs: int = 3) -> dict:
    remeshed = remeshed_ict(10000, 3)
    points, triangles, _ = _with_eyes(remeshed)
    # MediaPipe's import on its own (loads TensorFlow Lite, protobuf, OpenCV): fresh only when
    # no earlier part of this run imported it; -1 if one did
    fresh = "mediapipe" not in sys.modules
    started, started_cpu = time.perf_counter(), time.process_time()
    import mediapipe  # noqa: F401

    import_s = time.perf_counter() - started if fresh else -1.0
    import_cpu = time.process_time() - started_cpu if fresh else -1.0
    started = time.perf_counter()
    detect_landmarks(points, triangles)
    first = time.perf_counter() - started
    times, cpu, finding = [], [], []
    for _ in range(runs):
        placing: list[float] = []  # CPU clock when the placement views start

        def stage(name, done, total, placing=placing):
            if name == "detect" and not placing:
                placing.append(time.process_time())

        started, started_cpu = time.perf_counter(), time.process_time()
        detect_landmarks(points, triangles, progress=stage)
        times.append(time.perf_counter() - started)
        cpu.append(time.process_time() - started_cpu)
        finding.append(placing[0] - started_cpu)
    # CPU time beside the wall clock: on a shared machine the wall clock counts other jobs too
    return {"vertices": len(points), "skin_vertices": len(remeshed.remeshed.points),
            "import_s": import_s, "import_cpu_s": import_cpu, "first_s": first,
            "median_s": statistics.median(times), "runs_s": times,
            "cpu_s": statistics.median(cpu), "find_face_cpu_s": statistics.median(finding)}


def constant_shift_floor(rows: list[dict], whole_heads: bool = False) -> dict[str, dict]:
    """Per required FDP, how near its known points the best *constant 3-D shift* of the found
    points could bring it on the faces in ICT's topology (the ICT face, the full head and the
    six identities, upright): the radius of the smallest ball holding the detected-minus-known
    offsets (each in its face's frame, x the eye-corner distance), its centre being that shift.
    It is chosen knowing the answers on every face. A fixed correction of the detector (such as
    detect.BIAS, which moves rays in the image before they hit and snap) is not exactly such a
    shift, so this is a near bound, not a proof: a radius over 6 % says that the worst-point
    target needs a per-face signal (decision 017, seventh round). ``whole_heads``: over the
    whole heads instead (the full head and the people's, ``full_head_*``), where the brows miss
    alike (decision 017, eleventh round)."""
    from scipy.optimize import minimize

    def counted(face: str) -> bool:
        if whole_heads:
            return face == "ict_full_head" or face.startswith("full_head_")
        return face.startswith("ict_") or face.startswith("person_")

    faces = [r for r in rows if r["pose"] == "upright" and r.get("offsets") and counted(r["face"])]
    floor = {}
    for fdp in sorted(REQUIRED_FDPS):
        points = np.array([r["offsets"][fdp] for r in faces if fdp in r["offsets"]])
        if len(points) < 2:
            continue
        # The smallest enclosing ball as a smooth convex programme (no library has it):
        # minimise s = r^2 over (centre, s) with s >= |p - centre|^2 for every offset p.
        start = points.mean(axis=0)
        x0 = np.append(start, float((np.linalg.norm(points - start, axis=1) ** 2).max()))
        best = minimize(lambda x: x[3], x0, method="SLSQP",
                        constraints={"type": "ineq", "fun": lambda x, points=points:
                                     x[3] - ((points - x[:3]) ** 2).sum(axis=1)},
                        options={"ftol": 1e-14, "maxiter": 500})
        shift = best.x[:3]
        floor[fdp] = {"faces": len(points),
                      "worst_now": float(np.linalg.norm(points, axis=1).max()),
                      "best_constant_shift_worst": float(np.linalg.norm(points - shift,
                                                                        axis=1).max()),
                      "shift": shift.tolist()}
    return floor


def print_tables(record: dict) -> None:
    print("\n| face | vertices | pose | required median | required worst | all median | s |")
    print("|---|---|---|---|---|---|---|")
    for r in record["accuracy"]:
        chosen = " (offsets chosen on it)" if r.get("chosen_on") else ""
        print(f"| {r['face']}{chosen} | {r['vertices']:,} | {r['pose']} | "
              f"{100 * r['required_median']:.2f} % | {100 * r['required_worst']:.2f} % "
              f"({r['required_worst_fdp']}) | {100 * r['all_median']:.2f} % | "
              f"{r['seconds']:.1f} |")
    for key, which in (("constant_shift_floor", "faces in ICT's topology"),
                       ("constant_shift_floor_whole_heads", "whole heads")):
        floor = record.get(key) or {}
        if not floor:
            continue
        print("\nthe best constant correction per required FDP, chosen knowing the answers on "
              f"the {max(f['faces'] for f in floor.values())} {which} (worst offset left, x "
              "eye-corner distance; the five largest):")
        print("| FDP | worst now | worst after the best constant shift |")
        print("|---|---|---|")
        for fdp, f in sorted(floor.items(), key=lambda kv: -kv[1]["best_constant_shift_worst"]
                             )[:5]:
            print(f"| {fdp} | {100 * f['worst_now']:.2f} % | "
                  f"{100 * f['best_constant_shift_worst']:.2f} % |")
    if record["motion"]:
        print("\n| case | motion error, known points | detected on both faces | ratio | "
              "known on the source, detected on the target | ratio | detected on the source, "
              "known on the target | disagreement |")
        print("|---|---|---|---|---|---|---|---|")
        for r in record["motion"]:
            ratio = "-" if r["ratio"] is None else f"{r['ratio']:.2f}x"
            shown = (f"{r['detected_motion']:.2f} %" if r["detected_motion"] is not None
                     else f"{', '.join(r['missing'])} not placed")
            target = r.get("target_detected_motion")
            target_shown = "-" if target is None else f"{target:.2f} %"
            target_ratio = ("-" if r.get("target_ratio") is None
                            else f"{r['target_ratio']:.2f}x")
            apart = ("-" if r.get("disagreement") is None
                     else f"{100 * r['disagreement']:.2f} %")
            source = r.get("source_detected_motion")
            source_shown = "-" if source is None else f"{source:.2f} %"
            print(f"| {r['case']} | {r['known_motion']:.2f} % | {shown} | {ratio} | "
                  f"{target_shown} | {target_ratio} | {source_shown} | {apart} |")
    inside = [r for r in record["motion"] if r.get("interior_detected_motion") is not None]
    if inside:
        print("\nthe production heads' mouth inside (socket, gums and tongue, teeth), upright:")
        print("| case | motion error, known points | detected on both faces | ratio |")
        print("|---|---|---|---|")
        for r in inside:
            known, found = r["interior_known_motion"], r["interior_detected_motion"]
            print(f"| {r['case']} | {known:.2f} % | {found:.2f} % | {found / known:.2f}x |")
    turned = [(r["case"], r["turned"]) for r in record["motion"] if r.get("turned")]
    if turned:
        print(f"\nthe same, each face also detected turned by up to {turned[0][1]['degrees']:g} "
              f"degree about each axis (median and range over {turned[0][1]['turns']} "
              "detections, ratio to the known points):")
        print("| case | detected on both faces | known on the source, detected on the target |")
        print("|---|---|---|")
        for case, r in turned:
            print(f"| {case} | {_band(r['median'], r['range'])} | "
                  f"{_band(r['target_median'], r['target_range'])} |")
    t = record["timing"]
    if t:
        cpu = f", {t['cpu_s']:.2f} s of CPU" if "cpu_s" in t else ""
        if "find_face_cpu_s" in t:
            cpu += f" ({t['find_face_cpu_s']:.2f} s finding the face, the rest placing)"
        imported = ("" if t.get("import_s", -1) < 0 else
                    f"; import mediapipe {t['import_s']:.2f} s ({t['import_cpu_s']:.2f} s CPU)")
        print(f"\ndetection of a {t['vertices']:,}-vertex head ({t['skin_vertices']:,} skin + "
              f"eyes): {t['median_s']:.2f} s median of {len(t['runs_s'])}{cpu} "
              f"(first call, building the model: {t['first_s']:.2f} s{imported})")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.landmarks",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help=f"poses {', '.join(QUICK_POSES)}; identity "
                             f"{', '.join(map(str, QUICK_PEOPLE))}; cases {', '.join(QUICK_CASES)}")
    parser.add_argument("--parts", default="accuracy,motion,timing",
                        help="which of accuracy, motion, timing to run (comma-separated); the "
                             "others are kept from the last record")
    parser.add_argument("--cases", help="motion: these benchmark cases (comma-separated) "
                                         f"instead of {', '.join(MOTION_CASES)}")
    parser.add_argument("--smoothing", type=float,
                        help="motion: this smoothing (x ENS0) for every clone, known or "
                             "detected points, in a record of its own (default: as a run, "
                             f"{DEFAULTS.smoothing:g} for known points, "
                             f"{DETECTED.smoothing:g} for detected ones)")
    parser.add_argument("--brow-outward", type=float,
                        help="detection: the outer brow corners' rays start this far out (x the "
                             "eye-corner distance) instead of detect.BROW_OUTWARD "
                             f"({BROW_OUTWARD:g}), in a record of its own (how it was chosen: "
                             "decision 017, sixth round)")
    parser.add_argument("--mouth-corners", choices=("fit", "points"),
                        help="motion: where detected clones start the target's lip contours "
                             f"(default: as a run, {DETECTED.mouth_corners}), in a record of "
                             "its own")
    parser.add_argument("--outlier-scale", type=float,
                        help="motion: detected clones weigh outlying points from this x the "
                             f"median miss (default: as a run, {DETECTED.outlier_scale:g}; 0: "
                             "all alike), in a record of its own")
    parser.add_argument("--turns", type=int, default=TURNS,
                        help="motion: detections per case in the turned repeats (upright and "
                             f"turns - 1 turned within {TURN_DEGREES:g} degree; default "
                             f"{TURNS}, 1: none)")
    args = parser.parse_args(argv)
    parts = set(args.parts.split(","))
    path = RESULTS / ("landmarks-quick.json" if args.quick else "landmarks-latest.json")
    settings, detected_settings = DEFAULTS, DETECTED
    if args.smoothing is not None:
        settings = dataclasses.replace(DEFAULTS, smoothing=args.smoothing)
        detected_settings = dataclasses.replace(DETECTED, smoothing=args.smoothing)
        path = path.with_name(f"{path.stem}-smoothing-{args.smoothing:g}.json")
    if args.brow_outward is not None:
        for fdp, side in (("4.5", 1.0), ("4.6", -1.0)):
            BIAS[fdp] = (side * args.brow_outward, BIAS[fdp][1])
        path = path.with_name(f"{path.stem}-brow-outward-{args.brow_outward:g}.json")
    if args.mouth_corners is not None:
        detected_settings = dataclasses.replace(detected_settings,
                                                mouth_corners=args.mouth_corners)
        path = path.with_name(f"{path.stem}-mouth-corners-{args.mouth_corners}.json")
    if args.outlier_scale is not None:
        detected_settings = dataclasses.replace(detected_settings,
                                                outlier_scale=args.outlier_scale)
        path = path.with_name(f"{path.stem}-outlier-scale-{args.outlier_scale:g}.json")
    record = json.loads(path.read_text()) if path.exists() else {}
    record.setdefault("accuracy", [])
    record.setdefault("motion", [])
    record.setdefault("timing", {})
    if "timing" in parts:  # first, while MediaPipe is not imported yet
        print("timing:", flush=True)
        record["timing"] = timing()
    if "accuracy" in parts:
        print("accuracy (x eye-corner distance):", flush=True)
        record["accuracy"] = (accuracy(list(QUICK_POSES), QUICK_PEOPLE) if args.quick
                              else accuracy(list(POSES)))
        record["constant_shift_floor"] = constant_shift_floor(record["accuracy"])
        record["constant_shift_floor_whole_heads"] = constant_shift_floor(record["accuracy"],
                                                                          whole_heads=True)
    if "motion" in parts:
        print("motion error:", flush=True)
        cases = (args.cases.split(",") if args.cases
                 else list(QUICK_CASES if args.quick else MOTION_CASES))
        record["motion"] = motion(cases, settings, detected_settings, args.turns)
        record["motion_smoothing"] = {"known": settings.smoothing,
                                      "detected": detected_settings.smoothing}
        record["motion_mouth_corners"] = {"known": settings.mouth_corners,
                                          "detected": detected_settings.mouth_corners}
        record["motion_outlier_scale"] = {"known": settings.outlier_scale,
                                          "detected": detected_settings.outlier_scale}
    print_tables(record)
    RESULTS.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2) + "\n")
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
