"""Reference path: a densely sampled polyline with arc length, heading and curvature, and a fast projection.

`project` walks from the previous index (the car moves forward along the path), so it costs a few
comparisons per call instead of a search over the whole path; that keeps the 100 Hz loop cheap.
"""

from __future__ import annotations

import math

import numpy as np


class ReferencePath:
    """Polyline x(s), y(s); signed lateral error is positive to the left of the path (Frenet)."""

    def __init__(self, x, y) -> None:
        xs = np.asarray(x, dtype=float)
        ys = np.asarray(y, dtype=float)
        if xs.ndim != 1 or xs.shape != ys.shape or xs.size < 2:
            raise ValueError("path needs two 1-D arrays of equal length >= 2")
        seg = np.hypot(np.diff(xs), np.diff(ys))
        keep = np.concatenate([[True], seg > 1e-9])
        xs, ys = xs[keep], ys[keep]
        seg = np.hypot(np.diff(xs), np.diff(ys))
        self.x = xs
        self.y = ys
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.heading = np.unwrap(np.arctan2(np.gradient(ys), np.gradient(xs)))
        ds = np.gradient(self.s)
        self.curvature = np.gradient(self.heading) / np.where(ds > 0, ds, 1.0)
        # plain lists for the per-step code (indexing numpy scalars is ~10x slower)
        self._x = xs.tolist()
        self._y = ys.tolist()
        self._s = self.s.tolist()
        self._heading = self.heading.tolist()
        self._curvature = self.curvature.tolist()
        self._n = len(self._x)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def xy(self) -> np.ndarray:
        return np.column_stack([self.x, self.y])

    def project(self, px: float, py: float, hint: int = 0) -> tuple[int, float, float]:
        """(index of the segment start, arc length s, signed lateral error) of the point's projection."""
        n = self._n
        xs, ys = self._x, self._y
        i = min(max(hint, 0), n - 1)
        dx, dy = xs[i] - px, ys[i] - py
        d = dx * dx + dy * dy            # squared distances inline: this walk runs every plant step
        while i + 1 < n:
            dx, dy = xs[i + 1] - px, ys[i + 1] - py
            d_next = dx * dx + dy * dy
            if d_next > d:
                break
            i, d = i + 1, d_next
        while i > 0:
            dx, dy = xs[i - 1] - px, ys[i - 1] - py
            d_prev = dx * dx + dy * dy
            if d_prev >= d:
                break
            i, d = i - 1, d_prev
        best = (math.inf, 0, 0.0, 0.0)
        for j in (i - 1, i):
            if j < 0 or j + 1 >= n:
                continue
            x0, y0 = self._x[j], self._y[j]
            ex, ey = self._x[j + 1] - x0, self._y[j + 1] - y0
            length2 = ex * ex + ey * ey
            t = ((px - x0) * ex + (py - y0) * ey) / length2
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            qx, qy = x0 + t * ex, y0 + t * ey
            dist2 = (px - qx) ** 2 + (py - qy) ** 2
            if dist2 < best[0]:
                cross = ex * (py - y0) - ey * (px - x0)
                sign = 1.0 if cross >= 0 else -1.0
                best = (dist2, j, self._s[j] + t * math.sqrt(length2), sign * math.sqrt(dist2))
        if best[0] == math.inf:  # a path of one segment handled above; n >= 2 guarantees a segment
            return 0, 0.0, 0.0
        return best[1], best[2], best[3]

    def heading_error(self, index: int, yaw: float) -> float:
        """Vehicle yaw minus the path heading at segment `index`, wrapped to (−π, π]."""
        d = yaw - self._heading[min(max(index, 0), self._n - 1)]
        return math.atan2(math.sin(d), math.cos(d))

    def curvature_at(self, index: int) -> float:
        """Path curvature (1/m, + = left) at segment `index`."""
        return self._curvature[min(max(index, 0), self._n - 1)]

    def lookahead_point(self, px: float, py: float, index: int, distance: float) -> tuple[float, float]:
        """First path point ahead of `index` at least `distance` from (px, py); the end point if none."""
        d2 = distance * distance
        xs, ys = self._x, self._y
        for j in range(index, self._n):
            dx, dy = xs[j] - px, ys[j] - py
            if dx * dx + dy * dy >= d2:
                return xs[j], ys[j]
        # beyond the end: extend the last segment straight on
        ex = self._x[-1] - self._x[-2]
        ey = self._y[-1] - self._y[-2]
        norm = math.hypot(ex, ey)
        return self._x[-1] + ex / norm * distance, self._y[-1] + ey / norm * distance

    def lateral_errors(self, xs, ys) -> np.ndarray:
        """Signed lateral error for a whole trajectory (walking the hint along it)."""
        out = np.empty(len(xs))
        hint = 0
        for k, (px, py) in enumerate(zip(xs, ys, strict=True)):
            hint, _, err = self.project(float(px), float(py), hint)
            out[k] = err
        return out
