"""The depth-only hand centre's kernel, apart from :mod:`handsearch.camera`.

:mod:`handsearch.camera` is imported by the command line's ``--help``, which must not
load Numba; the kernel lives here and is imported when a centre is first asked for.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["near_center"]


@numba.njit(cache=True)
def near_center(depth, fx, fy, cx, cy, band, half, out):
    """:func:`~handsearch.camera.estimate_hand_center` in three passes, no point array.

    Pass 1 finds the nearest valid depth, pass 2 averages the points within ``band``
    of it, pass 3 the points inside the cube of half-side ``half`` around that mean
    (kept when the cube holds none). Returns False when no pixel is valid.
    """
    h, w = depth.shape
    zmin = np.inf
    for v in range(h):
        for u in range(w):
            d = np.float64(depth[v, u])
            if d > 0 and np.isfinite(d) and d < zmin:
                zmin = d
    if not np.isfinite(zmin):
        return False
    for stage in range(2):
        sx = sy = sz = 0.0
        n = 0
        cx0, cy0, cz0 = out[0], out[1], out[2]
        for v in range(h):
            for u in range(w):
                d = np.float64(depth[v, u])
                if not (d > 0 and np.isfinite(d)):
                    continue
                x = (u - cx) * d / fx
                y = (v - cy) * d / fy
                if stage == 0:
                    keep = d <= zmin + band
                else:
                    keep = abs(x - cx0) <= half and abs(y - cy0) <= half and abs(d - cz0) <= half
                if keep:
                    sx += x
                    sy += y
                    sz += d
                    n += 1
        if n > 0:
            out[0], out[1], out[2] = sx / n, sy / n, sz / n
    return True
