"""Whole avatars: ICT's face (the shipped sample: face region + eyeballs, 53 shapes) cloned onto
ICT's full head (26,719 vertices, 17 parts; ../shared/data/ict-facekit), whose own ten shape OBJs
are the known answers, including the mouth socket, teeth and tongue that jawOpen moves.

For each shape: motion error per part (sum |d_ref - d| / sum |d_ref| over the part's moving
vertices), the worst edge stretch per part beside the reference's own, and the closure of the
eyes and the mouth (gap at the contour mid-points as a fraction of the neutral gap) beside the
reference's; as the paper would (every vertex bound) and with the avatar defaults (interior
extension, contact, teeth rigid tooth by tooth).

    python -m benchmarks.avatars [--json benchmarks/results/avatars.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from fmc_pipeline.cloning.clone import CloneSettings, Face, PartPair, clone
from fmc_pipeline.evaluate import closure, edges_of, stretch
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
            "closure": closure(mesh.points, cloned, target_marks),
            "closure_reference": closure(mesh.points, reference, target_marks),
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    runs = [run(False), run(True)]
    print(table(runs))
    for result in runs:
        print(f"{'avatar' if result['interior'] else 'paper'}: "
              f"{result['interior_vertices']} interior vertices, clone {result['seconds']:.1f} s")
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
