"""Whole avatars: ICT's face (the shipped sample: face region + eyeballs, 53 shapes) cloned onto
ICT's full head (26,719 vertices, 17 parts; ../shared/data/ict-facekit), whose own ten shape OBJs
are the known answers, including the mouth socket, teeth and tongue that jawOpen moves.

For each shape: motion error per part (sum |d_ref - d| / sum |d_ref| over the part's moving
vertices), the worst edge stretch per part beside the reference's own, and the closure of the
eyes and the mouth (gap at the contour mid-points as a fraction of the neutral gap) beside the
reference's; as the paper would (every vertex bound) and with the avatar defaults (interior
extension, contact, teeth rigid tooth by tooth).

Then the production case with known answers (benchmarks/head.py: every part of the head
remeshed, the whole warped, a static hat), on the case the knobs were chosen on (TUNING) and on
a held-out one (HELD_OUT), as the paper would and with the defaults: the issue's targets, motion
error per shape and part, stretch beside the answer's and ICT's own, closure beside the source's.

    python -m benchmarks.avatars [--json benchmarks/results/avatars.json] [--production-only]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from fmc_pipeline.cloning.clone import CloneSettings, Face, PartPair, clone
from fmc_pipeline.evaluate import closure, edges_of, largest_openings, stretch
from fmc_pipeline.io import ReadOptions, read_face
from fmc_pipeline.landmarks import fitting_fdps, load_landmarks

REPO = Path(__file__).resolve().parents[1]
ICT = REPO.parent / "shared" / "data" / "ict-facekit"
SAMPLE = REPO / "configs" / "sample"
SHAPES = ["browInnerUp_L", "browInnerUp_R", "eyeBlink_L", "eyeBlink_R", "jawLeft", "jawOpen",
          "mouthFunnel", "mouthPucker", "mouthSmile_L", "mouthSmile_R"]
EYES = {"eye_left": ["M_ScleraLeft", "M_IrisLeft"], "eye_right": ["M_ScleraRight", "M_IrisRight"]}
MOVING = 1e-4  # cm: what counts as a moving vertex of the reference, per part


def _groups(mesh, names):
    return np.unique(np.concatenate([mesh.groups[n] for n in names]))


def run(interior: bool) -> dict:
    """interior False: the paper (every skin vertex bound, no contact, teeth bound as skin);
    True: the avatar defaults (interior extension, contact, teeth as a rigid part with no
    source part: tooth by tooth)."""
    source = read_face(SAMPLE / "ict_face.glb")
    source_marks = load_landmarks(SAMPLE / "ict_face.landmarks.json").points
    target = read_face(ICT / "generic_neutral_mesh.obj", ReadOptions(
        blendshapes={n: ICT / f"{n}.obj" for n in SHAPES}))
    target_marks = load_landmarks(REPO / "tests" / "data" / "ict_full.landmarks.json").points
    mesh = target.mesh
    # the sample's eyeballs are vertices 9409.. (1570 each); matched to the head's by side
    target_parts = {name: _groups(mesh, groups) for name, groups in EYES.items()}
    if interior:
        target_parts["teeth"] = mesh.groups["M_Teeth"]
    halves = [np.arange(9409, 10979), np.arange(10979, 12549)]
    left_x = mesh.points[target_parts["eye_left"], 0].mean()
    first_left = (source.mesh.points[halves[0], 0].mean() > 0) == (left_x > 0)
    source_parts = {"eye_left": halves[0 if first_left else 1],
                    "eye_right": halves[1 if first_left else 0]}
    shapes = {s.name: s.deltas for s in source.blendshapes}
    started = time.perf_counter()
    result = clone(Face(source.mesh.points, source.mesh.triangles(), source_marks, source_parts,
                        "source"),
                   Face(mesh.points, mesh.triangles(), target_marks, target_parts, "target"),
                   [(n, shapes[n]) for n in SHAPES],
                   fitting_fdps(load_landmarks(SAMPLE / "ict_face.landmarks.json")),
                   CloneSettings(interior=interior, contact=interior),
                   [PartPair(name) for name in target_parts])
    seconds = time.perf_counter() - started
    edges = edges_of(mesh.triangles())
    parts = {name.removeprefix("M_"): indices for name, indices in mesh.groups.items()}
    # lips shut at rest: closures as fractions of the widest opening (evaluate.closure)
    opened = {"clone": largest_openings(mesh.points, result.deltas, target_marks),
              "reference": largest_openings(mesh.points, {s.name: s.deltas
                                                          for s in target.blendshapes},
                                            target_marks)}
    rows = {}
    for shape in target.blendshapes:
        reference, cloned = shape.deltas, result.deltas[shape.name]
        errors = {}
        largest = np.linalg.norm(reference, axis=1).max()
        for name, indices in parts.items():
            moving = indices[np.linalg.norm(reference[indices], axis=1) > MOVING]
            total = np.linalg.norm(reference[moving], axis=1).sum()
            # a part the reference barely moves (< 5 % of the shape's largest motion) has no
            # meaningful relative error; its stretch still shows what the clone did there
            if len(moving) and np.linalg.norm(reference[indices], axis=1).max() >= 0.05 * largest:
                errors[name] = float(np.linalg.norm(reference[moving] - cloned[moving],
                                                    axis=1).sum() / total)
        rows[shape.name] = {
            "motion_error": errors,
            "stretch": stretch(mesh.points, edges, cloned, parts),
            "stretch_reference": stretch(mesh.points, edges, reference, parts),
            "closure": closure(mesh.points, cloned, target_marks, opened["clone"]),
            "closure_reference": closure(mesh.points, reference, target_marks,
                                         opened["reference"]),
        }
    return {"interior": interior, "seconds": seconds,
            "interior_vertices": result.report.get("interior_vertices", 0), "shapes": rows}


def table(runs: list[dict], parts=("Face", "BackHead", "GumsTongue", "Teeth")) -> str:
    lines = ["| shape | run | " + " | ".join(f"{p} error / stretch (ref)" for p in parts)
             + " | closure eye_left / mouth (ref) |", "|---" * (3 + len(parts)) + "|"]
    for name in SHAPES:
        for result in runs:
            row = result["shapes"][name]
            cells = []
            for part in parts:
                error = row["motion_error"].get(part)
                cells.append(f"{'-' if error is None else f'{100 * error:.1f} %'} / "
                             f"{row['stretch'][part]:.2f} ({row['stretch_reference'][part]:.2f})")
            c, r = row["closure"], row["closure_reference"]
            cells.append(f"{c['eye_left']:.3f} ({r['eye_left']:.3f}) / "
                         f"{c['mouth']:.3f} ({r['mouth']:.3f})")
            lines.append(f"| {name} | {'avatar' if result['interior'] else 'paper'} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


# The production case (benchmarks/head.py): remeshed parts, warped head, known answers. The
# knobs were chosen on TUNING and are reported on HELD_OUT (decision 014).
TUNING = {"name": "head_60_warp1", "share": 0.6, "seed": 9, "warp": "smooth_warp"}
HELD_OUT = {"name": "head_40_warp2", "share": 0.4, "seed": 21, "warp": "second_warp"}
COMBINED = "jawOpen+mouthClose"  # ARKit's mouthClose closes the lips of an open jaw
KEY_PARTS = ("Face", "HeadNeck", "MouthSocket", "GumsTongue", "Teeth", "EyeSocketLeft",
             "EyeSocketRight")


def _combine(deltas: dict, name: str) -> np.ndarray:
    return sum(deltas[n] for n in name.split("+"))


def production(spec: dict, settings: CloneSettings | None = None, remeshed=None,
               shapes=None) -> dict:
    """Clone ICT's face onto one production case; per shape (and jawOpen + mouthClose): motion
    error per part, worst stretch per part (clone, the known answer, ICT's own on its original
    head), closure per opening (clone, source, known answer), the static parts' largest motion
    (the hat, the eye blend meshes);
    and the issue's targets checked."""
    from . import cases, head

    if remeshed is None:
        remeshed = head.remesh_parts(spec["share"], spec["seed"])
    case = head.build(remeshed, shapes or head.SHAPES, getattr(cases, spec["warp"]))
    settings = settings or CloneSettings()
    started = time.perf_counter()
    result = clone(case.source, case.target, case.shapes, case.fit_fdps, settings, case.parts)
    seconds = time.perf_counter() - started
    points = case.target.points
    edges = edges_of(case.target.triangles)
    head_points, head_triangles = head.full_head()
    head_edges = edges_of(head_triangles)
    head_parts = {n: np.arange(a, b) for n, (a, b) in head.PARTS.items()}
    source_shapes = dict(case.shapes)
    openings = {"source": largest_openings(case.source.points, source_shapes,
                                           case.source.landmarks)}
    shut = list(openings["source"])  # the target's openings are measured as the source's
    openings["clone"] = largest_openings(points, result.deltas, case.target.landmarks, shut)
    openings["reference"] = largest_openings(points, case.reference, case.target.landmarks, shut)
    rows = {}
    combined = [COMBINED] if all(n in case.reference for n in COMBINED.split("+")) else []
    for name in [*case.reference, *combined]:
        reference, cloned = _combine(case.reference, name), _combine(result.deltas, name)
        errors = {}
        largest = np.linalg.norm(reference, axis=1).max()
        for part, indices in case.groups.items():
            size = np.linalg.norm(reference[indices], axis=1)
            moving = indices[size > MOVING]
            # a part the answer barely moves (< 5 % of the shape's largest motion) has no
            # meaningful relative error; its stretch still shows what the clone did there
            if len(moving) and size.max() >= 0.05 * largest:
                errors[part] = float(np.linalg.norm(reference[moving] - cloned[moving], axis=1)
                                     .sum() / np.linalg.norm(reference[moving], axis=1).sum())
        ict_own = sum(head.head_shape(n) for n in name.split("+"))
        rows[name] = {
            "motion_error": errors,
            "stretch": stretch(points, edges, cloned, case.groups),
            "stretch_reference": stretch(points, edges, reference, case.groups),
            "stretch_source": stretch(head_points, head_edges, ict_own, head_parts),
            "closure": closure(points, cloned, case.target.landmarks, openings["clone"]),
            "closure_source": closure(case.source.points, _combine(source_shapes, name),
                                      case.source.landmarks, openings["source"]),
            "closure_reference": closure(points, reference, case.target.landmarks,
                                         openings["reference"]),
            "static_motion": max(float(np.abs(cloned[case.groups[part]]).max())
                                 for part, role in head.ROLES.items() if role == "static"),
        }
    return {"case": spec, "settings": {"interior": settings.interior,
                                       "contact": settings.contact},
            "target_vertices": len(points), "parts": {n: len(v) for n, v in case.groups.items()},
            "seconds": seconds, "interior_vertices": result.report.get("interior_vertices", 0),
            "closed_like_the_source": result.report.get("closed_like_the_source", {}),
            "shapes": rows, "targets": targets(rows)}


def targets(rows: dict) -> dict:
    """The issue's "Done when" on the production case, each with its figures and whether met."""
    out = {}
    if "jawOpen" in rows:
        jaw = rows["jawOpen"]
        ratio = jaw["stretch"]["MouthSocket"] / jaw["stretch_source"]["MouthSocket"]
        out["jawOpen mouth-socket stretch / ICT's own (<= 1.25)"] = {"value": ratio,
                                                                     "met": ratio <= 1.25}
    for shape, opening in (("eyeBlink_L", "eye_left"), ("eyeBlink_R", "eye_right"),
                           (COMBINED, "mouth")):
        if shape not in rows:
            continue
        residual = abs(rows[shape]["closure"][opening] - rows[shape]["closure_source"][opening])
        out[f"{shape} {opening} closure - source's (<= 0.02)"] = {"value": residual,
                                                                   "met": residual <= 0.02}
    still = max(row["static_motion"] for row in rows.values())
    out["static parts' largest motion, cm (0)"] = {"value": still, "met": still == 0.0}
    return out


def production_tables(run: dict) -> str:
    rows = run["shapes"]
    title = (f"### {run['case']['name']} (interior {run['settings']['interior']}, contact "
             f"{run['settings']['contact']}): {run['target_vertices']:,} vertices, "
             f"{run['interior_vertices']:,} interior, clone {run['seconds']:.1f} s")
    lines = [title, "",
             "| target | value | met |", "|---|---|---|"]
    lines += [f"| {k} | {v['value']:.3f} | {'yes' if v['met'] else 'NO'} |"
              for k, v in run["targets"].items()]
    parts = sorted({p for row in rows.values() for p in row["motion_error"]},
                   key=list(run["parts"]).index)
    lines += ["", "| motion error | " + " | ".join(parts) + " |", "|---" * (1 + len(parts)) + "|"]
    for name, row in rows.items():
        lines.append(f"| {name} | " + " | ".join(
            f"{100 * row['motion_error'][p]:.1f} %" if p in row["motion_error"] else "-"
            for p in parts) + " |")
    lines += ["", "| worst stretch: clone (answer, ICT's own) | " + " | ".join(KEY_PARTS)
              + " | closure eye_left / eye_right / mouth: clone (source, answer) | static |",
              "|---" * (3 + len(KEY_PARTS)) + "|"]
    for name, row in rows.items():
        cells = [f"{row['stretch'][p]:.2f} ({row['stretch_reference'][p]:.2f}, "
                 f"{row['stretch_source'][p]:.2f})" for p in KEY_PARTS]
        c, s_, r = row["closure"], row["closure_source"], row["closure_reference"]
        cells.append(" / ".join(f"{c[o]:.3f} ({s_[o]:.3f}, {r[o]:.3f})"
                                for o in ("eye_left", "eye_right", "mouth")))
        cells.append(f"{row['static_motion']:g}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path)
    parser.add_argument("--production-only", action="store_true",
                        help="only the production cases (remeshed, warped heads)")
    args = parser.parse_args(argv)
    out = {}
    if not args.production_only:
        runs = [run(False), run(True)]
        print(table(runs))
        for result in runs:
            print(f"{'avatar' if result['interior'] else 'paper'}: "
                  f"{result['interior_vertices']} interior vertices, clone "
                  f"{result['seconds']:.1f} s")
        out["full_head"] = runs
    from . import head

    out["production"] = []
    for spec in (TUNING, HELD_OUT):
        remeshed = head.remesh_parts(spec["share"], spec["seed"])
        for settings in (CloneSettings(interior=False, contact=False), CloneSettings()):
            result = production(spec, settings, remeshed)
            print()
            print(production_tables(result))
            out["production"].append(result)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
