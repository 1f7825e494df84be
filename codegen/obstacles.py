"""Obstacle helpers of the DSL: circles, wall segments (rectangles or capsules).

Each helper adds a parameter block and one constraint set per obstacle, with a
bounding box (the generated code skips the set where the position is outside it)
and a violation measure in metres. Circles may move: ``circles(n, moving=True)``
predicts each centre at constant velocity over the horizon."""
from __future__ import annotations

import math
from typing import Tuple

import casadi as ca

from .errors import ProblemError

from .symbols import BBOX_MARGIN, ConstraintSet, Number, Stage, pos

#: default largest speed of a moving circle's centre, per axis (m/s): a solve refuses more
MAX_SPEED = 100.0


class ObstacleHelpers:
    """The obstacle methods of :class:`~codegen.problem.Problem`."""

    def circles(self, n: int, name: str = "circles", position: Tuple[int, int] = (0, 1),
                group: str = "obstacles", limit: Number = 1e4, backoff: Number = 0.0,
                moving: bool = False, max_speed: Number = MAX_SPEED) -> ca.SX:
        """n circular obstacles (cx, cy, r) as a parameter block, r including the safety distance.

        Adds ``[rb^2 - (px - cx)^2 - (py - cy)^2]+`` at the position of x_{k+1}, rb = r +
        backoff (r > 0); its violation is measured as penetration depth ``r - distance`` in
        metres, against r itself. A backoff > 0 plans a little outside the circle, so that a
        plant that drifts from the prediction by less than it stays outside (constraint
        tightening). Unused slot: r = 0 anywhere. Every solve refuses a centre coordinate
        outside [-limit, limit] or a radius outside [0, limit] (metres).

        ``moving=True``: each slot is (cx, cy, r, vx, vy), and at stage k (constraint on x_{k+1})
        the centre is ``(cx, cy) + (k + 1) Ts (vx, vy)``: the circle's position at the time of
        x_{k+1} if it keeps its velocity. One kernel serves every stage (the stage index is a
        run-time input); the bounding box covers the centre's whole path over the horizon,
        ``[cx + min(0, N Ts vx) - e, cx + max(0, N Ts vx) + e]`` (likewise in y, e = r +
        backoff), and the violation is measured against the moved centre too. Every solve also
        refuses a velocity component outside [-max_speed, max_speed] (m/s, default 100). Unused
        slot: r = 0 (any centre and velocity). Constant velocity is the common case; a predicted
        path of any shape is a stage parameter holding each stage's centre, with the constraint
        written by ``inequality_constraints``.
        """
        self._check_count("circles", n)
        self._check_position("circles", position)
        limit = self._check_limit("circles", limit)
        backoff = self._check_backoff("circles", backoff)
        if not isinstance(moving, bool):
            raise ProblemError(f"circles: moving must be True or False, got {moving!r}")
        if moving:
            speed = self._check_limit("circles", max_speed, "max_speed", "speed (m/s)")
            blk = self._add_block(name, 5 * n, "circles", pad=[0.0] * 5, item=5)
            blk.fields = ["cx", "cy", "r", "vx", "vy"]
            blk.moving = True  # type: ignore[attr-defined]
            self._set_bounds(blk, ([-limit, -limit, 0.0, -speed, -speed] * n,
                                   [limit, limit, limit, speed, speed] * n))
        else:
            blk = self._add_block(name, 3 * n, "circles", pad=[0.0, 0.0, 0.0], item=3)
            blk.fields = ["cx", "cy", "r"]
            self._set_bounds(blk, ([-limit, -limit, 0.0] * n, [limit] * (3 * n)))
        sym = blk.symbol
        ix, iy = position
        ts, horizon = self.ts, self.N * self.ts
        for c in range(n):
            cx, cy, r = (sym[blk.item * c + i] for i in range(3))
            ext = ca.fabs(r) + backoff + BBOX_MARGIN
            if moving:
                vx, vy = sym[5 * c + 3], sym[5 * c + 4]
                sx, sy = horizon * vx, horizon * vy  # the centre's displacement over the horizon
                box = ca.vertcat(cx + ca.fmin(0.0, sx) - ext, cx + ca.fmax(0.0, sx) + ext,
                                 cy + ca.fmin(0.0, sy) - ext, cy + ca.fmax(0.0, sy) + ext)
            else:
                vx = vy = None
                box = ca.vertcat(cx - ext, cx + ext, cy - ext, cy + ext)
            bbox = self.derived(f"{name}_{c}_bbox", box)
            rb = ca.if_else(r > 0, r + backoff, r) if backoff > 0 else r

            def centre(s: Stage, cx=cx, cy=cy, vx=vx, vy=vy) -> Tuple[ca.SX, ca.SX]:
                if vx is None:
                    return cx, cy
                tk = (s.k_symbol + 1.0) * ts  # time of x_{k+1}
                return cx + tk * vx, cy + tk * vy

            def build(s: Stage, centre=centre, r=rb) -> ca.SX:
                px, py = s.x_next[ix], s.x_next[iy]
                mx, my = centre(s)
                return r * r - (px - mx) ** 2 - (py - my) ** 2

            def depth(s: Stage, centre=centre, r=r) -> ca.SX:
                px, py = s.x_next[ix], s.x_next[iy]
                mx, my = centre(s)
                return r - ca.sqrt((px - mx) ** 2 + (py - my) ** 2)

            label = f"circles({name}, moving)[{c}]" if moving else f"circles({name})[{c}]"
            self._constraints.append(ConstraintSet(group, "ineq", build, label,
                                                   bbox=bbox, position=(ix, iy), measure=depth))
        return blk.symbol

    def segments(self, n: int, safety: Number, name: str = "segments",
                 position: Tuple[int, int] = (0, 1), group: str = "obstacles",
                 shape: str = "rectangle", limit: Number = 1e4, backoff: Number = 0.0) -> ca.SX:
        """n wall-like segments (x1, y1, x2, y2) as a parameter block, grown by ``safety``.

        ``shape="rectangle"`` (the paper's): the entry is the product of four
        line terms with unit tangent t and normal n, midpoint m, length L:
        ``[L/2 + d - a]+ [L/2 + d + a]+ [d - b]+ [d + b]+``, a = t.(p - m),
        b = n.(p - m), the same set for every slope. A zero-length segment
        gives a square of side 2d.

        ``shape="capsule"``: the points within d of the segment, as the
        inequality ``d^2 - dist(p, segment)^2 <= 0``; its squared penalty
        ``[d^2 - dist^2]+^2`` has a Lipschitz gradient everywhere. A
        zero-length segment gives a disc of radius d.

        Violation is measured as the depth inside the grown shape, in metres. ``backoff``
        grows the shape the solver plans with by that much more, while violations are still
        measured against the shape grown by ``safety`` (constraint tightening, as for circles).
        Unused slot: far away. Every solve refuses a coordinate outside
        [-limit, limit] (metres).
        """
        self._check_count("segments", n)
        self._check_position("segments", position)
        limit = self._check_limit("segments", limit)
        backoff = self._check_backoff("segments", backoff)
        if not isinstance(safety, (int, float)) or not math.isfinite(safety) or safety < 0:
            raise ProblemError(f"segments: safety must be a finite distance >= 0, got {safety!r}")
        if shape not in ("rectangle", "capsule"):
            raise ProblemError(f"segments: shape must be 'rectangle' or 'capsule', got {shape!r}")
        if shape == "capsule":
            return self._capsules(n, float(safety), name, position, group, limit, backoff)
        blk = self._add_block(name, 4 * n, "segments", pad=[1000.0, 1000.0, 1000.001, 1000.0], item=4)
        blk.fields = ["x1", "y1", "x2", "y2"]
        self._set_bounds(blk, ([-limit] * (4 * n), [limit] * (4 * n)))
        blk.safety = float(safety)  # type: ignore[attr-defined]
        if n == 0:
            return blk.symbol
        sym = blk.symbol
        ix, iy = position
        d = float(safety)

        # per segment, from the parameters once per solve: unit tangent, midpoint, L/2 + d
        geom = []
        for j in range(n):
            x1, y1, x2, y2 = (sym[4 * j + i] for i in range(4))
            dx, dy = x2 - x1, y2 - y1
            L = ca.sqrt(dx * dx + dy * dy)
            small = L < 1e-9
            Ls = ca.if_else(small, 1.0, L)
            geom += [ca.if_else(small, 1.0, dx / Ls), ca.if_else(small, 0.0, dy / Ls),
                     0.5 * (x1 + x2), 0.5 * (y1 + y2), 0.5 * L + d]
        gs = self.derived(f"{name}_geometry", ca.vertcat(*geom))

        for j in range(n):
            tx, ty, mx, my, half = (gs[5 * j + i] for i in range(5))
            # the rectangle's corners are m +- half t +- d n, n = (-ty, tx) (from the parameters)
            gtx, gty, gmx, gmy, ghalf = geom[5 * j:5 * j + 5]
            ex = ca.fabs(gtx) * (ghalf + backoff) + ca.fabs(gty) * (d + backoff) + BBOX_MARGIN
            ey = ca.fabs(gty) * (ghalf + backoff) + ca.fabs(gtx) * (d + backoff) + BBOX_MARGIN
            bbox = self.derived(f"{name}_{j}_bbox", ca.vertcat(gmx - ex, gmx + ex, gmy - ey, gmy + ey))

            def build(s: Stage, tx=tx, ty=ty, mx=mx, my=my, half=half) -> ca.SX:
                px, py = s.x_next[ix], s.x_next[iy]
                a = tx * (px - mx) + ty * (py - my)
                b = -ty * (px - mx) + tx * (py - my)
                hb, db = half + backoff, d + backoff
                return pos(hb - a) * pos(hb + a) * pos(db - b) * pos(db + b)

            def depth(s: Stage, tx=tx, ty=ty, mx=mx, my=my, half=half) -> ca.SX:
                px, py = s.x_next[ix], s.x_next[iy]
                a = tx * (px - mx) + ty * (py - my)
                b = -ty * (px - mx) + tx * (py - my)
                return ca.fmin(ca.fmin(half - a, half + a), ca.fmin(d - b, d + b))

            self._constraints.append(ConstraintSet(group, "ineq", build, f"segments({name})[{j}]",
                                                   bbox=bbox, position=(ix, iy), measure=depth))
        return blk.symbol

    def _capsules(self, n: int, d: float, name: str, position: Tuple[int, int], group: str,
                  limit: float, backoff: float = 0.0) -> ca.SX:
        blk = self._add_block(name, 4 * n, "segments", pad=[1000.0, 1000.0, 1000.001, 1000.0], item=4)
        blk.fields = ["x1", "y1", "x2", "y2"]
        self._set_bounds(blk, ([-limit] * (4 * n), [limit] * (4 * n)))
        blk.safety = d  # type: ignore[attr-defined]
        blk.shape = "capsule"  # type: ignore[attr-defined]
        if n == 0:
            return blk.symbol
        sym = blk.symbol
        ix, iy = position

        # per segment, from the parameters once per solve: 1 / L^2 (0 for a point)
        inv = []
        for j in range(n):
            x1, y1, x2, y2 = (sym[4 * j + i] for i in range(4))
            L2 = (x2 - x1) ** 2 + (y2 - y1) ** 2
            inv.append(ca.if_else(L2 < 1e-18, 0.0, 1.0 / ca.if_else(L2 < 1e-18, 1.0, L2)))
        invs = self.derived(f"{name}_inv_length2", ca.vertcat(*inv))

        for j in range(n):
            x1, y1, x2, y2 = (sym[4 * j + i] for i in range(4))
            m = d + backoff + BBOX_MARGIN
            bbox = self.derived(f"{name}_{j}_bbox", ca.vertcat(ca.fmin(x1, x2) - m, ca.fmax(x1, x2) + m,
                                                              ca.fmin(y1, y2) - m, ca.fmax(y1, y2) + m))

            def offset(s: Stage, x1=x1, y1=y1, x2=x2, y2=y2, inv=invs[j]) -> Tuple[ca.SX, ca.SX]:
                px, py = s.x_next[ix], s.x_next[iy]
                dx, dy = x2 - x1, y2 - y1
                t = ((px - x1) * dx + (py - y1) * dy) * inv
                t = pos(t) - pos(t - 1.0)  # clamp to [0, 1] without branches
                return px - (x1 + t * dx), py - (y1 + t * dy)

            def build(s: Stage, offset=offset) -> ca.SX:
                ex, ey = offset(s)
                return (d + backoff) ** 2 - ex * ex - ey * ey

            def depth(s: Stage, offset=offset) -> ca.SX:
                ex, ey = offset(s)
                return d - ca.sqrt(ex * ex + ey * ey)

            self._constraints.append(ConstraintSet(group, "ineq", build, f"segments({name}, capsule)[{j}]",
                                                   bbox=bbox, position=(ix, iy), measure=depth))
        return blk.symbol

    def _check_count(self, what: str, n: int) -> None:
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise ProblemError(f"{what}: the count must be an integer >= 0, got {n!r}")

    def _check_backoff(self, what: str, backoff: Number) -> float:
        if not isinstance(backoff, (int, float)) or isinstance(backoff, bool) or not math.isfinite(backoff) \
                or backoff < 0:
            raise ProblemError(f"{what}: backoff must be a finite distance >= 0, got {backoff!r}")
        return float(backoff)

    def _check_limit(self, what: str, limit: Number, field: str = "limit", unit: str = "distance") -> float:
        if not isinstance(limit, (int, float)) or isinstance(limit, bool) or not math.isfinite(limit) \
                or limit <= 0:
            raise ProblemError(f"{what}: {field} must be a finite {unit} > 0, got {limit!r}")
        return float(limit)

    def _check_position(self, what: str, position: Tuple[int, int]) -> None:
        if len(position) != 2 or any(not isinstance(i, int) or not (0 <= i < self.nx) for i in position):
            raise ProblemError(f"{what}: position must be two state indices in 0..{self.nx - 1}, got {position!r}")

