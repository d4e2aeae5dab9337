"""Episode videos: first-person RGB and depth beside a top-down map with the path so far (MP4)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from factorynav.tasks.map_render import depth_to_rgb, map_image
from factorynav.tasks.nav_env import DEPTH_RANGE_M

MAP_PX_PER_M = 8


@lru_cache(maxsize=2)
def _base_map(occupancy) -> np.ndarray:
    """(H, W, 3) uint8 top-down map, row 0 at the top (north), at MAP_PX_PER_M."""
    img = (map_image(occupancy) * 255).astype(np.uint8)[::-1]  # y up
    scale = MAP_PX_PER_M * occupancy.grid.resolution
    h, w = img.shape[:2]
    rows = (np.arange(int(h * scale)) / scale).astype(int)
    cols = (np.arange(int(w * scale)) / scale).astype(int)
    return img[rows][:, cols]


def _to_px(occupancy, x, y, shape):
    ox, oy = occupancy.grid.origin
    c = int((x - ox) * MAP_PX_PER_M)
    r = shape[0] - 1 - int((y - oy) * MAP_PX_PER_M)
    return r, c


def _dot(img, r, c, color, radius=2):
    h, w = img.shape[:2]
    img[max(0, r - radius):min(h, r + radius + 1), max(0, c - radius):min(w, c + radius + 1)] = color


def _line(img, a, b, color):
    n = max(abs(b[0] - a[0]), abs(b[1] - a[1]), 1)
    rr = np.linspace(a[0], b[0], n + 1).round().astype(int)
    cc = np.linspace(a[1], b[1], n + 1).round().astype(int)
    ok = (rr >= 0) & (rr < img.shape[0]) & (cc >= 0) & (cc < img.shape[1])
    img[rr[ok], cc[ok]] = color
    img[np.clip(rr[ok] + 1, 0, img.shape[0] - 1), cc[ok]] = color


class EpisodeVideo:
    """Collects frames of one episode and writes `<folder>/<episode_id>.mp4` when it ends."""

    def __init__(self, folder: Path, base_env, fps: int = 10, marks: list | None = None):
        self.folder = Path(folder)
        self.env = base_env
        self.fps = fps
        self.frames: list[np.ndarray] = []

    def start(self, obs, info, episode):
        self.episode = episode
        self.base = _base_map(self.env.occupancy).copy()
        occ = self.env.occupancy
        tx, ty = episode["target"]
        color = (30, 215, 30) if self.env.split == "train" else (245, 217, 10)
        _dot(self.base, *_to_px(occ, tx, ty, self.base.shape), color, radius=4)
        sx, sy = episode["start"][:2]
        _dot(self.base, *_to_px(occ, sx, sy, self.base.shape), (0, 0, 0), radius=4)
        self.last_px = _to_px(occ, sx, sy, self.base.shape)
        self.add(obs, info)

    def add(self, obs, info):
        occ = self.env.occupancy
        x, y, _ = self.env.robot_pose[0].tolist()
        px = _to_px(occ, x, y, self.base.shape)
        _line(self.base, self.last_px, px, (200, 30, 30))
        self.last_px = px
        top = self.base.copy()
        _dot(top, *px, (20, 20, 200), radius=3)
        scale = 4
        rgb = np.repeat(np.repeat(obs["rgb"], scale, 0), scale, 1)
        dep = depth_to_rgb(obs["depth"], DEPTH_RANGE_M)
        dep = np.repeat(np.repeat(dep, 2 * scale, 0), 2 * scale, 1)
        left = np.concatenate([rgb, dep], 0)
        h = max(left.shape[0], top.shape[0])
        pad = lambda im: np.pad(im, ((0, h - im.shape[0]), (0, 0), (0, 0)), constant_values=255)  # noqa: E731
        frame = np.concatenate([pad(left), np.full((h, 4, 3), 255, np.uint8), pad(top)], 1)
        # even sizes for the H.264 encoder
        self.frames.append(frame[: frame.shape[0] // 2 * 2, : frame.shape[1] // 2 * 2])

    def finish(self, record: dict) -> Path:
        import imageio.v2 as imageio

        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"{record['episode_id']}.mp4"
        with imageio.get_writer(path, fps=self.fps, codec="libx264", quality=7, macro_block_size=1) as w:
            for f in self.frames:
                w.append_data(f)
        self.frames = []
        return path
