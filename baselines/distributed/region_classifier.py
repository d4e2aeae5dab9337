"""Region recognition from the current RGB-D frame (the paper's Section III-C: "we use CNN to obtain
the current state RGB-D image as the input and generate an embedded vector", from which the regions
to travel are decided).

The recogniser is its own CNN (the local models' RGB and depth branches, Fig. 1, with a
classification head), trained on frames the oracle sees while it drives the *training* episodes of
every task (the full map's episodes cross every channel; the region tasks' cover each region's
interior). The epoch kept is the one with the best accuracy on frames of the full map's
*validation* episodes; the held-out split is never looked at. It depends on no region model, so
every distributed agent shares it and a retrained region model does not invalidate it.

    python -m factorynav.baselines.distributed.region_classifier collect --out runs/frames   # ~10 min
    python -m factorynav.baselines.distributed.region_classifier fit --frames runs/frames   # ~10 min
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from factorynav import shipped
from factorynav.baselines.lstm_ppo.model import (DEPTH_CNN_FEATURES, RGB_CNN_FEATURES, depth_cnn_layers,
                                                 rgb_cnn_layers, scale_frames)
from factorynav.tasks import episodes as ep
from factorynav.tasks import factory_plan as fp

REGIONS = tuple(r.index for r in fp.REGIONS)  # the factory plan's regions, in order
DEFAULT_CLASSIFIER = shipped.REGION_CLASSIFIER
FORMAT, VERSION = "factorynav-region-classifier", 2  # version 1 was an MLP on the region models' embeddings


def collect_frames(task: str, split: str, episodes: int, every: int) -> dict:
    """(rgb, depth, region, episode) of every `every`-th step while the oracle drives the first `episodes`."""
    from factorynav.baselines.oracle import OracleAgent
    from factorynav.benchmark.evaluate import privileged_state
    from factorynav.tasks import make_env

    env = make_env(task, split=split)
    agent = OracleAgent()
    rgb, depth, region, episode = [], [], [], []
    try:
        for i in range(min(episodes, len(env.unwrapped.episodes))):
            obs, _ = env.reset(seed=i, options={"episode_index": i})
            agent.reset(seed=i)
            for t in range(env.unwrapped.task.max_episode_steps):
                if t % every == 0:
                    x, y, _ = env.unwrapped.robot_pose[0].tolist()
                    rgb.append(obs["rgb"])
                    depth.append(obs["depth"].astype(np.float16))
                    region.append(fp.region_of(x, y) or 0)
                    episode.append(i)
                obs, _, term, trunc, _ = env.step(agent.act(obs, privileged_state(env.unwrapped)))
                if term or trunc:
                    break
    finally:
        env.close()
    return dict(rgb=np.stack(rgb), depth=np.stack(depth), region=np.asarray(region), episode=np.asarray(episode))


def frame_tensors(rgb, depth) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched uint8 RGB (B, 48, 64, 3) and depth in metres (B, 24, 32, 1) -> the nets' scaled inputs."""
    return scale_frames(torch.as_tensor(np.asarray(rgb)), torch.as_tensor(np.asarray(depth)))


class RegionClassifier(nn.Module):
    """RGB-D frame -> one logit per region: Fig. 1's CNN branches (its own weights) and a small head."""

    def __init__(self, hidden: int = 128, dropout: float = 0.2):
        super().__init__()
        self.hidden, self.dropout = hidden, dropout
        self.rgb = nn.Sequential(*rgb_cnn_layers())
        self.depth = nn.Sequential(*depth_cnn_layers())
        self.head = nn.Sequential(nn.Linear(RGB_CNN_FEATURES + DEPTH_CNN_FEATURES, hidden), nn.ReLU(),
                                  nn.Dropout(dropout), nn.Linear(hidden, len(REGIONS)))

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.rgb(rgb), self.depth(depth)], -1))

    def recognise(self, rgb, depth) -> np.ndarray:
        """Region index (1-based, the factory plan's) of each frame of a batch."""
        with torch.no_grad():
            return np.asarray(REGIONS)[self(*frame_tensors(rgb, depth)).argmax(-1).numpy()]


def accuracy_report(clf: RegionClassifier, frames: dict) -> dict:
    frames = {k: v[frames["region"] > 0] for k, v in frames.items()}  # doorway frames belong to no region
    pred = np.concatenate([clf.recognise(frames["rgb"][i:i + 1024], frames["depth"][i:i + 1024])
                           for i in range(0, len(frames["rgb"]), 1024)])
    y = frames["region"]
    return {"frames": int(len(y)), "accuracy": round(float((pred == y).mean()), 4),
            "per_region": {str(r): round(float((pred[y == r] == r).mean()), 4) for r in REGIONS if (y == r).any()}}


def fit(train: dict, validation: dict, epochs: int = 12, seed: int = 0, batch: int = 128, lr: float = 1e-3,
        log=print) -> tuple[RegionClassifier, dict]:
    """Cross-entropy with mirrored frames as augmentation (a mirrored room is the same region); keeps
    the epoch whose validation accuracy is best."""
    torch.manual_seed(seed)
    keep = train["region"] > 0  # frames outside every region (inside a doorway's wall line) teach nothing
    rgb, depth = frame_tensors(train["rgb"][keep], train["depth"][keep])
    labels = torch.as_tensor(train["region"][keep] - 1)
    clf = RegionClassifier()
    opt = torch.optim.Adam(clf.parameters(), lr=lr, weight_decay=1e-5)
    gen = torch.Generator().manual_seed(seed)
    best, best_state, history = -1.0, None, []
    for epoch in range(1, epochs + 1):
        t0 = time.time()
        clf.train()
        for idx in torch.randperm(len(labels), generator=gen).split(batch):
            r, d = rgb[idx], depth[idx]
            flip = torch.rand(len(idx), generator=gen) < 0.5
            r = torch.where(flip[:, None, None, None], r.flip(-1), r)
            d = torch.where(flip[:, None, None, None], d.flip(-1), d)
            loss = nn.functional.cross_entropy(clf(r, d), labels[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        clf.eval()
        val = accuracy_report(clf, validation)
        history.append({"epoch": epoch, "loss": round(loss.item(), 4), "validation_accuracy": val["accuracy"],
                        "seconds": round(time.time() - t0, 1)})
        log(json.dumps(history[-1]))
        if val["accuracy"] > best:
            best, best_state = val["accuracy"], {k: v.clone() for k, v in clf.state_dict().items()}
    clf.load_state_dict(best_state)
    clf.eval()
    report = {"train": accuracy_report(clf, train),
              "validation": accuracy_report(clf, validation), "history": history,
              "kept_epoch": max(history, key=lambda h: h["validation_accuracy"])["epoch"]}
    return clf, report


def save(clf: RegionClassifier, report: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": FORMAT, "version": VERSION, "model": clf.state_dict(),
                "hidden": clf.hidden, "dropout": clf.dropout, "report": report}, path)
    path.with_suffix(".json").write_text(json.dumps({"format": FORMAT, "version": VERSION, **report}, indent=1) + "\n")


def load(path: Path) -> RegionClassifier:
    from factorynav.baselines.safe_load import load_data

    ck = load_data(path, "region classifier")  # data, never code: a pickle with code in it is refused
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise ValueError(f"{path} is not a FactoryNav region classifier (format {FORMAT!r} expected)")
    if ck.get("version") != VERSION:
        raise ValueError(f"{path} is a version {ck.get('version')} region classifier; this code reads version "
                         f"{VERSION}: refit it with `python -m factorynav.baselines.distributed.region_classifier fit`")
    clf = RegionClassifier(ck["hidden"], ck["dropout"])
    try:
        clf.load_state_dict(ck["model"])
    except (RuntimeError, TypeError) as e:
        raise ValueError(f"{path}: the weights do not fit the region classifier ({str(e).splitlines()[0]})") from None
    return clf.eval()


def collect_plan(train_episodes: int, validation_episodes: int) -> dict[str, list[tuple[str, int, int]]]:
    """split -> (task, episodes, every) : every task's training episodes, the full map's validation ones."""
    train = [(ep.FULL_TASK_ID, train_episodes, 3)] + [(ep.task_id_for_region(r), train_episodes, 4) for r in REGIONS]
    return {"train": train, "validation": [(ep.FULL_TASK_ID, validation_episodes, 4)]}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="collect frames and fit the region classifier")
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect")
    c.add_argument("--out", default="runs/frames")
    c.add_argument("--train-episodes", type=int, default=100, help="per task (all five tasks' training split)")
    c.add_argument("--validation-episodes", type=int, default=100, help="of the full map's validation split")
    f = sub.add_parser("fit")
    f.add_argument("--frames", default="runs/frames")
    f.add_argument("--epochs", type=int, default=12)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--out", default=str(DEFAULT_CLASSIFIER))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.cmd == "collect":
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for split, jobs in collect_plan(args.train_episodes, args.validation_episodes).items():
            parts = [collect_frames(task, split, n, every) for task, n, every in jobs]
            frames = {k: np.concatenate([part[k] for part in parts]) for k in parts[0]}
            np.savez_compressed(out / f"{split}.npz", **frames)
            print(f"{split}: {len(frames['region'])} frames -> {out / f'{split}.npz'}", flush=True)
    else:
        frames = {k: dict(np.load(Path(args.frames) / f"{k}.npz")) for k in ("train", "validation")}
        clf, report = fit(frames["train"], frames["validation"], epochs=args.epochs, seed=args.seed)
        save(clf, report, Path(args.out))
        print(json.dumps({k: report[k] for k in ("train", "validation", "kept_epoch")}, indent=1))


if __name__ == "__main__":
    main()
