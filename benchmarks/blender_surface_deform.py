"""Blender's Surface Deform modifier as a peer: run *inside* a Python that has ``bpy``.

    <venv-with-bpy>/bin/python benchmarks/blender_surface_deform.py IN.npz OUT.npz [REPEAT]

IN.npz (written by benchmarks/peers.py) holds, per case ``<c>``: ``<c>/source`` (N, 3) source skin
points already aligned onto the target (the same landmark similarity as the baselines),
``<c>/source_triangles``, ``<c>/deltas`` (S, N, 3) aligned source deltas, ``<c>/target``
(M, 3), ``<c>/target_triangles``, and ``cases`` (the case names). OUT.npz gets ``<c>/deltas``
(S, M, 3), per run ``<c>/bind_s``, ``<c>/evaluate_s`` and ``<c>/peak_bytes`` (benchmarks/memory.py),
``<c>/error`` (empty when it worked), ``<c>/memory_method`` and ``blender_version``.

How: the target gets a Surface Deform modifier whose target is the source; it is bound once at rest
(timed as the fit), then each shape key of the source is set to 1 alone and the evaluated target
read back (timed as the clone). Uses only numpy and bpy (Blender ships numpy 1.x).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np


def _mesh_object(bpy, name, points, triangles):
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(points))
    mesh.vertices.foreach_set("co", points.astype(np.float32).ravel())
    mesh.loops.add(3 * len(triangles))
    mesh.loops.foreach_set("vertex_index", triangles.astype(np.int32).ravel())
    mesh.polygons.add(len(triangles))
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(triangles), 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(len(triangles), 3, dtype=np.int32))
    mesh.update()
    mesh.validate()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _evaluated_points(bpy, obj, count):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    evaluated = obj.evaluated_get(depsgraph)
    out = np.empty(3 * count, dtype=np.float32)
    evaluated.data.vertices.foreach_get("co", out)
    return out.reshape(count, 3).astype(np.float64)


def run_case(bpy, source, source_triangles, deltas, target, target_triangles):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    src = _mesh_object(bpy, "source", source, source_triangles)
    tgt = _mesh_object(bpy, "target", target, target_triangles)
    if len(src.data.vertices) != len(source) or len(tgt.data.vertices) != len(target):
        raise RuntimeError("Blender's mesh validation changed the vertex count")
    src.shape_key_add(name="Basis", from_mix=False)
    keys = []
    for k in range(len(deltas)):
        key = src.shape_key_add(name=f"s{k}", from_mix=False)
        key.data.foreach_set("co", (source + deltas[k]).astype(np.float32).ravel())
        key.value = 0.0
        keys.append(key)
    started = time.perf_counter()
    modifier = tgt.modifiers.new("surface_deform", "SURFACE_DEFORM")
    modifier.target = src
    bpy.context.view_layer.objects.active = tgt
    with bpy.context.temp_override(object=tgt, active_object=tgt):
        bpy.ops.object.surfacedeform_bind(modifier=modifier.name)
    rest = _evaluated_points(bpy, tgt, len(target))  # binding happens on this evaluation
    if not modifier.is_bound:
        raise RuntimeError("Surface Deform did not bind")
    bound = time.perf_counter()
    out = np.zeros((len(deltas), len(target), 3))
    for k, key in enumerate(keys):
        key.value = 1.0
        out[k] = _evaluated_points(bpy, tgt, len(target)) - rest
        key.value = 0.0
    finished = time.perf_counter()
    return out, bound - started, finished - bound


def main(argv):
    import bpy

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from memory import PeakRss  # standard library only

    source_file, out_file = argv[1], argv[2]
    repeat = int(argv[3]) if len(argv) > 3 else 1
    data = np.load(source_file)
    result = {"blender_version": np.array(bpy.app.version_string)}
    for case in [str(c) for c in data["cases"]]:
        try:
            binds, evaluations, peaks = [], [], []
            for _ in range(repeat):
                with PeakRss(thread=False) as peak:  # no thread beside bpy (memory.py)
                    deltas, bind_s, evaluate_s = run_case(
                        bpy, data[f"{case}/source"], data[f"{case}/source_triangles"],
                        data[f"{case}/deltas"], data[f"{case}/target"],
                        data[f"{case}/target_triangles"])
                binds.append(bind_s)
                evaluations.append(evaluate_s)
                peaks.append(peak.bytes)
                method = peak.method
            result.update({f"{case}/deltas": deltas, f"{case}/bind_s": np.array(binds),
                           f"{case}/evaluate_s": np.array(evaluations),
                           f"{case}/peak_bytes": np.array(peaks), f"{case}/error": np.array(""),
                           f"{case}/memory_method": np.array(method)})
        except Exception as exc:  # reported per case in the benchmark table, not hidden
            result[f"{case}/error"] = np.array(f"{type(exc).__name__}: {exc}")
    np.savez(out_file, **result)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
