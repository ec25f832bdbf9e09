"""Where does the core lose accuracy on a remeshed target? ``python -m benchmarks.diagnose``

On the cross-topology cases the right *binding* is known (each target vertex's triangle and
barycentric coordinates on the source, benchmarks/remesh.py) and the right *morph* is the
identity (the target is the source's own surface). So the core's error splits into:

* G alone: the core's fitted G (default settings: the feature points only, decision 002), with
  the true binding;
* the binding alone: the core's projection, with G = identity;
* both: the core as it is.

Prints the motion error (overall, lips, eyelids) of each, and how far G moves the neutral source
and how far the target's landmarks sit from the source's FDPs.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import scipy.sparse

from fmc_pipeline.cloning.clone import clone
from fmc_pipeline.evaluate import evaluate, format_rows

from .cases import SKIN, remeshed_ict
from .run import CASES, _regions

REMESHED = {"remesh_50": (SKIN // 2, 1), "remesh_200": (2 * SKIN, 2)}


def _weights(triangles, triangle, barycentric, count):
    rows = np.repeat(np.arange(len(triangle)), 3)
    # non-finite coordinates (a degenerate fitted triangle) count as no motion, as in run.py
    clean = np.where(np.isfinite(barycentric), barycentric, 0.0)
    return scipy.sparse.csr_matrix((clean.reshape(-1),
                                    (rows, triangles[triangle].reshape(-1))),
                                   shape=(len(triangle), count))


def diagnose(name: str) -> str:
    case = CASES[name]()
    remeshed = remeshed_ict(*REMESHED[name]).remeshed
    result = clone(case.source, case.target, case.shapes, case.fit_fdps, parts=case.parts)
    source = case.source.points
    skin_triangles = case.source.triangles[(case.source.triangles < SKIN).all(axis=1)]
    target_skin = np.flatnonzero(case.skin)
    true = _weights(skin_triangles, remeshed.host, remeshed.barycentric, len(source))
    core = _weights(skin_triangles, result.projection.triangle, result.projection.barycentric,
                    len(source))
    fdps = result.report["feature_points_used"]

    def transfer(weights, morph):
        fitted = source if morph is None else morph(source)
        out = {}
        for shape, deltas in case.shapes:
            moved = deltas if morph is None else morph(source + deltas) - fitted
            full = np.zeros_like(case.target.points)
            full[target_skin] = weights @ moved
            out[shape] = full
        return out

    rows = []
    for label, weights, morph in [("core G, true binding", true, result.rbf),
                                  ("core binding, G = identity", core, None),
                                  ("core (both)", core, result.rbf)]:
        overall = evaluate(case.target.points, case.reference, transfer(weights, morph),
                           vertices=case.skin, regions=_regions(case))["overall"]
        regions = overall["regions"]
        rows.append([label, f"{overall['motion']:.2f}", f"{regions['lips']['motion']:.2f}",
                     f"{regions['eyelids']['motion']:.2f}", f"{overall['max_error']:.2f}"])
    moved = np.linalg.norm(result.rbf(source[:SKIN]) - source[:SKIN], axis=1)
    offsets = np.array([np.linalg.norm(case.target.points[case.target.landmarks[f]]
                                       - source[case.source.landmarks[f]]) for f in fdps])
    finite = np.isfinite(result.projection.barycentric).all(axis=1)
    misses = np.linalg.norm(core @ source - true @ source, axis=1)[finite]
    return "\n".join([
        f"{name}: {case.description}",
        format_rows(["variant", "motion %", "lips %", "lids %", "max %"], rows),
        (f"|G(x) - x| on the source skin: median {np.median(moved):.3f}, max {moved.max():.3f} "
         "(cm; 0 would be right)"),
        (f"target landmark to source FDP: median {np.median(offsets):.3f}, max "
         f"{offsets.max():.3f} cm (vertex quantisation)"),
        (f"core binding vs true location on the source: median {np.median(misses):.3f}, "
         f"95th percentile {np.percentile(misses, 95):.3f}, max {misses.max():.3f} cm; "
        f"{int(result.projection.fallback.sum())} fallback vertices, "
        f"{int((~finite).sum())} with non-finite barycentric coordinates"),
    ])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.diagnose",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("cases", nargs="*", choices=list(REMESHED), default=["remesh_50"])
    args = parser.parse_args(argv)
    for name in args.cases:
        print(diagnose(name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
