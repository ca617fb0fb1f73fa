"""Pictures of a flight: the camera view beside a top-down map, as one RGB frame.

On the map the flown path is red and, when given, the path the plan in force predicts is
cyan. `labelled` adds text lines under a frame (simulated time, the latency of the decision
in force, where the command comes from).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ciphernav.config import SimConfig
from ciphernav.sim.world import COLUMN, Obstacles

SCALE = 4  # camera pixels -> picture pixels
PX_PER_M = 8.0
MAP_BEHIND, MAP_AHEAD = 5.0, 25.0


def _colorize(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """Near is warm, far is dark blue."""
    u = 1.0 - np.clip(depth / max_depth, 0.0, 1.0)
    rgb = np.stack([u, 0.6 * u ** 2, 0.35 + 0.4 * (1 - u)], axis=-1)
    return (rgb * 255).astype(np.uint8)


def _dots(img: np.ndarray, path: np.ndarray, x0: float, color: tuple[int, int, int]) -> None:
    height, width = img.shape[:2]
    for p in path:
        c = int((p[0] - x0) * PX_PER_M)
        r = int(height / 2 - p[1] * PX_PER_M)
        if 0 <= c < width and 0 <= r < height:
            img[max(r - 1, 0): r + 2, max(c - 1, 0): c + 2] = color


def top_down_map(cfg: SimConfig, obs: Obstacles, trail: np.ndarray, height: int,
                 plan_path: np.ndarray | None = None) -> np.ndarray:
    """Top view around the drone: x to the right, +y up; standing boxes grey, hanging ones
    light, columns dark; the flown path red, the corridor walls white, the goal green."""
    x_now = trail[-1, 0]
    width = int((MAP_BEHIND + MAP_AHEAD) * PX_PER_M)
    img = np.full((height, width, 3), 30, np.uint8)
    xs = x_now - MAP_BEHIND + (np.arange(width) + 0.5) / PX_PER_M
    ys = (height / 2 - (np.arange(height) + 0.5)) / PX_PER_M
    gx, gy = np.meshgrid(xs, ys)
    w = cfg.corridor_half_width
    img[np.abs(gy) > w] = (90, 90, 90)
    near = (obs.x_max > xs[0]) & (obs.x_min < xs[-1])
    o = obs.subset(near)
    for k in range(len(o)):
        if o.kind[k] == COLUMN:
            mask = (gx - o.cx[k]) ** 2 + (gy - o.cy[k]) ** 2 <= o.rx[k] ** 2
            color = (70, 70, 200)
        else:
            mask = (np.abs(gx - o.cx[k]) <= o.rx[k]) & (np.abs(gy - o.cy[k]) <= o.ry[k])
            color = (200, 200, 200) if o.z0[k] > 0 else (140, 140, 140)
        img[mask] = color
    img[np.abs(gx - cfg.goal_distance) < 0.15] = (40, 200, 40)
    if plan_path is not None:
        _dots(img, plan_path, xs[0], (40, 220, 230))
    _dots(img, trail, xs[0], (230, 40, 40))
    return img


def render_view(
    cfg: SimConfig, obs: Obstacles, depth: np.ndarray, trail: np.ndarray,
    plan_path: np.ndarray | None = None,
) -> np.ndarray:
    """The current depth frame (enlarged, coloured) beside the top-down map."""
    cam = np.repeat(np.repeat(_colorize(depth, cfg.max_depth), SCALE, 0), SCALE, 1)
    top = top_down_map(cfg, obs, trail, cam.shape[0], plan_path)
    gap = np.zeros((cam.shape[0], 4, 3), np.uint8)
    return np.concatenate([cam, gap, top], axis=1)


LINE_PX = 14


def labelled(frame: np.ndarray, lines: Sequence[str]) -> np.ndarray:
    """`frame` with a dark band underneath holding `lines` of text."""
    band = Image.new("RGB", (frame.shape[1], LINE_PX * len(lines) + 6), (15, 15, 15))
    draw = ImageDraw.Draw(band)
    font = ImageFont.load_default()
    for i, text in enumerate(lines):
        draw.text((6, 3 + LINE_PX * i), text, fill=(235, 235, 235), font=font)
    return np.concatenate([np.asarray(frame, np.uint8), np.asarray(band)], axis=0)
