"""The CLI's commands beyond validate/run: evaluate, animate, preview (and synthesize).

Each takes the parsed arguments, does its work through the library, and returns the lines to
print; the CLI (cli.py) owns parsing, printing and exit codes.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from .errors import ConfigError, FmcError, blame
from .io import ReadOptions, read_face
from .io.atomic import atomic_write_text
from .landmarks import load_landmarks, validate_landmarks
from .model import FaceAsset, select_vertices
from .outputs import clean, config_inputs, input_set, refuse_destination, write_checked


def _png(path: Path, flag: str) -> None:
    if path.suffix.lower() != ".png":
        raise ConfigError("pictures are written as .png", file=str(path), field=flag)


def evaluate(args) -> list[str]:
    """Clone as the config says (in memory), then score the clone against reference shapes."""
    from . import evaluate as metrics
    from .config import load_config
    from .pipeline import clone_job, prepare

    config = load_config(args.config)
    # The reference holds the target's meshes: the config's choice unless --mesh says otherwise.
    mesh = getattr(args, "mesh", None) or config.target.mesh
    reference = read_face(args.reference, ReadOptions(mesh=mesh))
    if not reference.blendshapes:
        raise ConfigError("has no blendshapes to compare with", file=str(args.reference),
                          field="--reference")
    if args.plot is not None:
        _png(args.plot, "--plot")
    for output, flag in ((args.json, "--json"), (args.plot, "--plot")):
        if output is not None:
            refuse_destination(output, [*config_inputs(config), args.reference], flag)
    job = prepare(config)
    target = job.target.asset
    if reference.mesh.vertex_count != target.mesh.vertex_count:
        raise ConfigError(f"has {reference.mesh.vertex_count} vertices, the target "
                          f"{target.mesh.vertex_count}", file=str(args.reference),
                          field="--reference")
    result = clone_job(config, job)
    cloned = {job.output_name(name): deltas for name, deltas in result.deltas.items()}
    skin = np.ones(target.mesh.vertex_count, dtype=bool)
    for indices in job.target_parts.values():
        skin[indices] = False
    scores = metrics.evaluate(target.mesh.points, {s.name: s.deltas for s in reference.blendshapes},
                              cloned, dict(job.target.landmarks.points), vertices=skin)
    scores["avatar"] = metrics.avatar_scores(
        target.mesh.points, target.mesh.triangles(), target.mesh.groups,
        {s.name: s.deltas for s in reference.blendshapes}, cloned,
        dict(job.target.landmarks.points))
    lines = metrics.format_table(scores, max_shapes=args.max_shapes).splitlines()
    if args.json is not None:
        atomic_write_text(args.json, json.dumps(scores, indent=2) + "\n")
        lines.append(f"wrote {clean(args.json)}")
    if args.plot is not None:
        errors = metrics.vertex_errors({s.name: s.deltas for s in reference.blendshapes},
                                       cloned)
        metrics.plot_vertex_errors(target.mesh.points, target.mesh.triangles(), errors, args.plot,
                                   title=f"max error per vertex over {len(result.deltas)} shapes")
        lines.append(f"wrote {clean(args.plot)}")
    return lines


def _asset_with_landmarks(path: Path, landmarks: Path | None, mesh=None) -> FaceAsset:
    """The asset (its meshes ``mesh``, as ``target.mesh`` in a config; default all), with the
    landmarks file's points when one is given (checked against it)."""
    asset = read_face(path, ReadOptions(mesh=mesh))
    if landmarks is not None:
        with blame(clean(landmarks), "--landmarks"):
            loaded = load_landmarks(landmarks)
            validate_landmarks(loaded, asset.mesh.vertex_count, mesh_label=path.name)
        asset = replace(asset, metadata={**asset.metadata, "landmarks": dict(loaded.points)})
    return asset


def animate(args) -> tuple[list[str], list[str]]:
    """Bake a FAP stream onto a face with MPEG-4 blendshapes; returns (lines, warnings)."""
    from .animate import build_animation
    from .mpeg4.fapstream import read_fap

    inputs = input_set([args.asset, args.stream, args.landmarks])
    refuse_destination(args.output, inputs, "--output")
    suffix = args.output.suffix.lower()
    if suffix not in (".glb", ".gltf", ".usd", ".usda", ".usdc"):
        raise ConfigError("animations are written as .glb, .gltf, .usd, .usda or .usdc",
                          file=str(args.output), field="--output")
    asset = _asset_with_landmarks(args.asset, args.landmarks, getattr(args, "mesh", None))
    stream = read_fap(args.stream)
    animation, warnings = build_animation(asset, stream)
    more: list[str] = []

    def write(staged: Path) -> list[Path]:
        if suffix in (".glb", ".gltf"):
            from .io.gltf_animation import write_animated_gltf

            files, notes = write_animated_gltf(staged, asset, animation)
        else:
            from .io.usd import write_animated_usd

            files, notes = write_animated_usd(staged, asset, animation)
        more.extend(notes)
        return files

    paths = write_checked(args.output, "--output", inputs, write)
    baked = (f"baked {animation.n_frames} frames at {animation.fps:g} fps onto "
             f"{len(animation.shape_names)} shapes")
    lines = [baked] + [f"wrote {clean(p)}" for p in paths]
    return lines, warnings + more


def preview(args) -> list[str]:
    """A grid of faces (columns) by shapes (rows), or a strip of animation frames."""
    from . import preview as render

    _png(args.output, "--output")
    refuse_destination(args.output, input_set([*args.assets, args.stream]), "--output")
    mesh = getattr(args, "mesh", None)
    assets = [read_face(path, ReadOptions(mesh=mesh)) for path in args.assets]
    if args.stream is not None:
        from .animate import build_animation, frame_deltas
        from .mpeg4.fapstream import read_fap

        asset = assets[0]
        animation, _ = build_animation(asset, read_fap(args.stream))
        step = max(1, animation.n_frames // max(1, args.frames))
        rows = list(range(0, animation.n_frames, step))[:args.frames]
        frames = frame_deltas(animation, asset, rows)
        path = render.render_strip(Path(args.assets[0]).stem, asset.mesh.points,
                                   asset.mesh.triangles(), frames, args.output,
                                   focus=render.face_focus(asset))
        return [f"wrote {clean(path)}"]
    names = args.shapes.split(",") if args.shapes else [s.name for s in assets[0].blendshapes]
    missing = [(a.path, n) for a in assets for n in names if n not in
               {s.name for s in a.blendshapes}]
    if missing:
        file, name = missing[0]
        raise FmcError(f"has no shape {name!r}", file=file, field="--shapes")
    columns = [(*render.face_column(Path(path).stem, asset), render.face_focus(asset))
               for path, asset in zip(args.assets, assets)]
    return [f"wrote {clean(render.render_grid(columns, names, args.output, neutral=True))}"]


def synthesize(args) -> tuple[list[str], list[str]]:
    """Make the MPEG-4 morph targets on a neutral face and write it with them."""
    from .io import write_face
    from .mpeg4.synthesize import synthesize as make_shapes

    inputs = input_set([args.asset, args.landmarks])
    refuse_destination(args.output, inputs, "--output")
    asset = _asset_with_landmarks(args.asset, args.landmarks, getattr(args, "mesh", None))
    landmarks = asset.metadata.get("landmarks")
    if not landmarks:
        raise ConfigError("stores no feature points; give --landmarks", file=str(args.asset),
                          field="--landmarks")
    skin = np.ones(asset.mesh.vertex_count, dtype=bool)
    if args.rigid:
        skin[select_vertices(asset.mesh, args.rigid, file=str(args.asset), field="--rigid")] = False
    if getattr(args, "from_rig", False) or getattr(args, "fap_table", None):
        return _synthesize_from_rig(args, asset, dict(landmarks), skin)
    shapes, warnings = make_shapes(asset.mesh.points, asset.mesh.triangles(), dict(landmarks),
                                   skin_mask=skin)
    paths = write_checked(args.output, "--output", inputs, lambda staged: write_face(
        staged, replace(asset, blendshapes=tuple(shapes)), {"final_path": str(args.output)}))
    return [f"made {len(shapes)} MPEG-4 shapes"] + [f"wrote {clean(p)}" for p in paths], warnings


def rig_solve_summary(report: dict) -> str:
    """One line: how many MPEG-4 shapes came from the rig, with corrections, or as bumps."""
    made = [m["made"] for m in report["shapes"].values()]
    return (f"made {len(made)} MPEG-4 shapes from the rig: {made.count('rig')} rig only, "
            f"{made.count('rig+bump')} rig with bump corrections, {made.count('bump')} "
            f"synthesized bumps, {made.count('table')} from the table")


def _synthesize_from_rig(args, asset: FaceAsset, landmarks: dict, skin: np.ndarray):
    """``synthesize --from-rig``: solve the shapes from the asset's own shapes, and write the
    table and the per-shape report beside the output (``<stem>.fap-table.json``,
    ``<stem>.rig-solve.json``)."""
    from .io import write_face
    from .io.atomic import atomic_write_files
    from .mpeg4.rig_solve import load_fap_table, solve_from_rig, write_fap_table

    if not asset.blendshapes:
        raise ConfigError("has no blendshapes to solve from; leave out --from-rig",
                          file=str(args.asset), field="--from-rig")
    table = load_fap_table(args.fap_table) if args.fap_table else None
    table_path = args.output.with_name(args.output.stem + ".fap-table.json")
    report_path = args.output.with_name(args.output.stem + ".rig-solve.json")
    for path in (table_path, report_path):
        refuse_destination(path, [args.asset, args.landmarks] +
                       ([Path(args.fap_table)] if args.fap_table else []), "--output")
    with blame(clean(args.asset), "--from-rig"):
        result = solve_from_rig(asset.mesh.points, asset.mesh.triangles(), landmarks,
                                asset.blendshapes, skin_mask=skin, table=table)
    paths = write_face(args.output, replace(asset, blendshapes=tuple(result.shapes)))
    body = write_fap_table(table_path, result.table, rig_source=Path(args.asset).name)
    atomic_write_files([(table_path, body.encode()),
                        (report_path, (json.dumps(result.report, indent=1) + "\n").encode())])
    lines = [rig_solve_summary(result.report)]
    lines += [f"wrote {clean(p)}" for p in [*paths, table_path, report_path]]
    return lines, result.warnings


def inspect(args) -> list[str]:
    """Read one file with the reader its suffix chooses and say what it holds; writes nothing.
    A quick check of a vendor's file (and what the fuzzing harness, tools/fuzz.py, drives)."""
    path = Path(args.file)
    suffix = path.suffix.lower()
    if suffix == ".fap":
        from .mpeg4.fapstream import read_fap

        stream = read_fap(path)
        return [(f"{clean(path)}: FAP stream {stream.version}, {stream.n_frames} frames at "
                 f"{stream.fps:g} fps")]
    if suffix == ".json":
        landmarks = load_landmarks(path)
        made = "" if landmarks.mesh is None else f" for mesh {landmarks.mesh!r}"
        how = ", detected" if landmarks.detected_by else ""
        return [f"{clean(path)}: {len(landmarks.points)} feature points{made}{how}"]
    if suffix in (".yaml", ".yml"):
        from .config import load_config

        config = load_config(path)
        return [f"{clean(path)}: config with {len(config.outputs)} output(s)"]
    asset = read_face(path)
    mesh = asset.mesh
    # an OBJ's groups are the names --mesh (target.mesh) chooses: otherwise only a wrong one
    # lists them (glTF and USD groups also hold primitives and subsets, which --mesh refuses)
    groups = ("" if asset.format != "obj" or len(mesh.groups) < 2 else
              f"; {len(mesh.groups)} groups (--mesh): " + ", ".join(
                  f"{name} ({len(vertices)} vertices)" for name, vertices in mesh.groups.items()))
    return [(f"{clean(path)}: {mesh.vertex_count} vertices, {len(mesh.face_vertex_counts)} "
             f"faces, {len(asset.blendshapes)} blendshapes{groups}")]
