"""Point neighbourhoods in compiled code that releases the GIL: normals, FPFH, overlap.

Open3D's KD-tree calls hold Python's GIL for their whole run (``estimate_normals``,
``compute_fpfh_feature``, ``compute_point_cloud_distance``): while one runs, no other
thread of the process runs Python, so a node's executor cannot take the next cloud off
DDS and a second pipeline stage stalls (``integer-ros bench --sections gil`` measures
the longest hold).  These numba kernels (``nogil``) compute the same things:

- the neighbourhood of a query is the set Open3D's hybrid search returns: the ``max_nn``
  nearest points strictly closer than the radius, the query itself included when it is
  one of the points (Open3D sorts them by distance; nothing here needs the order);
- a normal is the eigenvector of the smallest eigenvalue of the neighbourhood's
  covariance (three neighbours at least, else ``(0, 0, 1)``), turned towards a viewpoint;
- FPFH is Rusu et al.'s: per point a simplified histogram (SPFH) of the pair angles to
  its neighbours, 11 bins per angle, summing to 100 each, then the neighbours' SPFH
  weighted by inverse squared distance and normalised per angle, plus its own.

The points go into a grid of cells one radius wide, keys in mixed radix with z fastest,
so the 3 x 3 x 3 cells around a query are 9 ranges of the sorted keys.  Results agree
with Open3D to rounding, up to ties in distance (tests in
``test/registration/test_neighbourhood.py``); without numba the callers keep Open3D.
"""

from __future__ import annotations

import math

import numpy as np

from integer_ros.compiled import threads

try:  # without numba the callers use Open3D (same results, GIL held)
    import numba

    AVAILABLE = True
    _jit = numba.njit(cache=True, nogil=True)
    _pjit = numba.njit(cache=True, nogil=True, parallel=True)
    _prange = numba.prange
except ImportError:  # pragma: no cover - numba is a pinned dependency
    AVAILABLE = False
    _prange = range

    def _jit(fn):
        return fn

    _pjit = _jit

FPFH_BINS = 11  # per angle; 3 angles: 33 values


# --------------------------------------------------------------------------- grid

class Grid:
    """Points sorted into cells of width ``radius`` for radius queries.

    Attributes:
        points: ``(N, 3) float64`` the points in cell order.
        order: ``(N,) int64`` their indices in the caller's array.
        keys: ``(N,) int64`` sorted cell keys.
        lo: ``(3,) float64`` origin of cell ``(1, 1, 1)`` minus one cell.
        dims: ``(3,) int64`` cells per axis (one empty layer around the points).
        cell: cell width (m).
    """

    def __init__(self, points: np.ndarray, radius: float):
        if not radius > 0:
            raise ValueError(f"radius must be > 0, got {radius}")
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        self.cell = float(radius)
        if len(pts) == 0:
            self.lo = np.zeros(3)
            self.dims = np.ones(3, np.int64)
        else:
            self.lo = pts.min(axis=0) - self.cell
            self.dims = np.floor((pts.max(axis=0) - self.lo) / self.cell).astype(np.int64) + 2
        if float(np.prod(self.dims.astype(np.float64))) >= 2.0 ** 62:
            raise ValueError("points too spread out for a grid of this radius")
        keys = _cell_keys(pts, self.lo, self.cell, self.dims)
        self.order = np.argsort(keys, kind="stable")
        self.keys = keys[self.order]
        self.points = pts[self.order]


@_jit
def _cell(x, y, z, lo, cell):
    """The grid cell ``(cx, cy, cz)`` of a point."""
    return (int(math.floor((x - lo[0]) / cell)), int(math.floor((y - lo[1]) / cell)),
            int(math.floor((z - lo[2]) / cell)))


@_jit
def _cell_keys(pts, lo, cell, dims):
    keys = np.empty(pts.shape[0], np.int64)
    for i in range(pts.shape[0]):
        cx, cy, cz = _cell(pts[i, 0], pts[i, 1], pts[i, 2], lo, cell)
        keys[i] = (cx * dims[1] + cy) * dims[2] + cz
    return keys


@_jit
def _near_cells(c, size):
    """The cells ``c - 1 .. c + 1`` that lie in ``0 .. size - 1``, as ``range`` bounds."""
    return max(c - 1, 0), min(c + 1, size - 1) + 1


@_jit
def _rows_of_column(x, y, z0, z1, g_keys, dims):
    """Row range ``(a, b)`` of the cells ``(x, y, z0 .. z1)``: one range of the sorted keys."""
    base = (x * dims[1] + y) * dims[2]
    return (np.searchsorted(g_keys, base + z0),
            np.searchsorted(g_keys, base + z1, side="right"))


@_jit
def _candidates(q0, q1, q2, g_pts, g_keys, lo, cell, dims, r2, buf_i, buf_d):
    """Grid rows closer than ``sqrt(r2)`` to ``(q0, q1, q2)`` into the buffers (grown
    when full); returns (count, buf_i, buf_d)."""
    count = 0
    cx, cy, cz = _cell(q0, q1, q2, lo, cell)
    x0, x1 = _near_cells(cx, dims[0])
    y0, y1 = _near_cells(cy, dims[1])
    z0, z1 = _near_cells(cz, dims[2])
    if z0 >= z1:
        return count, buf_i, buf_d
    for x in range(x0, x1):
        for y in range(y0, y1):
            a, b = _rows_of_column(x, y, z0, z1 - 1, g_keys, dims)
            if count + (b - a) > buf_i.shape[0]:  # room for every row of the range
                size = 2 * (count + (b - a))
                grown_i = np.empty(size, np.int64)
                grown_d = np.empty(size, np.float64)
                grown_i[:count] = buf_i[:count]
                grown_d[:count] = buf_d[:count]
                buf_i, buf_d = grown_i, grown_d
            for j in range(a, b):  # branch-free: every row is written, the near ones kept
                d0 = g_pts[j, 0] - q0
                d1 = g_pts[j, 1] - q1
                d2 = g_pts[j, 2] - q2
                d = d0 * d0 + d1 * d1 + d2 * d2
                buf_i[count] = j
                buf_d[count] = d
                count += d < r2
    return count, buf_i, buf_d


# The max_nn-th nearest of a query's candidates is found by counting them in buckets of
# squared distance below the radius (on a surface they spread evenly there), then sorting
# the one bucket that holds it: two passes and a few values sorted, where a partition of
# every candidate cost half of a 2.5 m / 100-neighbour search (one allocation a query).
_SELECT_BUCKETS = 64


@_jit
def _kth_smallest(values, count, k, limit, hist, scratch):
    """The ``k``-th smallest (0-based) of ``values[:count]``, all in ``[0, limit)``, and
    the work space ``scratch`` (grown when a bucket needs more; ``hist``: _SELECT_BUCKETS
    counts)."""
    nb = hist.shape[0]
    scale = nb / limit
    hist[:] = 0
    for t in range(count):
        hist[min(int(values[t] * scale), nb - 1)] += 1
    below = 0
    b = 0
    while below + hist[b] <= k:
        below += hist[b]
        b += 1
    m = 0
    if hist[b] > scratch.shape[0]:
        scratch = np.empty(2 * hist[b], np.float64)
    for t in range(count):
        if min(int(values[t] * scale), nb - 1) == b:
            scratch[m] = values[t]
            m += 1
    chosen = scratch[:m]
    chosen.sort()
    return chosen[k - below], scratch


@_pjit
def _knn_rows(queries, g_pts, g_order, g_keys, lo, cell, dims, r2, max_nn, out_i, out_d,
              out_n):
    """Per query the ``max_nn`` nearest grid points within the radius, in grid order:
    caller indices in ``out_i``, squared distances in ``out_d``, counts in ``out_n``."""
    n = queries.shape[0]
    chunk = 256
    for c in _prange((n + chunk - 1) // chunk):
        buf_i = np.empty(max(4 * max_nn, 64), np.int64)
        buf_d = np.empty(max(4 * max_nn, 64), np.float64)
        hist = np.empty(_SELECT_BUCKETS, np.int64)
        scratch = np.empty(64, np.float64)
        for q in range(c * chunk, min(n, (c + 1) * chunk)):
            count, buf_i, buf_d = _candidates(queries[q, 0], queries[q, 1], queries[q, 2],
                                              g_pts, g_keys, lo, cell, dims, r2, buf_i, buf_d)
            if count <= max_nn:
                for t in range(count):
                    out_i[q, t] = g_order[buf_i[t]]
                    out_d[q, t] = buf_d[t]
                out_n[q] = count
                continue
            cut, scratch = _kth_smallest(buf_d, count, max_nn - 1, r2, hist, scratch)
            k = 0
            for t in range(count):  # nearer than the cut, then ties at it (grid order)
                if buf_d[t] < cut:
                    out_i[q, k] = g_order[buf_i[t]]
                    out_d[q, k] = buf_d[t]
                    k += 1
            for t in range(count):
                if k == max_nn:
                    break
                if buf_d[t] == cut:
                    out_i[q, k] = g_order[buf_i[t]]
                    out_d[q, k] = buf_d[t]
                    k += 1
            out_n[q] = k


def radius_knn(points: np.ndarray, queries: np.ndarray, radius: float,
               max_nn: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Open3D's hybrid search for every query, in one compiled call (GIL released).

    Args:
        points: ``(N, 3)`` points searched.
        queries: ``(Q, 3)`` query points.
        radius: neighbours are strictly closer than this (m).
        max_nn: at most this many per query, the nearest.

    Returns:
        idx ``(Q, max_nn) int64`` indices into ``points`` (in no particular order; -1
        past the count), d2 ``(Q, max_nn) float64`` their squared distances, count
        ``(Q,) int64``.
    """
    grid = Grid(points, radius)
    q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    idx = np.full((len(q), max_nn), -1, np.int64)
    d2 = np.zeros((len(q), max_nn), np.float64)
    count = np.zeros(len(q), np.int64)
    if len(q) and len(grid.points) and max_nn > 0:
        with threads():
            _knn_rows(q, grid.points, grid.order, grid.keys, grid.lo, grid.cell, grid.dims,
                      radius * radius, max_nn, idx, d2, count)
    return idx, d2, count


@_jit
def _near_any(q0, q1, q2, g_pts, g_keys, lo, cell, dims, r2):
    """Whether some grid point is closer than ``sqrt(r2)`` to ``(q0, q1, q2)``."""
    cx, cy, cz = _cell(q0, q1, q2, lo, cell)
    x0, x1 = _near_cells(cx, dims[0])
    y0, y1 = _near_cells(cy, dims[1])
    z0, z1 = _near_cells(cz, dims[2])
    if z0 >= z1:
        return False
    for x in range(x0, x1):
        for y in range(y0, y1):
            a, b = _rows_of_column(x, y, z0, z1 - 1, g_keys, dims)
            for j in range(a, b):
                d0 = g_pts[j, 0] - q0
                d1 = g_pts[j, 1] - q1
                d2 = g_pts[j, 2] - q2
                if d0 * d0 + d1 * d1 + d2 * d2 < r2:
                    return True
    return False


@_pjit
def _any_rows(queries, g_pts, g_keys, lo, cell, dims, r2, out):
    for q in _prange(queries.shape[0]):
        out[q] = _near_any(queries[q, 0], queries[q, 1], queries[q, 2], g_pts, g_keys, lo,
                           cell, dims, r2)


def within(grid: Grid, queries: np.ndarray) -> np.ndarray:
    """``(Q,) bool``: some grid point is strictly closer than the grid's cell width."""
    q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(q), dtype=np.bool_)
    if len(q) and len(grid.points):
        with threads():
            _any_rows(q, grid.points, grid.keys, grid.lo, grid.cell, grid.dims,
                      grid.cell * grid.cell, out)
    return out


# --------------------------------------------------------------------------- normals

@_jit
def _smallest_eigenvector(a00, a01, a02, a11, a12, a22):
    """Unit eigenvector of the smallest eigenvalue of a symmetric 3x3 matrix.

    The eigenvalue in closed form (trigonometric solution of the characteristic cubic),
    the vector as the longest cross product of two rows of ``A - lambda I``.
    """
    scale = max(abs(a00), abs(a01), abs(a02), abs(a11), abs(a12), abs(a22))
    if scale == 0.0:
        return 0.0, 0.0, 1.0
    a00 /= scale
    a01 /= scale
    a02 /= scale
    a11 /= scale
    a12 /= scale
    a22 /= scale
    off = a01 * a01 + a02 * a02 + a12 * a12
    if off == 0.0:  # diagonal: the axis of the smallest entry
        if a00 <= a11 and a00 <= a22:
            return 1.0, 0.0, 0.0
        if a11 <= a22:
            return 0.0, 1.0, 0.0
        return 0.0, 0.0, 1.0
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
           + a02 * (a01 * a12 - b11 * a02)) / (p * p * p)
    half = min(1.0, max(-1.0, 0.5 * det))
    angle = math.acos(half) / 3.0
    lam = q + 2.0 * p * math.cos(angle + 2.0 * math.pi / 3.0)  # the smallest root
    m00, m11, m22 = a00 - lam, a11 - lam, a22 - lam
    # rows (m00, a01, a02), (a01, m11, a12), (a02, a12, m22); their cross products
    c0 = (a01 * a12 - a02 * m11, a02 * a01 - m00 * a12, m00 * m11 - a01 * a01)
    c1 = (a01 * m22 - a02 * a12, a02 * a02 - m00 * m22, m00 * a12 - a01 * a02)
    c2 = (m11 * m22 - a12 * a12, a12 * a02 - a01 * m22, a01 * a12 - m11 * a02)
    n0 = c0[0] * c0[0] + c0[1] * c0[1] + c0[2] * c0[2]
    n1 = c1[0] * c1[0] + c1[1] * c1[1] + c1[2] * c1[2]
    n2 = c2[0] * c2[0] + c2[1] * c2[1] + c2[2] * c2[2]
    if n0 >= n1 and n0 >= n2:
        best, norm = c0, n0
    elif n1 >= n2:
        best, norm = c1, n1
    else:
        best, norm = c2, n2
    if norm > 1e-30:
        s = 1.0 / math.sqrt(norm)
        return best[0] * s, best[1] * s, best[2] * s
    # rank <= 1: any vector orthogonal to the longest row
    r0 = (m00, a01, a02)
    r1 = (a01, m11, a12)
    r2 = (a02, a12, m22)
    l0 = r0[0] ** 2 + r0[1] ** 2 + r0[2] ** 2
    l1 = r1[0] ** 2 + r1[1] ** 2 + r1[2] ** 2
    l2 = r2[0] ** 2 + r2[1] ** 2 + r2[2] ** 2
    r = r0 if l0 >= l1 and l0 >= l2 else (r1 if l1 >= l2 else r2)
    if abs(r[0]) > abs(r[2]):
        v = (-r[1], r[0], 0.0)
    else:
        v = (0.0, -r[2], r[1])
    vn = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    if vn == 0.0:
        return 0.0, 0.0, 1.0
    return v[0] / vn, v[1] / vn, v[2] / vn


@_pjit
def _normals_rows(pts, queries, idx, count, view, out):
    for i in _prange(queries.shape[0]):
        k = count[i]
        if k < 3:
            out[i, 0], out[i, 1], out[i, 2] = 0.0, 0.0, 1.0
        else:
            m0 = m1 = m2 = 0.0
            for t in range(k):
                j = idx[i, t]
                m0 += pts[j, 0]
                m1 += pts[j, 1]
                m2 += pts[j, 2]
            m0 /= k
            m1 /= k
            m2 /= k
            c00 = c01 = c02 = c11 = c12 = c22 = 0.0
            for t in range(k):
                j = idx[i, t]
                d0, d1, d2 = pts[j, 0] - m0, pts[j, 1] - m1, pts[j, 2] - m2
                c00 += d0 * d0
                c01 += d0 * d1
                c02 += d0 * d2
                c11 += d1 * d1
                c12 += d1 * d2
                c22 += d2 * d2
            n0, n1, n2 = _smallest_eigenvector(c00, c01, c02, c11, c12, c22)
            out[i, 0], out[i, 1], out[i, 2] = n0, n1, n2
        if view.shape[0] == 3:  # towards the viewpoint
            s = ((view[0] - queries[i, 0]) * out[i, 0] + (view[1] - queries[i, 1]) * out[i, 1]
                 + (view[2] - queries[i, 2]) * out[i, 2])
            if s < 0.0:
                out[i, 0], out[i, 1], out[i, 2] = -out[i, 0], -out[i, 1], -out[i, 2]


def normals(points: np.ndarray, radius: float, max_nn: int,
            viewpoint: np.ndarray | None = None, queries: np.ndarray | None = None
            ) -> np.ndarray:
    """``(Q, 3) float64`` unit normals from the hybrid neighbourhoods (see module).

    ``viewpoint``: each normal is flipped to face it (Open3D's
    ``orient_normals_towards_camera_location``); None leaves the sign as computed.
    ``queries``: where the normals are taken (their neighbours are ``points``); None:
    at every point (``Q = N``).
    """
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    q = pts if queries is None else np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    idx, _, count = radius_knn(pts, q, radius, max_nn)
    out = np.zeros((len(q), 3), np.float64)
    view = np.zeros(0) if viewpoint is None else np.asarray(viewpoint, np.float64).reshape(3)
    if len(q) and len(pts):
        with threads():
            _normals_rows(pts, q, idx, count, view, out)
    return out


def strided_normals(points: np.ndarray, radius: float, max_nn: int,
                    max_queries: int) -> np.ndarray:
    """:func:`normals` at most at ``max_queries`` of ``points``, every k-th where there
    are more (0: at all of them); their neighbourhoods come from all points."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    step = -(-len(pts) // max_queries) if max_queries > 0 else 1
    return normals(pts, radius, max_nn, queries=pts[::step] if step > 1 else None)


# --------------------------------------------------------------------------- FPFH

@_jit
def _bin(value, lo, width):
    b = int(math.floor(FPFH_BINS * (value - lo) / width))
    return min(max(b, 0), FPFH_BINS - 1)


@_pjit
def _spfh_rows(pts, nrm, rows, idx, count, out):
    """SPFH of the points ``rows`` into ``out[rows]``; ``idx`` / ``count`` row ``r``:
    the neighbourhood of point ``rows[r]``."""
    for r in _prange(rows.shape[0]):
        i = rows[r]
        k = count[r]
        if k <= 1:
            continue
        incr = 100.0 / (k - 1)  # the point itself is one of its neighbours
        p0, p1, p2 = pts[i, 0], pts[i, 1], pts[i, 2]
        for t in range(k):
            j = idx[r, t]
            if j == i:
                continue
            d0, d1, d2 = pts[j, 0] - p0, pts[j, 1] - p1, pts[j, 2] - p2
            dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if dist == 0.0:
                f0 = f1 = f2 = 0.0
            else:
                u0, u1, u2 = nrm[i, 0], nrm[i, 1], nrm[i, 2]
                w0, w1, w2 = nrm[j, 0], nrm[j, 1], nrm[j, 2]
                a1 = (u0 * d0 + u1 * d1 + u2 * d2) / dist
                a2 = (w0 * d0 + w1 * d1 + w2 * d2) / dist
                if abs(a1) < abs(a2):  # acos(|a1|) > acos(|a2|): acos falls
                    u0, u1, u2, w0, w1, w2 = w0, w1, w2, u0, u1, u2  # source: the other end
                    d0, d1, d2 = -d0, -d1, -d2
                    f2 = -a2
                else:
                    f2 = a1
                v0 = d1 * u2 - d2 * u1  # v = d x u
                v1 = d2 * u0 - d0 * u2
                v2 = d0 * u1 - d1 * u0
                vn = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
                if vn == 0.0:
                    f0 = f1 = f2 = 0.0
                else:
                    v0, v1, v2 = v0 / vn, v1 / vn, v2 / vn
                    x0 = u1 * v2 - u2 * v1  # w = u x v
                    x1 = u2 * v0 - u0 * v2
                    x2 = u0 * v1 - u1 * v0
                    f1 = v0 * w0 + v1 * w1 + v2 * w2
                    f0 = math.atan2(x0 * w0 + x1 * w1 + x2 * w2, u0 * w0 + u1 * w1 + u2 * w2)
            out[i, _bin(f0, -math.pi, 2.0 * math.pi)] += incr
            out[i, FPFH_BINS + _bin(f1, -1.0, 2.0)] += incr
            out[i, 2 * FPFH_BINS + _bin(f2, -1.0, 2.0)] += incr


@_pjit
def _fpfh_rows(spfh, rows, idx, d2, count, out):
    """FPFH of the points ``rows`` into ``out[r]``, from the SPFH of their neighbours;
    ``idx`` / ``d2`` / ``count`` row ``r``: the neighbourhood of point ``rows[r]``."""
    dims = spfh.shape[1]
    for r in _prange(rows.shape[0]):
        i = rows[r]
        k = count[r]
        if k <= 1:
            continue
        s0 = s1 = s2 = 0.0
        for t in range(k):
            dist = d2[r, t]
            if dist == 0.0:  # the point itself (and any duplicate)
                continue
            j = idx[r, t]
            for b in range(dims):
                val = spfh[j, b] / dist
                out[r, b] += val
                if b < FPFH_BINS:
                    s0 += val
                elif b < 2 * FPFH_BINS:
                    s1 += val
                else:
                    s2 += val
        s0 = 100.0 / s0 if s0 != 0.0 else 0.0
        s1 = 100.0 / s1 if s1 != 0.0 else 0.0
        s2 = 100.0 / s2 if s2 != 0.0 else 0.0
        for b in range(dims):
            s = s0 if b < FPFH_BINS else (s1 if b < 2 * FPFH_BINS else s2)
            out[r, b] = out[r, b] * s + spfh[i, b]


def fpfh(points: np.ndarray, point_normals: np.ndarray, radius: float,
         max_nn: int, rows: np.ndarray | None = None) -> np.ndarray:
    """``(N, 33) float64`` FPFH of oriented points (see module), GIL released.

    ``rows``: only the FPFH of these points, ``(len(rows), 33)``, the same values; the
    SPFH is then computed only where their neighbourhoods reach.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    nrm = np.ascontiguousarray(point_normals, dtype=np.float64).reshape(-1, 3)
    spfh = np.zeros((len(pts), 3 * FPFH_BINS), np.float64)
    if rows is None:
        rows = np.arange(len(pts))
        idx, d2, count = radius_knn(pts, pts, radius, max_nn)
        reach, idx_r, count_r = rows, idx, count
    else:
        rows = np.ascontiguousarray(rows, dtype=np.int64)
        idx, d2, count = radius_knn(pts, pts[rows], radius, max_nn)
        reach = np.unique(idx[idx >= 0])  # the rows are their own neighbours
        idx_r, _, count_r = radius_knn(pts, pts[reach], radius, max_nn)
    out = np.zeros((len(rows), 3 * FPFH_BINS), np.float64)
    if len(pts) and len(rows):
        with threads():
            _spfh_rows(pts, nrm, reach, idx_r, count_r, spfh)
            _fpfh_rows(spfh, rows, idx, d2, count, out)
    return out


def warm_up() -> None:
    """Compile (or load from numba's disk cache) every kernel on a tiny input."""
    if not AVAILABLE:
        return
    pts = np.random.default_rng(0).random((40, 3))
    nrm = normals(pts, 0.5, 10, np.zeros(3))
    normals(pts, 0.5, 10)
    fpfh(pts, nrm, 0.6, 20)
    within(Grid(pts, 0.3), pts)
