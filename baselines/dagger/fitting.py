"""Behaviour cloning of the DAgger student on the pooled, expert-labelled episodes: batches of whole
episodes in truncated-backprop windows, the mirror, camera-jitter and target-jitter augmentations, a
weight average and an auxiliary scan head. `train.py` (the loop) and `refit.py` (a fresh fit on a finished pool) call `fit`; nothing
here collects, validates or saves.

`cfg` below is a `train.DaggerConfig` (or anything with its fitting fields: `epochs_per_round`,
`fit_samples_per_round`, `batch_episodes`, `window`, `mirror`, `camera_jitter`, `target_jitter`, `max_grad_norm`;
`tight_weight`, `tight_clearance`, `speed_expectile` and `embed_dropout` where it has them; `lr` and `weight_decay` for
`optimizer`).
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from factorynav.baselines.lstm_ppo.model import MEMORY_KEY, LocalRegionNet, preprocess
from factorynav.tasks.factory_plan import ROBOT_RADIUS
from factorynav.tasks.observations import target_polar
from factorynav.tasks.robot import ACTION_HIGH, ACTION_LOW

OBS_KEYS = ("rgb", "depth", "target", "prev_velocity", "prev_reward")
HALF_RANGE = (ACTION_HIGH - ACTION_LOW) / 2  # float32: one normalised action unit, in physical units
_SPAN = torch.as_tensor(HALF_RANGE)
_LOW = torch.as_tensor(ACTION_LOW)


def normalised(action: torch.Tensor) -> torch.Tensor:
    """Physical (linear, angular) -> [-1, 1]^2, the units the network's tanh head produces."""
    return (action - _LOW) / _SPAN - 1


def _batches(pool: list[dict], cfg, rng: np.random.Generator) -> list[list[int]]:
    """Episode batches for one round's fitting: up to `fit_samples_per_round` steps drawn from the
    whole pool in `epochs_per_round` shuffled passes, grouped by length so that little is padding."""
    order = np.concatenate([rng.permutation(len(pool)) for _ in range(cfg.epochs_per_round)])
    lengths = np.array([len(pool[i]["label"]) for i in order])
    keep = int(np.searchsorted(np.cumsum(lengths), cfg.fit_samples_per_round)) + 1
    order = order[:keep]
    # sort within blocks of 8 batches: similar lengths together, the order across blocks still random
    block = 8 * cfg.batch_episodes
    batches = []
    for b0 in range(0, len(order), block):
        part = sorted(order[b0:b0 + block], key=lambda i: len(pool[i]["label"]))
        batches += [part[i:i + cfg.batch_episodes] for i in range(0, len(part), cfg.batch_episodes)]
    return [batches[i] for i in rng.permutation(len(batches))]


def gather(batch: list[dict], spans: list[tuple[int, int, int]], key: str) -> np.ndarray:
    """`key`'s rows of every span (episode j, steps a..b-1), episode after episode: one slice per
    episode, not one read per step (a pool is memory-mapped: per-step reads cost 13x as much)."""
    return np.concatenate([np.asarray(batch[j][key][a:b]) for j, a, b in spans])


def _shifted(frames: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """(n, H, W, C) frames moved down by dy and right by dx pixels, the edge rows and columns repeated."""
    p = max(abs(dy), abs(dx))
    h, w = frames.shape[1:3]
    padded = np.pad(frames, ((0, 0), (p, p), (p, p), (0, 0)), mode="edge")
    return padded[:, p - dy:p - dy + h, p - dx:p - dx + w]


def camera_jitter(n_episodes: int, strength: float, rng: np.random.Generator) -> list[tuple]:
    """One draw per episode of a batch: a shift of -1, 0 or 1 depth pixels in each direction and an RGB
    gain (brightness within 1 +- strength, times a per-channel tint within 1 +- strength/2)."""
    return [(int(rng.integers(-1, 2)), int(rng.integers(-1, 2)),
             np.float32(rng.uniform(1 - strength, 1 + strength) * rng.uniform(1 - strength / 2, 1 + strength / 2, 3)))
            for _ in range(n_episodes)]


def jittered_frames(rgb: np.ndarray, depth: np.ndarray, spans: list, jitter: list[tuple]) -> tuple:
    """A window's gathered frames as a slightly different camera would have seen them: the 40 training
    targets are few enough to be told apart by their pictures, and a student that is fitted on one fixed
    camera generalises less to new targets (the held-out gap). Each episode keeps its draw for all of
    its windows, so its memory sees one consistent camera. RGB moves by twice the depth shift (it has
    twice the resolution); depth values are never scaled, since they are the distances to avoid."""
    rgb, depth, row = rgb.copy(), depth.copy(), 0
    for j, a, b in spans:
        dy, dx, gain = jitter[j]
        rows = slice(row, row + b - a)
        if dy or dx:
            depth[rows] = _shifted(depth[rows], dy, dx)
            rgb[rows] = _shifted(rgb[rows], 2 * dy, 2 * dx)
        rgb[rows] = np.clip(rgb[rows] * gain, 0, 255)
        row += b - a
    return rgb, depth


def target_offsets(n_episodes: int, radius: float, rng: np.random.Generator) -> np.ndarray:
    """One world-frame offset per episode of a batch, uniform over the disc of `radius` metres."""
    r = radius * np.sqrt(rng.random(n_episodes))
    a = rng.uniform(-np.pi, np.pi, n_episodes)
    return np.stack([r * np.cos(a), r * np.sin(a)], 1).astype(np.float32)


TARGET_JITTER_FULL_AT = 3.0  # m: farther from its target an episode's offset is whole; nearer, it shrinks with the distance


def jittered_targets(target: np.ndarray, pose: np.ndarray, spans: list, offsets: np.ndarray) -> np.ndarray:
    """A window's gathered target inputs (distance, bearing in the robot frame) as if each episode's
    target had been `offsets[j]` metres away in the world frame (the labels still lead to the real one).
    Input noise on the goal: the student of 40 training targets fails more often the farther a new target
    lies from them, and this asks it to answer alike for nearby goals without ever being taught to drive
    to a point that is not a training target. Within `TARGET_JITTER_FULL_AT` of the target the offset
    shrinks in proportion to the distance, so the bearing is never off by more than asin(radius / 3 m):
    a whole offset near the target makes its bearing say nothing while the labels still turn to the real
    one (with 0.6 m whole everywhere, seed 21's fit loss still rose at round 6, 0.88, its turn command
    constant; shrinking, it fell to 0.50 by then)."""
    per_row = np.repeat(offsets[[j for j, _, _ in spans]], [b - a for _, a, b in spans], axis=0)
    pose, d, bearing = pose.astype(np.float64), target[:, 0].astype(np.float64), target[:, 1].astype(np.float64)
    heading = pose[:, 2] + bearing
    goal = pose[:, :2] + d[:, None] * np.stack([np.cos(heading), np.sin(heading)], 1)  # the real target, world frame
    moved = goal + per_row * np.minimum(1.0, d / TARGET_JITTER_FULL_AT)[:, None]
    return target_polar(np, pose, moved).astype(target.dtype)


def _windows(net: LocalRegionNet, batch: list[dict], window: int, jitter: list[tuple] | None = None,
             offsets: np.ndarray | None = None, embed_dropout: float = 0.0):
    """Yield (squashed mean actions, normalised labels, LSTM outputs, spans) of every real step,
    `window` steps at a time, whole episodes from a zero LSTM state; the state is carried (detached)
    across windows. `spans` lists the window's (episode j, first step, end step) in row order.
    `jitter` (`camera_jitter`, one per episode) changes the frames the CNNs see, `offsets`
    (`target_offsets`) the target input, `embed_dropout` drops picture features (`dropped_pictures`)."""
    length = max(len(e["label"]) for e in batch)
    valid = torch.zeros(length, len(batch), dtype=torch.bool)
    for j, e in enumerate(batch):
        valid[:len(e["label"]), j] = True
    state = net.initial_state(len(batch))
    for t0 in range(0, length, window):
        t1 = min(length, t0 + window)
        # only real steps go through the CNNs; padding is zeros in front of the LSTM
        spans = [(j, t0, min(t1, len(e["label"]))) for j, e in enumerate(batch) if len(e["label"]) > t0]
        obs = {k: gather(batch, spans, k) for k in (*OBS_KEYS, MEMORY_KEY) if k in batch[0]}
        if jitter is not None:
            obs["rgb"], obs["depth"] = jittered_frames(obs["rgb"], obs["depth"], spans, jitter)
        if offsets is not None:
            obs["target"] = jittered_targets(obs["target"], gather(batch, spans, "pose"), spans, offsets)
        x = preprocess(obs)
        j_idx, t_idx = valid[t0:t1].T.nonzero(as_tuple=True)  # episode-major, the order of `spans`
        emb = torch.zeros(t1 - t0, len(batch), net.lstm.input_size)
        rows = net.embed(x)
        emb[t_idx, j_idx] = dropped_pictures(net, rows, embed_dropout) if embed_dropout > 0 else rows
        feat, state = net.lstm(emb, state)
        feat = feat[t_idx, j_idx]
        yield torch.tanh(net.mean(feat)), normalised(torch.as_tensor(gather(batch, spans, "label"))), feat, spans
        state = (state[0].detach(), state[1].detach())


def dropped_pictures(net: LocalRegionNet, emb: torch.Tensor, p: float) -> torch.Tensor:
    """`emb` (rows, E) with its RGB and depth embedding units dropped out at rate `p` (survivors scaled
    by 1 / (1 - p), so the network that drives, without dropout, sees the same mean); the target,
    V(t-1) and R(t-1) inputs are never dropped, since no picture stands in for them. Training only:
    the student fits its 40 training targets better than new ones, and a feature it cannot count on
    being there is one it cannot use to tell one training target's pictures from another's. In
    region 1, at 0.2, it nearly collapsed the loop and then trailed the plain run (the campaign record)."""
    pictures = net.cfg.rgb_embed + net.cfg.depth_embed
    return torch.cat([torch.nn.functional.dropout(emb[:, :pictures], p, training=True), emb[:, pictures:]], 1)


def mirrored(episode: dict) -> dict:
    """The episode in the factory's left-right mirror image: the camera sits on the robot's axis, so
    flipping RGB and depth across the image width and negating the target's bearing, the previous
    turn command and the turn label gives a consistent episode of a mirrored world (R(t-1) is
    unchanged: eq. 2 depends on the turn rate only through its square)."""
    flip = np.float32([1.0, -1.0])
    out = dict(episode, rgb=episode["rgb"][:, :, ::-1], depth=episode["depth"][:, :, ::-1],
               target=episode["target"] * flip, prev_velocity=episode["prev_velocity"] * flip,
               label=episode["label"] * flip)
    if "pose" in episode:  # the mirror image of the pose: the same x, y and heading negated
        out["pose"] = episode["pose"] * np.float32([1.0, -1.0, -1.0])
    for scan in ("scan", MEMORY_KEY):  # beam i looks at angle 2*pi*i/N counter-clockwise; its mirror image is beam -i
        if scan in episode:
            out[scan] = np.roll(episode[scan][:, ::-1], 1, axis=1)
    return out


SCAN_BEAMS = 24  # every 15 degrees all round: the sides and the back, which the camera never sees


class ScanAuxiliary:
    """A training-only head (its own optimizer) that predicts, from the LSTM's output, the range scan
    all round the robot, cast on the occupancy grid at the recorded pose. The student's held-out
    collisions are with corners beside it, out of the camera's view: this loss is meant to make the shared
    CNN-LSTM keep what it saw of them (an auxiliary task, as depth prediction in Mirowski et al.
    2017). The head never acts and never ships; `model` stays the Fig. 1 network."""

    def __init__(self, hidden: int, weight: float, lr: float):
        self.head = torch.nn.Linear(hidden, SCAN_BEAMS)
        self.opt = torch.optim.Adam(self.head.parameters(), lr=lr)
        self.weight = weight
        self.losses: list[float] = []

    def loss(self, feat: torch.Tensor, spans: list, batch: list[dict]) -> torch.Tensor | None:
        """Mean squared error over beams, on the rows whose episode has a scan (None: none has)."""
        starts = np.cumsum([0] + [b - a for _, a, b in spans])
        have = [(span, start) for span, start in zip(spans, starts) if "scan" in batch[span[0]]]
        if not have:
            return None
        rows = torch.as_tensor(np.concatenate([np.arange(start, start + b - a) for (_, a, b), start in have]))
        target = torch.as_tensor(gather(batch, [span for span, _ in have], "scan"), dtype=torch.float32)
        loss = ((torch.sigmoid(self.head(feat[rows])) - target) ** 2).mean()
        self.losses.append(loss.item())
        return loss

    def state_dict(self) -> dict:
        return dict(head=self.head.state_dict(), optimizer=self.opt.state_dict())

    def load_state_dict(self, d: dict) -> None:
        self.head.load_state_dict(d["head"])
        self.opt.load_state_dict(d["optimizer"])


class WeightAverage:
    """A Polyak (exponential moving) average of a network's weights, updated after every fitting
    step: at a constant learning rate the last steps' noise moves a student's validation success by
    several points from one round to the next, and the average less so. The decay warms up as
    min(decay, (1 + n) / (10 + n)) after n updates, so a new run's average does not sit on the
    random initial weights for thousands of steps."""

    def __init__(self, net: torch.nn.Module, decay: float, updates: int = 0):
        self.net, self.decay, self.updates = copy.deepcopy(net).eval(), decay, updates

    def update(self, net: torch.nn.Module) -> None:
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        with torch.no_grad():
            for a, p in zip(self.net.parameters(), net.parameters()):
                a.mul_(d).add_(p, alpha=1 - d)
        self.updates += 1


def tightness_weights(clearance: np.ndarray, weight: float, tight_clearance: float) -> torch.Tensor:
    """Per-step loss weights, 1 in the open rising linearly to 1 + `weight` at contact (clearance =
    the robot's radius): most steps are in open floor, where a student's small errors cost nothing,
    while its held-out collisions come where a few centimetres decide."""
    c = torch.as_tensor(np.asarray(clearance, dtype=np.float32))
    return 1 + weight * ((tight_clearance - c) / (tight_clearance - ROBOT_RADIUS)).clamp(0, 1)


def imitation_error(pred: torch.Tensor, labels: torch.Tensor, speed_expectile: float = 0.5) -> torch.Tensor:
    """Per-step squared error summed over (linear, angular), normalised units. Below 0.5,
    `speed_expectile` makes the speed term an expectile loss (Newey and Powell 1987): a command faster
    than its label weighs 2(1 - tau), a slower one 2 tau, so where the labels of like-looking states
    disagree (a corner the camera no longer sees may be there or not) the student learns a speed below
    their mean, and where they agree the same speed as before. Measured on region 1's shipped student,
    driving alone and labelled by the teacher, it drives faster than its labels by 0.06 normalised units
    on its training targets and by 0.195 on validation targets, where its collisions are. At 0.5 it is
    the plain squared error, bit for bit."""
    sq = (pred - labels) ** 2
    if speed_expectile != 0.5:
        over = (pred[:, 0] > labels[:, 0]).to(sq.dtype)
        w = 2 * (speed_expectile + (1 - 2 * speed_expectile) * over)
        sq = torch.stack([w * sq[:, 0], sq[:, 1]], 1)
    return sq.sum(-1)


def shrink_and_perturb(net: LocalRegionNet, share: float) -> None:
    """Move every parameter `share` of the way to a fresh initialisation of the same network (drawn
    from torch's RNG), in place: θ <- (1 - share) θ + share θ_fresh. Warm-started fits on a growing
    pool can generalise worse than fresh ones (Ash & Adams 2020), and this one gives some of the
    fresh init back each round; in region 1 it cost more fit than it returned (the campaign record)."""
    fresh = LocalRegionNet(net.cfg)
    with torch.no_grad():
        for p, q in zip(net.parameters(), fresh.parameters()):
            p.mul_(1 - share).add_(q, alpha=share)


def _producers(branch: torch.nn.Sequential) -> list[tuple[torch.nn.Module, torch.nn.ReLU, torch.nn.Module | None]]:
    """(layer, the ReLU after it, the next layer that reads it; None for the branch's last) of a CNN branch."""
    layers = [m for m in branch if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))]
    relus = [m for m in branch if isinstance(m, torch.nn.ReLU)]
    return [(layer, relu, layers[i + 1] if i + 1 < len(layers) else None) for i, (layer, relu) in enumerate(zip(layers, relus))]


def recycle_dormant(net: LocalRegionNet, pool: list[dict], threshold: float, rng: np.random.Generator,
                    episodes: int = 64, steps: int = 16) -> int:
    """Sokar et al. 2023 (ReDo): a unit of the CNN branches whose mean activation on a sample of the
    pool is at most `threshold` times its layer's mean is dormant; its incoming weights get a fresh
    initialisation and its outgoing weights zero, so the network's output is unchanged and the unit
    can learn again. Returns the number of units recycled. Adam's moments are left as they are: a
    unit that stayed inactive got no gradient in or out, so they are already near zero."""
    picks = rng.choice(len(pool), min(episodes, len(pool)), replace=False)
    batch = [pool[i] for i in picks]
    spans = []
    for j, e in enumerate(batch):
        t0 = int(rng.integers(0, max(1, len(e["label"]) - steps + 1)))
        spans.append((j, t0, min(len(e["label"]), t0 + steps)))
    x = preprocess({k: gather(batch, spans, k) for k in OBS_KEYS})
    fresh = LocalRegionNet(net.cfg)
    recycled = 0
    with torch.no_grad():
        for name, offset in (("rgb", 0), ("depth", net.cfg.rgb_embed)):
            branch, fresh_branch = getattr(net, name), getattr(fresh, name)
            acts = {}
            producers = _producers(branch)
            hooks = [relu.register_forward_hook(lambda m, i, o, relu=relu: acts.__setitem__(relu, o))
                     for _, relu, _ in producers]
            branch(x[name])
            for h in hooks:
                h.remove()
            for (layer, relu, consumer), (new, _, _) in zip(producers, _producers(fresh_branch)):
                a = acts[relu].abs()
                score = a.mean(dim=(0, 2, 3)) if a.dim() == 4 else a.mean(0)
                dormant = (score <= threshold * score.mean()).nonzero().flatten()
                if len(dormant) == 0:
                    continue
                recycled += len(dormant)
                layer.weight[dormant] = new.weight[dormant]
                layer.bias[dormant] = new.bias[dormant]
                if consumer is None:  # the branch's embedding, read by the LSTM from `offset` on
                    net.lstm.weight_ih_l0[:, offset + dormant] = 0
                elif isinstance(consumer, torch.nn.Conv2d) or isinstance(layer, torch.nn.Linear):
                    consumer.weight[:, dormant] = 0
                else:  # a Linear after Flatten reads each channel's whole feature map, channel-major
                    per = consumer.in_features // layer.out_channels
                    cols = (dormant[:, None] * per + torch.arange(per)).flatten()
                    consumer.weight[:, cols] = 0
    return recycled


def optimizer(net: torch.nn.Module, cfg) -> torch.optim.Optimizer:
    """Adam at `cfg.lr`; with `cfg.weight_decay` > 0, AdamW, whose decoupled decay shrinks the weight
    matrices and kernels each step by lr * weight_decay (biases are not decayed: shrinking them only
    shifts a unit's operating point, it does not make the function simpler)."""
    decay = getattr(cfg, "weight_decay", 0.0)
    if decay == 0:
        return torch.optim.Adam(net.parameters(), lr=cfg.lr)
    params = [p for p in net.parameters() if p.requires_grad]
    return torch.optim.AdamW([dict(params=[p for p in params if p.dim() > 1], weight_decay=decay),
                              dict(params=[p for p in params if p.dim() <= 1], weight_decay=0.0)], lr=cfg.lr)


def fit(net: LocalRegionNet, opt, pool: list[dict], cfg, rng: np.random.Generator,
        average: WeightAverage | None = None, scan: ScanAuxiliary | None = None) -> float:
    """Behaviour cloning on the pool; returns the mean per-window imitation loss. `average` follows
    the weights after every step; `scan` adds its weighted loss (and keeps its own mean)."""
    if cfg.target_jitter > 0 and any("pose" not in e for e in pool):
        raise ValueError("target_jitter moves each episode's target in the world frame, which needs the recorded "
                         "poses; this pool has episodes without 'pose' (saved before poses were kept): fit it with target_jitter=0")
    tight, expectile = getattr(cfg, "tight_weight", 0.0), getattr(cfg, "speed_expectile", 0.5)
    dropout = getattr(cfg, "embed_dropout", 0.0)
    if tight > 0 and any("clearance" not in e for e in pool):
        raise ValueError("tight_weight weighs each step by its clearance, which this pool's episodes collected "
                         "without it do not have: collect with tight_weight > 0 from round 0, or fit with tight_weight=0")
    net.train()
    losses: list[float] = []
    if scan is not None:
        scan.losses = []
    for idx in _batches(pool, cfg, rng):
        batch = [mirrored(pool[i]) if cfg.mirror and rng.random() < 0.5 else pool[i] for i in idx]
        jitter = camera_jitter(len(batch), cfg.camera_jitter, rng) if cfg.camera_jitter > 0 else None
        offsets = target_offsets(len(batch), cfg.target_jitter, rng) if cfg.target_jitter > 0 else None
        for pred, labels, feat, spans in _windows(net, batch, cfg.window, jitter, offsets, dropout):
            err = imitation_error(pred, labels, expectile)
            if tight > 0:  # a weighted mean: the step size stays that of the plain loss
                w = tightness_weights(gather(batch, spans, "clearance"), tight, cfg.tight_clearance)
                loss = (w * err).sum() / w.sum()
            else:
                loss = err.mean()
            extra = scan.loss(feat, spans, batch) if scan is not None else None
            opt.zero_grad()
            if extra is not None:
                scan.opt.zero_grad()
            (loss if extra is None else loss + scan.weight * extra).backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
            opt.step()
            if extra is not None:
                scan.opt.step()
            if average is not None:
                average.update(net)
            losses.append(loss.item())
    net.eval()
    return float(np.mean(losses)) if losses else float("nan")


def disagreement(net: LocalRegionNet, episodes: list[dict], cfg) -> float:
    """Mean squared student-expert difference (normalised units) over every step of `episodes`:
    measured on a round's new data before fitting, it is DAgger's progress signal."""
    total, n = 0.0, 0
    with torch.no_grad():
        for b0 in range(0, len(episodes), cfg.batch_episodes):
            for pred, labels, _, _ in _windows(net, episodes[b0:b0 + cfg.batch_episodes], cfg.window):
                total += float(imitation_error(pred, labels).sum())  # the plain error, whatever the fit weighs
                n += len(labels)
    return total / max(n, 1)
