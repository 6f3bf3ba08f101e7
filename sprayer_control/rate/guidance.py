"""The guidance line: the planned path the vehicle follows (autosteer's), for the section
control's look-ahead.

ROS-free. A machine with autosteer drives a known path (the passes, the turns and the
headland legs of its plan); the strip each section will sweep a latency ahead lies on that
path, not on the arc of the turn rate read from the last two poses, which in a U-turn's
entry or exit reads the curvature of where the vehicle was, not of where it goes.
:class:`GuidancePath` projects the vehicle's pose onto the path and gives its poses ahead
at the current speed (:meth:`GuidancePath.future`, the ``future`` of
:meth:`~sprayer_control.rate.section_control.SectionControl.bad_fraction`); off the path
(further than the cross-track tolerance, or heading another way) it gives None and the
section control falls back to the arc.

Frame: x east, y north [m], heading from x counter-clockwise [rad] (REP 103).
"""

import math

import numpy as np

#: The cross-track distance within which the vehicle is taken to be on the path [m]: a
#: few times an RTK autosteer's error (a few cm), well under a section's width.
GUIDANCE_TOLERANCE_M = 0.5
#: The largest angle between the vehicle's heading and the path's there for the vehicle
#: to be on it [rad]: a pass crossed by the headland lap at a point row is not taken for
#: the lap (they cross at the row's angle, the continuity with the last projection
#: decides between what is left).
MAX_HEADING_ERROR_RAD = math.radians(45.0)
#: How far along the path either side of the last projection :meth:`GuidancePath.project`
#: searches first by default [m]: many section steps' travel (0.33 m at 12 km/h and
#: 0.1 s); the whole path is searched at the start, after a jump, off the path, and where
#: the path comes back near the window's ends (:meth:`GuidancePath.project`).
WINDOW_M = 10.0


class GuidancePath:
    """A path ``points_xy`` (shape (n, 2), n >= 2, in driving order) [m], driven along its
    polyline; ``tolerance_m``: the cross-track tolerance [m]; ``window_m``: how far along
    the path either side of the last projection :meth:`project` searches first [m]
    (``math.inf``: the whole path every time, the same answers).

    The heading along it is continuous: each chord's direction is the tangent at its
    middle (as on a circle drawn by chords), interpolated linearly in the distance along
    the path between the chords' middles; where a chord meets a longer one the ramp is
    kept to half the shorter one's length either side of the vertex (a long straight keeps
    its heading up to there).
    """

    def __init__(self, points_xy, tolerance_m=GUIDANCE_TOLERANCE_M, window_m=WINDOW_M):
        pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
        if len(pts) < 2:
            raise ValueError(f'a guidance path needs at least 2 points, got {len(pts)}')
        bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
        if bad.size:
            raise ValueError(f'a guidance path\'s points must be finite: point {bad[0]} is '
                             f'({pts[bad[0], 0]}, {pts[bad[0], 1]})')
        d = np.hypot(*np.diff(pts, axis=0).T)
        pts = pts[np.concatenate(([True], d > 1e-9))]
        if len(pts) < 2:
            raise ValueError('a guidance path needs at least 2 distinct points')
        self.tolerance_m, self.window_m = float(tolerance_m), float(window_m)
        seg = np.diff(pts, axis=0)
        length = np.hypot(seg[:, 0], seg[:, 1])
        self._xy, self._seg, self._len = pts, seg, length
        self._starts, self._len2 = pts[:-1], length ** 2     # each projection's chords
        self._s = np.concatenate(([0.0], np.cumsum(length)))
        self.length_m = float(self._s[-1])
        self._chord_heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        # Two knots a chord, a_i in from each end: a_i half the shortest of the chord and
        # its neighbours (on equal chords both knots at the middle).
        nb = np.minimum(length, np.minimum(np.concatenate(([np.inf], length[:-1])),
                                           np.concatenate((length[1:], [np.inf]))))
        a = nb / 2.0
        self._knot_s = np.column_stack((self._s[:-1] + a, self._s[1:] - a)).reshape(-1)
        self._knot_h = np.repeat(self._chord_heading, 2)
        self._last_s = None

    @property
    def points_xy(self):
        """The path's points, shape (n, 2) [m]."""
        return self._xy.copy()

    def poses(self, s_m):
        """(x, y, heading) arrays [m, m, rad] at the distances ``s_m`` along the path
        (array) [m], held at its ends (the plan's end is where the vehicle stops)."""
        s = np.clip(np.asarray(s_m, dtype=float), 0.0, self.length_m)
        i = np.clip(np.searchsorted(self._s, s, side='right') - 1, 0, len(self._len) - 1)
        f = (s - self._s[i]) / self._len[i]
        x = self._xy[i, 0] + f * self._seg[i, 0]
        y = self._xy[i, 1] + f * self._seg[i, 1]
        return x, y, np.interp(s, self._knot_s, self._knot_h)

    def project(self, x_m, y_m, heading_rad):
        """The distance along the path [m] of the vehicle at (x, y) [m] heading
        ``heading_rad``: its nearest point on a chord within the tolerance whose direction
        is within :data:`MAX_HEADING_ERROR_RAD` of the heading (of several, the one nearest
        the last projection along the path: where the path crosses itself the vehicle goes
        on along the piece it was on; with no last projection, at the start or after one
        off the path, the nearest to the vehicle, on a tie the first along the path); None
        when there is none (off the path).

        From a last projection the chords within ``window_m`` along the path of it are
        searched first; their answer is taken when it is the whole path's (nothing near
        the vehicle cut by the window's ends, and it nearer the last projection than any
        chord outside the window), else the whole path is searched."""
        p = np.array([x_m, y_m], dtype=float)
        n = len(self._len)
        lo, hi = 0, n
        if self._last_s is not None:
            # The chords within window_m and one more either side (the window's end chords
            # lie beyond window_m: a long pass's chord is its middle, not its end).
            lo = max(int(np.searchsorted(self._s, self._last_s - self.window_m,
                                         side='right')) - 2, 0)
            hi = min(int(np.searchsorted(self._s, self._last_s + self.window_m)) + 2, n)
        s = self._nearest(p, heading_rad, lo, hi)
        if s is None and (lo, hi) != (0, n):
            s = self._nearest(p, heading_rad, 0, n)
        self._last_s = s
        return s

    def _nearest(self, p, heading_rad, lo, hi):
        """:meth:`project`'s answer [m] for the position ``p`` (shape (2,)) [m] searched on
        the chords ``lo`` to ``hi`` - 1; None when there is none on them, or, on a part of
        the path, when it may not be the whole path's."""
        sl = slice(lo, hi)
        starts, seg = self._starts[sl], self._seg[sl]
        t = np.clip(np.einsum('ij,ij->i', p - starts, seg) / self._len2[sl], 0.0, 1.0)
        dist = np.hypot(*(p - (starts + t[:, None] * seg)).T)
        turn = np.abs(np.remainder(self._chord_heading[sl] - heading_rad + math.pi, math.tau)
                      - math.pi)
        ok = np.flatnonzero((dist <= self.tolerance_m) & (turn <= MAX_HEADING_ERROR_RAD))
        whole = lo == 0 and hi == len(self._len)
        if ok.size == 0 or (not whole and ((lo > 0 and ok[0] == 0)
                                           or (hi < len(self._len) and ok[-1] == hi - lo - 1))):
            # None near the vehicle, or a stretch of chords near it cut by the window.
            return None
        # Each stretch of consecutive chords near the vehicle is one pass of the path by
        # it: its nearest point (a chord's end within the tolerance is not a pass).
        runs = np.split(ok, np.flatnonzero(np.diff(ok) > 1) + 1)
        best = np.array([r[np.argmin(dist[r])] for r in runs])
        s = self._s[lo + best] + t[best] * self._len[lo + best]
        if self._last_s is None:
            return float(s[np.argmin(dist[best])])
        gap = np.abs(s - self._last_s)
        k = int(np.argmin(gap))
        # A chord outside the window is at least this far along the path from the last
        # projection.
        if not whole and not (gap[k] < min(self._last_s - self._s[lo] if lo > 0 else np.inf,
                                           self._s[hi] - self._last_s if hi < len(self._len)
                                           else np.inf)):
            return None
        return float(s[k])

    def future(self, x_m, y_m, heading_rad, speed_m_s):
        """The vehicle's poses ahead along the path from its projection at the speed
        ``speed_m_s`` [m/s], at its cross-track offset there (left > 0, kept along the
        path's normal: the autosteer's line followed parallel): a callable, times ahead
        [s] (array) -> (x, y, heading) arrays; None when the vehicle is off the path
        (:meth:`project`)."""
        s0 = self.project(x_m, y_m, heading_rad)
        if s0 is None:
            return None
        px, py, ph = self.poses(s0)
        offset = float((y_m - py) * math.cos(ph) - (x_m - px) * math.sin(ph))
        v = float(speed_m_s)

        def ahead(taus):
            x, y, h = self.poses(s0 + v * np.asarray(taus, dtype=float))
            return x - offset * np.sin(h), y + offset * np.cos(h), h
        return ahead
