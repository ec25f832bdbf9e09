"""Small synthetic faces for unit tests: a curved sheet with a mouth slit and two eye slits.

Feature points are placed on the slits' corners and middles, so every contour is a true mesh
boundary (the case where the contours are exact), and the remaining FDPs sit on the sheet.
"""

from __future__ import annotations

import numpy as np

NX, NY = 41, 41


def _grid_index(i: int, j: int) -> int:
    return j * NX + i


def slit_sheet(slits=((14, 26, 12), (6, 16, 28), (24, 34, 28))):
    """(points, triangles, slits) of a dome-shaped sheet over [-1, 1]^2 cut along rows.

    slits : (i0, i1, j) cuts along row j between columns i0 and i1 (the corners, uncut); the
    vertices strictly between are duplicated, the copies belonging to the triangles below.
    Returns per slit (upper vertex path, lower vertex path), both from corner i0 to corner i1.
    """
    xs, ys = np.meshgrid(np.linspace(-1, 1, NX), np.linspace(-1, 1, NY))
    x, y = xs.ravel(), ys.ravel()
    points = np.stack([x, y, 0.4 * (1 - x**2 - 0.5 * y**2)], 1)
    copies: dict[int, int] = {}
    extra = []
    for i0, i1, j in slits:
        for i in range(i0 + 1, i1):
            copies[_grid_index(i, j)] = len(points) + len(extra)
            extra.append(points[_grid_index(i, j)] - [0.0, 0.01, 0.0])  # the slit is open a little
    points = np.vstack([points, np.array(extra)])
    triangles = []
    for j in range(NY - 1):
        for i in range(NX - 1):
            a, b = _grid_index(i, j), _grid_index(i + 1, j)
            c, d = _grid_index(i + 1, j + 1), _grid_index(i, j + 1)
            # The quad between rows j and j+1 lies *above* row j: use the copies of row j+1's
            # slit vertices (the quad is below row j+1) and the originals of row j.
            c, d = copies.get(c, c), copies.get(d, d)
            triangles += [[a, b, c], [a, c, d]]
    paths = []
    for i0, i1, j in slits:
        upper = [_grid_index(i, j) for i in range(i0, i1 + 1)]
        lower = [upper[0]] + [copies[v] for v in upper[1:-1]] + [upper[-1]]
        paths.append((np.array(upper), np.array(lower)))
    return points, np.array(triangles), paths


def slit_face():
    """(points, triangles, landmarks) with every required FDP: mouth 2.x, eyes 3.x on the slits."""
    points, triangles, paths = slit_sheet()
    (mouth_up, mouth_low), (right_up, right_low), (left_up, left_low) = paths
    mid = lambda path: int(path[len(path) // 2])  # noqa: E731
    g = _grid_index
    landmarks = {
        # mouth: from the right corner 2.5 (-x) to the left corner 2.4 (+x)
        "2.5": int(mouth_up[0]), "2.4": int(mouth_up[-1]),
        "2.2": mid(mouth_up), "2.3": mid(mouth_low),
        # right eye at -x: 3.12 outer (-x end), 3.8 inner; left eye at +x: 3.11 inner, 3.7 outer
        "3.12": int(right_up[0]), "3.8": int(right_up[-1]),
        "3.2": mid(right_up), "3.4": mid(right_low),
        "3.11": int(left_up[0]), "3.7": int(left_up[-1]), "3.1": mid(left_up), "3.3": mid(left_low),
        "2.1": g(20, 2), "8.1": g(20, 14), "8.2": g(20, 10), "8.3": g(28, 12), "8.4": g(12, 12),
        "9.3": g(20, 20), "9.15": g(20, 17), "4.1": g(23, 33), "4.2": g(17, 33),
        "4.5": g(35, 33), "4.6": g(5, 33),
    }
    return points, triangles, landmarks, paths


def bowl(n: int, lift: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """An n x n grid over [-1, 1]^2 lifted onto z = lift (x^2 + y^2), two triangles a cell."""
    u = np.linspace(-1.0, 1.0, n)
    x, y = (a.reshape(-1) for a in np.meshgrid(u, u, indexing="ij"))
    points = np.column_stack([x, y, lift * (x * x + y * y)])
    cell = np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]
    a, b, c, d = ((cell + o).reshape(-1) for o in (0, n, n + 1, 1))
    return points, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
