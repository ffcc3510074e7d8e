"""Offscreen rendering of the cell coloured by surface tension: a small numba z-buffer rasteriser.

No display, no OpenGL, no matplotlib figure: :func:`render_cell` returns an ``(H, W, 3) uint8``
image (about 1–3 ms at 256×256 for 642 vertices).  The view is a fixed oblique orthographic
camera looking at the midpoint between the start and the target; the membrane is Gouraud
coloured by Γ through matplotlib's diverging ``RdBu_r`` (blue low, white at the middle of
``tension_range``, red high: the same table as the recordings, :mod:`cellenv.recording.colormap`)
and Lambert shaded.  Markers are drawn over it: the target (green), the start (grey) — a disc when in front
of the membrane, a ring when hidden by it — the centroid's path (dark line) and the centroid
(black dot).  Walls (``walls=``: solver.Plane, Cylinder, Sphere, Box, Grid, e.g. ``sim.walls``) are
drawn as translucent slate surfaces clipped to the framed box, found by sphere tracing their signed
distance along each pixel's ray (the two nearest surfaces of each wall, Lambert shaded, composited
back to front over the cell and the background).
"""
from __future__ import annotations

import numpy as np
from numba import njit

_VIEW = np.array([1.0, -1.6, 0.9])          # camera position direction (looking toward −_VIEW)


def _camera(view=_VIEW):
    w = np.asarray(view, dtype=np.float64)
    w = w / np.linalg.norm(w)                 # toward the camera
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(up, w)
    right /= np.linalg.norm(right)
    true_up = np.cross(w, right)
    return right, true_up, w


def _lut() -> np.ndarray:
    from cellenv.recording.colormap import TENSION_MAP, table
    return np.ascontiguousarray(table(TENSION_MAP))


_LUT = _lut()


@njit(cache=True)
def _rasterise(P, depth, shade, value, F, lut, img, zbuf):
    """Fill triangles with per-vertex value (0..1 → lut) times per-face shade; z-buffer test."""
    h, w = zbuf.shape
    nl = lut.shape[0]
    for f in range(F.shape[0]):
        s = shade[f]
        if s <= 0.0:
            continue                          # back face
        a = F[f, 0]
        b = F[f, 1]
        c = F[f, 2]
        x0 = P[a, 0]
        y0 = P[a, 1]
        x1 = P[b, 0]
        y1 = P[b, 1]
        x2 = P[c, 0]
        y2 = P[c, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0:
            continue
        xmin = int(max(0.0, np.floor(min(x0, min(x1, x2)))))
        xmax = int(min(w - 1.0, np.ceil(max(x0, max(x1, x2)))))
        ymin = int(max(0.0, np.floor(min(y0, min(y1, y2)))))
        ymax = int(min(h - 1.0, np.ceil(max(y0, max(y1, y2)))))
        for py in range(ymin, ymax + 1):
            for px in range(xmin, xmax + 1):
                qx = px + 0.5
                qy = py + 0.5
                l0 = ((x1 - qx) * (y2 - qy) - (x2 - qx) * (y1 - qy)) / area
                l1 = ((x2 - qx) * (y0 - qy) - (x0 - qx) * (y2 - qy)) / area
                l2 = 1.0 - l0 - l1
                if l0 < -1e-9 or l1 < -1e-9 or l2 < -1e-9:
                    continue
                z = l0 * depth[a] + l1 * depth[b] + l2 * depth[c]
                if z <= zbuf[py, px]:
                    continue
                zbuf[py, px] = z
                v = l0 * value[a] + l1 * value[b] + l2 * value[c]
                k = int(v * (nl - 1) + 0.5)
                if k < 0:
                    k = 0
                elif k > nl - 1:
                    k = nl - 1
                for ch in range(3):
                    img[py, px, ch] = lut[k, ch] * s


def _disc(img, cx, cy, r, color):
    h, w = img.shape[:2]
    x0, x1 = max(0, int(cx - r - 1)), min(w, int(cx + r + 2))
    y0, y1 = max(0, int(cy - r - 1)), min(h, int(cy + r + 2))
    if x0 >= x1 or y0 >= y1:
        return
    y, x = np.ogrid[y0:y1, x0:x1]
    mask = (x + 0.5 - cx) ** 2 + (y + 0.5 - cy) ** 2 <= r * r
    img[y0:y1, x0:x1][mask] = color


def _ring(img, cx, cy, r, thickness, color):
    h, w = img.shape[:2]
    x0, x1 = max(0, int(cx - r - 1)), min(w, int(cx + r + 2))
    y0, y1 = max(0, int(cy - r - 1)), min(h, int(cy + r + 2))
    if x0 >= x1 or y0 >= y1:
        return
    y, x = np.ogrid[y0:y1, x0:x1]
    d2 = (x + 0.5 - cx) ** 2 + (y + 0.5 - cy) ** 2
    mask = (d2 <= r * r) & (d2 >= (r - thickness) ** 2)
    img[y0:y1, x0:x1][mask] = color


@njit(cache=True)
def _polyline(img, pts, color, width):
    """Stamp discs of radius ``width`` [px] every half pixel along the polyline ``pts`` (k, 2)."""
    h, w = img.shape[0], img.shape[1]
    r2 = width * width
    ir = int(width) + 1
    for s in range(pts.shape[0] - 1):
        x0, y0 = pts[s, 0], pts[s, 1]
        dx, dy = pts[s + 1, 0] - x0, pts[s + 1, 1] - y0
        n = int(2.0 * max(abs(dx), abs(dy))) + 1
        for k in range(n + 1):
            cx = x0 + dx * k / n
            cy = y0 + dy * k / n
            for py in range(max(0, int(cy) - ir), min(h, int(cy) + ir + 1)):
                for px in range(max(0, int(cx) - ir), min(w, int(cx) + ir + 1)):
                    if (px + 0.5 - cx) ** 2 + (py + 0.5 - cy) ** 2 <= r2:
                        for ch in range(3):
                            img[py, px, ch] = color[ch]


_WALL_COLOR = np.array([0.36, 0.42, 0.52])
_WALL_ALPHA = 0.45
_WALL_BLOCK = 2


def _quadratic_hits(a, b, c):
    """The two roots t₁ ≥ t₂ of a t² + b t + c = 0 (NaN where none is real; a > 0)."""
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.sqrt(disc)
        t1, t2 = (-b + r) / (2 * a), (-b - r) / (2 * a)
    bad = ~(disc >= 0)
    t1[bad] = np.nan
    t2[bad] = np.nan
    return t1, t2


def _analytic_hits(wall, base, back):
    """The ray parameters t (descending: nearest the camera first) where base + t·back meets the
    surface of a Plane, Sphere or Cylinder (closed forms), or None for another kind."""
    from solver.walls.shapes import CYLINDER, PLANE, SPHERE
    if wall.kind == PLANE:
        n = np.asarray(wall.normal)
        nb = float(n @ back)
        t = np.full(base.shape[0], np.nan)
        if abs(nb) > 1e-12:
            t = -((base - np.asarray(wall.point)) @ n) / nb
        return [t]
    if wall.kind == SPHERE:
        r = base - np.asarray(wall.center)
        return list(_quadratic_hits(np.full(len(r), 1.0), 2 * (r @ back), np.einsum("ij,ij->i", r, r) - wall.radius ** 2))
    if wall.kind == CYLINDER:
        ax = np.asarray(wall.axis)
        r = base - np.asarray(wall.point)
        r = r - np.outer(r @ ax, ax)
        bp = back - (back @ ax) * ax
        a = float(bp @ bp)
        if a < 1e-12:
            return [np.full(base.shape[0], np.nan)]
        return list(_quadratic_hits(np.full(len(r), a), 2 * (r @ bp), np.einsum("ij,ij->i", r, r) - wall.radius ** 2))
    return None


def _traced_hits(wall, base, back, reach, hits=2, iterations=160):
    """Sphere tracing of the surface d = 0 of any wall along base + t·back, t from +reach down: steps of
    |d|/L (L the wall's Lipschitz bound), clipped to [reach/96, reach/8]; a sign change between two
    samples is a crossing (placed by linear interpolation).  The first ``hits`` crossings per ray."""
    from solver.walls.distance import lipschitz, signed_distance
    L = lipschitz(wall)
    m = base.shape[0]
    out = [np.full(m, np.nan) for _ in range(hits)]
    count = np.zeros(m, dtype=np.int64)
    t = np.full(m, reach)
    prev_t = t.copy()
    prev_d = np.full(m, np.nan)
    act = np.arange(m)
    for _ in range(iterations):
        if act.size == 0:
            break
        P = np.ascontiguousarray(base[act] + t[act, None] * back)
        d, g = np.empty(act.size), np.empty((act.size, 3))
        signed_distance(wall, P, d, g)
        fin = np.isfinite(d)                              # a Grid is no wall outside its box
        d = np.where(fin, d, np.nan)
        pd = prev_d[act]
        cross = fin & np.isfinite(pd) & (np.sign(pd) != np.sign(d))
        if cross.any():
            ix = act[cross]
            s = pd[cross] / (pd[cross] - d[cross])
            tc = prev_t[ix] + s * (t[ix] - prev_t[ix])
            for k in range(hits):
                put = count[ix] == k
                out[k][ix[put]] = tc[put]
            count[ix] += 1
        prev_d[act] = d
        prev_t[act] = t[act]
        t[act] -= np.where(fin, np.clip(np.abs(d) / L, reach / 96, reach / 8), reach / 96)
        act = act[(t[act] > -reach) & (count[act] < hits)]
    return out


def _wall_hits(wall, base, back, reach, lo, hi):
    """[(depth (M,), normal (M, 3))]: the crossings of the rays base + t·back with the surface of
    ``wall`` (at most two per ray), kept only inside the box [lo, hi]; depth NaN where none."""
    from solver.walls.distance import signed_distance
    ts = _analytic_hits(wall, base, back)
    if ts is None:
        ts = _traced_hits(wall, base, back, reach)
    out = []
    for t in ts:
        ok = np.isfinite(t)
        P = base + np.where(ok, t, 0.0)[:, None] * back
        ok &= np.all((P >= lo) & (P <= hi), axis=1)
        depth = np.where(ok, t, np.nan)
        normal = np.zeros_like(P)
        if ok.any():
            d, g = np.empty(int(ok.sum())), np.empty((int(ok.sum()), 3))
            signed_distance(wall, np.ascontiguousarray(P[ok]), d, g)
            normal[ok] = g
        out.append((depth, normal))
    return out


def _draw_walls(img, zbuf, walls, center, extent, right, up, back, scale, light):
    """Blend the walls' surfaces into ``img`` (H, W, 3), in front of the cell where their depth is
    greater than ``zbuf``'s (closer to the camera), back to front."""
    h, w = zbuf.shape
    b = _WALL_BLOCK                        # the walls are found on blocks of b × b pixels (smooth surfaces)
    hb, wb = -(-h // b), -(-w // b)
    px = (b * np.arange(wb) + 0.5 * b - w / 2) / scale
    py = -(b * np.arange(hb) + 0.5 * b - h / 2) / scale
    base = (center + px[None, :, None] * right + py[:, None, None] * up).reshape(-1, 3)
    reach = float(np.sqrt(3.0) * extent)
    lo, hi = center - extent, center + extent
    depths, shades = [], []
    for wall in walls:
        for depth, normal in _wall_hits(wall, base, back, reach, lo, hi):
            if np.isfinite(depth).any():
                depths.append(depth)
                shades.append(0.55 + 0.45 * np.abs(normal @ light))
    if not depths:
        return

    def full(a):                           # (hb·wb,) → (h·w,) by repeating each block
        return np.repeat(np.repeat(a.reshape(hb, wb), b, axis=0), b, axis=1)[:h, :w].reshape(-1)

    D = np.stack([full(d) for d in depths])                    # (k, H·W)
    S = np.stack([full(s) for s in shades])
    flat = img.reshape(-1, 3)
    ok_all = np.isfinite(D) & (D > zbuf.reshape(-1))           # in front of the cell
    order = np.argsort(np.where(ok_all, D, -np.inf), axis=0)   # farthest first
    cols = np.arange(D.shape[1])
    for rank in range(D.shape[0]):
        idx = order[rank]
        ok = ok_all[idx, cols]
        if not ok.any():
            continue
        shade = S[idx[ok], cols[ok]]
        flat[ok] = (1 - _WALL_ALPHA) * flat[ok] + _WALL_ALPHA * _WALL_COLOR * shade[:, None]


def render_cell(vertices, faces, tension, *, tension_range=(0.5, 1.5), target=None, start=None, path=None,
                centroid=None, radius=10.0, size=(256, 256), view=_VIEW, background=(1.0, 1.0, 1.0),
                walls=()) -> np.ndarray:
    """An (H, W, 3) uint8 image of the mesh coloured by ``tension``.

    ``target``, ``start`` (3,) and ``path`` (T, 3) are drawn when given; ``centroid`` defaults to
    the vertex mean.  The camera frames the cell (``radius``) together with the start and target.
    ``walls`` (solver wall objects, e.g. ``sim.walls``) are drawn translucent, clipped to the frame.
    """
    X = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    g = np.asarray(tension, dtype=np.float64)
    h, w = int(size[0]), int(size[1])
    right, up, back = _camera(view)
    c = X.mean(axis=0) if centroid is None else np.asarray(centroid, dtype=np.float64)
    pts = [c]
    if start is not None:
        pts.append(np.asarray(start, dtype=np.float64))
    if target is not None:
        pts.append(np.asarray(target, dtype=np.float64))
    pts = np.array(pts)
    center = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    extent = 0.5 * float(np.max(np.ptp(pts, axis=0))) + 1.5 * radius
    scale = 0.5 * min(h, w) / extent

    def project(Y):
        r = np.atleast_2d(Y) - center
        return np.stack([w / 2 + scale * (r @ right), h / 2 - scale * (r @ up)], axis=1), r @ back

    P, depth = project(X)
    e1 = X[F[:, 1]] - X[F[:, 0]]
    e2 = X[F[:, 2]] - X[F[:, 0]]
    n = np.cross(e1, e2)
    n /= np.linalg.norm(n, axis=1)[:, None]
    facing = n @ back
    light = back + 0.4 * up
    light /= np.linalg.norm(light)
    shade = np.where(facing > 0, 0.35 + 0.65 * np.clip(n @ light, 0.0, 1.0), 0.0)
    lo, hi = float(tension_range[0]), float(tension_range[1])
    value = np.clip((g - lo) / (hi - lo if hi > lo else 1.0), 0.0, 1.0)

    img = np.empty((h, w, 3))
    img[:] = background
    # a faint vertical gradient as a floor cue
    img *= (0.92 + 0.08 * np.linspace(1.0, 0.0, h))[:, None, None]
    zbuf = np.full((h, w), -np.inf)
    _rasterise(P, depth, shade, value, F, _LUT, img, zbuf)
    if walls:
        _draw_walls(img, zbuf, tuple(walls), center, extent, right, up, back, scale, light)

    def visible(q):
        p, z = project(np.asarray(q, dtype=np.float64))
        px, py = int(np.clip(p[0, 0], 0, w - 1)), int(np.clip(p[0, 1], 0, h - 1))
        return p[0], not zbuf[py, px] > z[0]

    # markers are drawn over the cell (the centroid path runs inside it): solid when in front,
    # a ring when the membrane hides them
    if path is not None and len(path) > 1:
        pp, _ = project(np.asarray(path, dtype=np.float64))
        _polyline(img, np.ascontiguousarray(pp), np.array([0.15, 0.15, 0.15]), max(0.8, scale * 0.1))
    for q, color, r in ((start, (0.45, 0.45, 0.45), max(2.0, scale * 0.4)),
                        (target, (0.1, 0.65, 0.2), max(3.0, scale * 0.8))):
        if q is None:
            continue
        p, shown = visible(q)
        if shown:
            _disc(img, p[0], p[1], r, color)
        else:
            _ring(img, p[0], p[1], r, max(1.0, 0.3 * r), color)
    cp, _ = project(c)
    _disc(img, cp[0, 0], cp[0, 1], max(1.5, scale * 0.25), (0.0, 0.0, 0.0))
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
