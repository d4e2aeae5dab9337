"""Pictures of the world: the top-down map (like the paper's Fig. 4) and first-person frames."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from factorynav.tasks import episodes as episode_data  # noqa: E402
from factorynav.tasks import factory_plan as fp  # noqa: E402
from factorynav.tasks import props as prop_lib  # noqa: E402
from factorynav.tasks.occupancy import occupancy_for  # noqa: E402

START_STYLE = dict(marker="o", s=46, facecolor="black", edgecolor="white", linewidths=0.8, zorder=5)
TRAIN_STYLE = dict(marker="s", s=30, facecolor="#1fd61f", edgecolor="black", linewidths=0.5, zorder=6)
HELDOUT_STYLE = dict(marker="s", s=30, facecolor="#f5d90a", edgecolor="black", linewidths=0.5, zorder=6)
VALIDATION_STYLE = dict(marker="D", s=22, facecolor="#3373f2", edgecolor="black", linewidths=0.5, zorder=6)


def map_image(occupancy) -> np.ndarray:
    """(H, W, 3) floats in [0, 1]: pale region floors, dark obstacles; row 0 is the grid's y origin."""
    img = np.ones((*occupancy.grid.shape, 3))
    for r in occupancy.plan.regions:
        img[occupancy.region_ids == r.index] = prop_lib.FLOOR_COLORS[r.theme][:3]
    img = 0.45 + 0.55 * img  # pale floors so the markers stand out
    img[occupancy.blocked] = (0.25, 0.25, 0.27)
    return img


def draw_map(ax=None, plan_seed: int = 0, episodes_path=episode_data.DEFAULT_EPISODES_PATH,
             show_targets: bool = True, title: str | None = "FactoryNav: the factory (cf. paper Fig. 4)"):
    """Draw the factory top-down on a matplotlib axis and return the axis."""
    occ = occupancy_for(plan_seed)
    plan = occ.plan
    if ax is None:
        _, ax = plt.subplots(figsize=(9, 9))
    img = map_image(occ)
    x0, y0 = occ.grid.origin
    h, w = occ.grid.shape
    ext = (x0, x0 + w * occ.grid.resolution, y0, y0 + h * occ.grid.resolution)
    ax.imshow(img, origin="lower", extent=ext, interpolation="nearest")
    for r in plan.regions:
        cx, cy = r.center
        ax.text(cx, r.bounds[3] - 1.2, f"region {r.index}: {r.name}", ha="center", va="top", fontsize=10,
                weight="bold", color="black", bbox=dict(facecolor="white", alpha=0.75, edgecolor="none"))
    for c in plan.channels:
        cx, cy = c.center
        ax.add_patch(plt.Circle((cx, cy), fp.CHANNEL_WIDTH / 2, fill=False, color="#d62728", lw=2, zorder=4))
        ax.text(cx + 1.0, cy + 1.0, f"channel {c.regions[0]}-{c.regions[1]}", color="#d62728", fontsize=8,
                weight="bold", zorder=4)
    if show_targets:
        payload = episode_data.load(episodes_path)
        starts = np.array([s[:2] for v in payload["starts"].values() for s in v])
        ax.scatter(starts[:, 0], starts[:, 1], label="start positions", **START_STYLE)
        for split, style, label in (("train", TRAIN_STYLE, "training targets"),
                                    ("validation", VALIDATION_STYLE, "validation targets"),
                                    ("heldout", HELDOUT_STYLE, "held-out targets")):
            pts = np.array([t["xy"] for v in payload["targets"].values() for t in v[split]])
            ax.scatter(pts[:, 0], pts[:, 1], label=label, **style)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.05), ncol=4, fontsize=9, frameon=False)
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title)
    return ax


def save_map(path: str | Path, plan_seed: int = 0, **kw) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(9, 9.6))
    draw_map(ax, plan_seed=plan_seed, **kw)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def depth_to_rgb(depth: np.ndarray, max_range: float) -> np.ndarray:
    """(H, W, 1) metres -> (H, W, 3) uint8, near = bright."""
    d = np.clip(depth[..., 0] / max_range, 0, 1)
    g = (255 * (1 - d)).astype(np.uint8)
    return np.stack([g, g, g], -1)


def first_person_panel(obs: dict, max_range: float, scale: int = 4) -> np.ndarray:
    """RGB beside depth (depth upsampled to the RGB size), each pixel scaled up `scale` times."""
    rgb = obs["rgb"]
    dep = depth_to_rgb(obs["depth"], max_range)
    fy, fx = rgb.shape[0] // dep.shape[0], rgb.shape[1] // dep.shape[1]
    dep = np.repeat(np.repeat(dep, fy, 0), fx, 1)
    panel = np.concatenate([rgb, np.full((rgb.shape[0], 2, 3), 255, np.uint8), dep], 1)
    return np.repeat(np.repeat(panel, scale, 0), scale, 1)


def save_episode_strip(task_id: str, split: str, out: str | Path, episode_index: int = 0, frames: int = 8,
                       seed: int = 0, policy=None, every: int = 5) -> Path:
    """Save RGB | depth panels of one episode, one every `every` steps, as a vertical strip.

    `policy(obs, env) -> action` drives the robot (the CLI passes the oracle); by default the
    robot turns on the spot, which shows the scene around the start.
    """
    import imageio.v3 as iio

    from factorynav.tasks import make_env
    from factorynav.tasks.nav_env import DEPTH_RANGE_M

    env = make_env(task_id, split=split)
    try:
        obs, _ = env.reset(seed=seed, options={"episode_index": episode_index})
        rows = [first_person_panel(obs, DEPTH_RANGE_M)]
        done = False
        while len(rows) < frames and not done:
            for _ in range(every):
                action = policy(obs, env) if policy else np.array([0.0, 1.0], np.float32)
                obs, _, term, trunc, _ = env.step(action)
                done = term or trunc
                if done:
                    break
            rows.append(first_person_panel(obs, DEPTH_RANGE_M))
        gap = lambda r: np.full((6, r.shape[1], 3), 255, np.uint8)  # noqa: E731
        strip = np.concatenate([x for r in rows for x in (r, gap(r))][:-1], 0)
    finally:
        env.close()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(out, strip)
    return out
