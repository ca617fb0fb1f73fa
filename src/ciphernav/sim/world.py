"""The obstacle field: analytic obstacles, seeded generation, collision tests and ray casting.

Coordinates: x forward along the corridor, y to the left, z up. The floor is z = 0 and the
ceiling z = `ceiling`; the corridor is |y| <= `corridor_half_width`.

Every obstacle is an axis-aligned prism with a vertical extent [z0, z1] and a footprint that is
either a disc (a column, radius r) or a rectangle (a box, half sizes hx, hy). Rendering uses the
camera's structure: it looks along +x with no pitch, so a ray through image column j and row i is
p + t (1, dy_j, dz_i), where t is the planar depth. The footprint is crossed on a t-interval that
depends on the column only, the vertical extent on one that depends on the row only, and the hit
depth is where both intervals overlap. That makes a frame O(K (W + H) + K W H) cheap operations for
K visible obstacles.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ciphernav.config import SimConfig

# Obstacles per 10 m of corridor at each difficulty.
DENSITY = {"easy": 1.2, "medium": 2.0, "hard": 3.0}
COLUMN, BOX = 0, 1


@dataclasses.dataclass
class Obstacles:
    """Arrays of obstacle parameters, sorted by their nearest x."""

    kind: np.ndarray  # (K,) COLUMN or BOX
    cx: np.ndarray
    cy: np.ndarray
    rx: np.ndarray  # radius (column) or half size along x (box)
    ry: np.ndarray  # radius (column) or half size along y (box)
    z0: np.ndarray
    z1: np.ndarray

    @property
    def x_min(self) -> np.ndarray:
        return self.cx - self.rx

    @property
    def x_max(self) -> np.ndarray:
        return self.cx + self.rx

    def __len__(self) -> int:
        return int(self.kind.shape[0])

    def subset(self, idx: np.ndarray | slice) -> Obstacles:
        return Obstacles(*(getattr(self, f.name)[idx] for f in dataclasses.fields(self)))


def generate(cfg: SimConfig, rng: np.random.Generator) -> Obstacles:
    """A random obstacle field: columns floor to ceiling, boxes standing or hanging."""
    length = cfg.goal_distance - cfg.obstacle_free_start
    n = int(rng.poisson(DENSITY[cfg.difficulty] * length / 10.0))
    w = cfg.corridor_half_width
    kind = (rng.random(n) < 0.5).astype(np.int64)
    cx = rng.uniform(cfg.obstacle_free_start, cfg.goal_distance - 1.0, n)
    cy = rng.uniform(-w, w, n)
    radius = rng.uniform(0.3, 0.8, n)
    hx = rng.uniform(0.4, 1.2, n)
    hy = rng.uniform(0.4, 1.5, n)
    rx = np.where(kind == COLUMN, radius, hx)
    ry = np.where(kind == COLUMN, radius, hy)
    height = rng.uniform(1.5, 0.8 * cfg.ceiling, n)
    hanging = rng.random(n) < 0.3
    z0 = np.where(kind == COLUMN, 0.0, np.where(hanging, cfg.ceiling - height, 0.0))
    z1 = np.where(kind == COLUMN, cfg.ceiling, np.where(hanging, cfg.ceiling, height))
    order = np.argsort(cx - rx)
    obs = Obstacles(kind, cx, cy, rx, ry, z0, z1)
    return obs.subset(order)


def clearance(obs: Obstacles, pos: np.ndarray, reach: float) -> float:
    """Distance from `pos` to the nearest obstacle surface, capped at `reach`."""
    x, y, z = (float(v) for v in pos)
    return float(clearances(obs, x, np.array([y]), np.array([z]), reach)[0])


def clearances(obs: Obstacles, x: float, y: np.ndarray, z: np.ndarray, reach: float
               ) -> np.ndarray:
    """`clearance` of many points (x, y[i], z[i]) that share one x."""
    near = (obs.x_min - reach <= x) & (x <= obs.x_max + reach)
    if not near.any():
        return np.full(np.shape(y), reach)
    o = obs.subset(near)
    yy, zz = np.asarray(y)[:, None], np.asarray(z)[:, None]
    dz = np.maximum(np.maximum(o.z0 - zz, zz - o.z1), 0.0)
    col_d = np.maximum(np.hypot(x - o.cx, yy - o.cy) - o.rx, 0.0)
    box_d = np.hypot(np.maximum(np.abs(x - o.cx) - o.rx, 0.0),
                     np.maximum(np.abs(yy - o.cy) - o.ry, 0.0))
    d = np.hypot(np.where(o.kind == COLUMN, col_d, box_d), dz)
    return np.minimum(d.min(axis=1), reach)


class DepthCamera:
    """A forward pinhole depth camera: `size` x `size` pixels, square field of view.

    Pixel (i, j) looks along (1, dy_j, dz_i) with dy_j = -tan(fov/2) (2 (j + 1/2) / size - 1) and
    dz_i = -tan(fov/2) (2 (i + 1/2) / size - 1); the value is the planar depth t of the first hit
    with an obstacle, the floor, the ceiling or a corridor wall, clipped to `max_depth`.
    """

    def __init__(self, cfg: SimConfig) -> None:
        half = np.tan(np.deg2rad(cfg.camera_fov_deg) / 2.0)
        s = cfg.frame_size
        grid = (2.0 * (np.arange(s) + 0.5) / s - 1.0) * half
        self.dy = -grid  # column j: image right is -y
        self.dz = -grid  # row i: image top is +z
        self.cfg = cfg

    def depth(self, obs: Obstacles, pos: np.ndarray) -> np.ndarray:
        """Planar depth image (size, size) in metres, float32."""
        cfg = self.cfg
        x, y, z = (float(v) for v in pos)
        far = cfg.max_depth
        with np.errstate(divide="ignore"):
            t_row = np.where(self.dz < 0, (0.0 - z) / self.dz, (cfg.ceiling - z) / self.dz)
            w = cfg.corridor_half_width
            t_col = np.where(self.dy > 0, (w - y) / self.dy, (-w - y) / self.dy)
        depth = np.minimum.outer(t_row, t_col)

        visible = (obs.x_max > x) & (obs.x_min < x + far)
        if visible.any():
            o = obs.subset(visible)
            depth = np.minimum(depth, self._obstacle_depth(o, x, y, z))
        return np.clip(depth, 0.0, far).astype(np.float32)

    def _obstacle_depth(self, o: Obstacles, x: float, y: float, z: float) -> np.ndarray:
        dy = self.dy[None, :]
        # Footprint entry/exit per (obstacle, column).
        ex = o.cx[:, None] - x
        ey = o.cy[:, None] - y
        # Column: |(t, t dy) - (ex, ey)| = r  ->  a t^2 - 2 b t + c = 0.
        a = 1.0 + dy * dy
        b = ex + dy * ey
        c = ex * ex + ey * ey - o.rx[:, None] ** 2
        disc = b * b - a * c
        root = np.sqrt(np.maximum(disc, 0.0))
        col_in = np.where(disc >= 0, (b - root) / a, np.inf)
        col_out = np.where(disc >= 0, (b + root) / a, -np.inf)
        # Box: slab test; dy is never 0 at pixel centres.
        tx0, tx1 = ex - o.rx[:, None], ex + o.rx[:, None]
        ty_a = (ey - o.ry[:, None]) / dy
        ty_b = (ey + o.ry[:, None]) / dy
        box_in = np.maximum(tx0, np.minimum(ty_a, ty_b))
        box_out = np.minimum(tx1, np.maximum(ty_a, ty_b))
        is_col = (o.kind == COLUMN)[:, None]
        h_in = np.where(is_col, col_in, box_in)
        h_out = np.where(is_col, col_out, box_out)
        # Vertical extent entry/exit per (obstacle, row).
        dz = self.dz[None, :]
        tz_a = (o.z0[:, None] - z) / dz
        tz_b = (o.z1[:, None] - z) / dz
        v_in = np.minimum(tz_a, tz_b)
        v_out = np.maximum(tz_a, tz_b)
        t_in = np.maximum(np.maximum(h_in[:, None, :], v_in[:, :, None]), 0.0)
        t_out = np.minimum(h_out[:, None, :], v_out[:, :, None])
        hit = np.where(t_in <= t_out, t_in, np.inf)
        return hit.min(axis=0)
