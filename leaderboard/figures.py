"""Figures made from logs and episodes: training curves (the paper's Fig. 5 and 6) and a route (Fig. 7)."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from factorynav.leaderboard.training_checks import CHECK_KEYS  # noqa: E402

CHECK_LABELS = {"validation": "validation targets", "heldout": "held-out targets"}


def read_training_log(model_dir: Path) -> dict:
    """Per-episode history and training-time checks of a shipped model's folder (episodes.jsonl and
    meta.json) or of a training run folder (its last.pt), for curves of a run still going."""
    model_dir = Path(model_dir)
    if not (model_dir / "episodes.jsonl").is_file() and (model_dir / "last.pt").is_file():
        from factorynav.baselines.lstm_ppo.train import checkpoint_state, load_checkpoint

        state = checkpoint_state(load_checkpoint(model_dir / "last.pt"))
        return {"episodes": state["history"], "evals": state["evals"], "meta": {}, "check_split": "validation"}
    if not (model_dir / "meta.json").is_file():
        raise FileNotFoundError(f"{model_dir} is neither a shipped model folder (meta.json, episodes.jsonl) "
                                "nor a training run folder (last.pt)")
    episodes = [json.loads(x) for x in (model_dir / "episodes.jsonl").read_text().splitlines() if x.strip()]
    meta = json.loads((model_dir / "meta.json").read_text())
    # models trained before the validation split (world v1) were checked on the first 20 held-out episodes
    return {"episodes": episodes, "evals": meta.get("evaluations", []), "meta": meta,
            "check_split": meta.get("check_split", "heldout")}


def _running(values, window: int = 100) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    c = np.cumsum(np.insert(v, 0, 0.0))
    n = np.minimum(np.arange(1, len(v) + 1), window)
    return (c[1:] - c[np.maximum(np.arange(1, len(v) + 1) - window, 0)]) / n


def training_curves(logs: dict[str, dict], out_dir: Path) -> list[Path]:
    """Fig. 5: success of the last 100 training episodes vs held-out success; Fig. 6: episode reward."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n = len(logs)
    fig5, ax5 = plt.subplots(1, n, figsize=(4 * n, 3.4), squeeze=False)
    fig6, ax6 = plt.subplots(1, n, figsize=(4 * n, 3.4), squeeze=False)
    for k, (name, log) in enumerate(logs.items()):
        steps = [e["step"] for e in log["episodes"]]
        a = ax5[0, k]
        a.plot(steps, _running([e["success"] for e in log["episodes"]]), label="training episodes (last 100)")
        if log["evals"]:
            a.plot([e["env_steps"] for e in log["evals"]],
                   [next(e[k] for k in CHECK_KEYS if k in e) for e in log["evals"]], "o-",
                   label=f"{CHECK_LABELS[log.get('check_split', 'heldout')]} (greedy checks)")
        a.set(title=name, xlabel="env steps", ylim=(-0.02, 1.02))
        a.grid(alpha=0.3)
        b = ax6[0, k]
        b.plot(steps, [e["ret"] for e in log["episodes"]], ".", alpha=0.15, ms=2)
        b.plot(steps, _running([e["ret"] for e in log["episodes"]]), label="mean of last 100")
        b.set(title=name, xlabel="env steps")
        b.grid(alpha=0.3)
    ax5[0, 0].set_ylabel("success rate")
    for a in ax5[0]:
        a.legend(fontsize=7, loc="upper left")
    ax6[0, 0].set_ylabel("episode reward (eq. 2)")
    ax6[0, 0].legend(fontsize=7)
    fig5.suptitle("Success on training targets vs new targets during training (cf. paper Fig. 5)")
    fig6.suptitle("Episode reward during training (cf. paper Fig. 6)")
    paths = [out_dir / "training_success.png", out_dir / "training_reward.png"]
    for fig, p in zip((fig5, fig6), paths):
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
    return paths


def route_picture(path_xy, events: list[dict], episode: dict, out: Path, title: str) -> Path:
    """The robot's path on the top-down map with its start, target and hand-over points (cf. Fig. 7)."""
    from factorynav.tasks.map_render import draw_map

    fig, ax = plt.subplots(figsize=(9, 9))
    draw_map(ax, show_targets=False, title=title)
    xy = np.asarray(path_xy)
    geo = np.asarray(episode["shortest_path"])
    ax.plot(geo[:, 0], geo[:, 1], "--", color="grey", lw=1, label="shortest path")
    ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:blue", lw=2, label="robot")
    ax.plot(*episode["start"][:2], "o", color="tab:green", ms=9, label="start")
    ax.plot(*episode["target"], "*", color="tab:red", ms=14, label="target")
    for e in events:
        if e["kind"] in ("handover", "replan"):
            x, y = e["pose"][:2]
            ax.plot(x, y, "D", color="orange" if e["kind"] == "handover" else "purple", ms=9)
            ax.annotate(f"{e['kind']} R{e.get('from_region')}→R{e['region']}", (x, y), xytext=(6, 6),
                        textcoords="offset points", fontsize=8, weight="bold")
    ax.legend(loc="lower right", fontsize=8)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
