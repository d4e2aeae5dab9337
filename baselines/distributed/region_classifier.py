"""Region recognition from the local models' RGB-D embedding (the paper's Section III-C).

Each frame is embedded by the CNNs of all four region models (frozen; their RGB and depth
embeddings concatenated) and a small MLP says which region the robot is in. It is fitted on frames
collected by driving the training episodes of the full-map task (the oracle drives, so the frames
cover every region and every channel) and scored per region on frames of held-out episodes.

    python -m factorynav.baselines.distributed.region_classifier collect --out runs/frames
    python -m factorynav.baselines.distributed.region_classifier fit --frames runs/frames \\
        --out baselines/distributed/models/region_classifier.pt
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from factorynav.baselines.lstm_ppo.model import LocalRegionNet, preprocess
from factorynav.tasks import factory_plan as fp

REGIONS = tuple(r.index for r in fp.REGIONS)  # the factory plan's regions, in order


def collect_frames(split: str, episodes: int, every: int = 4, task: str = "FactoryNav-Full-v0") -> dict:
    """(rgb, depth, region) of every `every`-th step while the oracle drives the first `episodes`."""
    from factorynav.baselines.oracle import OracleAgent
    from factorynav.benchmark.evaluate import privileged_state
    from factorynav.tasks import factory_plan as fp
    from factorynav.tasks import make_env

    env = make_env(task, split=split)
    agent = OracleAgent()
    rgb, depth, region, episode = [], [], [], []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=i, options={"episode_index": i})
            agent.reset(seed=i)
            for t in range(env.unwrapped.task.max_episode_steps):
                if t % every == 0:
                    x, y, _ = env.unwrapped.robot_pose[0].tolist()
                    rgb.append(obs["rgb"])
                    depth.append(obs["depth"])
                    region.append(fp.region_of(x, y) or 0)
                    episode.append(i)
                obs, _, term, trunc, _ = env.step(agent.act(obs, privileged_state(env.unwrapped)))
                if term or trunc:
                    break
    finally:
        env.close()
    return dict(rgb=np.stack(rgb), depth=np.stack(depth), region=np.asarray(region), episode=np.asarray(episode))


class RegionClassifier(nn.Module):
    def __init__(self, embed_dim: int, hidden: int = 64):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(embed_dim, hidden), nn.ReLU(), nn.Linear(hidden, len(REGIONS)))

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.mlp(feat)


def frame_embedding(nets: dict[int, LocalRegionNet], rgb, depth) -> torch.Tensor:
    """(B, E) features: every region model's RGB and depth CNN embeddings, side by side."""
    n = len(rgb)
    x = preprocess({"rgb": rgb, "depth": depth, "target": np.zeros((n, 2), np.float32),
                    "prev_velocity": np.zeros((n, 2), np.float32), "prev_reward": np.zeros((n, 1), np.float32)})
    with torch.no_grad():
        return torch.cat([torch.cat([nets[r].rgb(x["rgb"]), nets[r].depth(x["depth"])], -1) for r in REGIONS], -1)


def model_fingerprint(nets: dict[int, LocalRegionNet]) -> str:
    h = hashlib.sha256()
    for r in REGIONS:
        for v in nets[r].state_dict().values():
            h.update(v.numpy().tobytes())
    return h.hexdigest()[:16]


def fit(nets, train: dict, test: dict, epochs: int = 40, seed: int = 0) -> tuple[RegionClassifier, dict]:
    torch.manual_seed(seed)
    feats = {k: torch.cat([frame_embedding(nets, d["rgb"][i:i + 512], d["depth"][i:i + 512])
                           for i in range(0, len(d["rgb"]), 512)]) for k, d in (("train", train), ("test", test))}
    labels = {k: torch.as_tensor(d["region"] - 1) for k, d in (("train", train), ("test", test))}
    keep = {k: labels[k] >= 0 for k in labels}  # frames outside every region (none expected) are dropped
    xf, yf = feats["train"][keep["train"]], labels["train"][keep["train"]]
    mu, sd = xf.mean(0), xf.std(0) + 1e-6
    clf = RegionClassifier(xf.shape[1])
    clf.register_buffer("mu", mu)
    clf.register_buffer("sd", sd)
    opt = torch.optim.Adam(clf.parameters(), lr=1e-3, weight_decay=1e-4)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        for idx in torch.randperm(len(xf), generator=gen).split(256):
            loss = nn.functional.cross_entropy(clf((xf[idx] - mu) / sd), yf[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    report = {}
    for k in ("train", "test"):
        with torch.no_grad():
            pred = clf((feats[k][keep[k]] - mu) / sd).argmax(-1)
        y = labels[k][keep[k]]
        report[k] = {"frames": int(len(y)), "accuracy": round(float((pred == y).float().mean()), 4),
                     "per_region": {str(r): round(float((pred[y == r - 1] == r - 1).float().mean()), 4)
                                    for r in REGIONS if (y == r - 1).any()}}
    return clf, report


def save(clf: RegionClassifier, nets, report: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": clf.state_dict(), "embed_dim": clf.mlp[0].in_features, "hidden": clf.mlp[0].out_features,
                "fingerprint": model_fingerprint(nets), "report": report}, path)
    path.with_suffix(".json").write_text(json.dumps({"fingerprint": model_fingerprint(nets), **report}, indent=1) + "\n")


def load(path: Path, nets) -> RegionClassifier:
    from factorynav.baselines.safe_load import load_data

    ck = load_data(path, "region classifier")  # data, never code: a pickle with code in it is refused
    if not isinstance(ck, dict) or not {"model", "fingerprint", "embed_dim", "hidden"} <= set(ck):
        raise ValueError(f"{path} is not a FactoryNav region classifier (it needs model, fingerprint, embed_dim, hidden)")
    if ck["fingerprint"] != model_fingerprint(nets):
        raise ValueError(f"{path} was fitted on other region models (fingerprint {ck['fingerprint']}, these "
                         f"{model_fingerprint(nets)}): refit it with `region_classifier fit`")
    clf = RegionClassifier(ck["embed_dim"], ck["hidden"])
    clf.register_buffer("mu", torch.zeros(ck["embed_dim"]))
    clf.register_buffer("sd", torch.ones(ck["embed_dim"]))
    clf.load_state_dict(ck["model"])
    return clf.eval()


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="collect frames and fit the region classifier")
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect")
    c.add_argument("--out", default="runs/frames")
    c.add_argument("--train-episodes", type=int, default=40)
    c.add_argument("--test-episodes", type=int, default=20)
    f = sub.add_parser("fit")
    f.add_argument("--frames", default="runs/frames")
    f.add_argument("--models", default=None, help="folder with region<N>.pt (default: the shipped models)")
    f.add_argument("--out", default=None)
    args = p.parse_args(argv)
    if args.cmd == "collect":
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for split, n in (("train", args.train_episodes), ("validation", args.test_episodes)):
            np.savez_compressed(out / f"{split}.npz", **collect_frames(split, n))
            print(f"{split}: {n} episodes -> {out / f'{split}.npz'}", flush=True)
    else:
        from factorynav.baselines.distributed.agent import DEFAULT_CLASSIFIER, load_region_models

        nets = load_region_models(args.models)
        frames = {k: dict(np.load(Path(args.frames) / f"{k}.npz")) for k in ("train", "validation")}
        clf, report = fit(nets, frames["train"], frames["validation"])
        out = Path(args.out) if args.out else DEFAULT_CLASSIFIER
        save(clf, nets, report, out)
        print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
