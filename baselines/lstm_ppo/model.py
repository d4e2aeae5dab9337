"""The local region network of the paper's Fig. 1, sized for speed on a 2-core CPU.

    RGB 3x48x64   -> conv 5x5/2 (16) -> conv 3x3/2 (32) -> conv 3x3/2 (32) -> fc 128
    depth 1x24x32 -> conv 3x3/2 (16) -> conv 3x3/2 (32)                    -> fc 64
    [128 | 64 | target (d/10, sin b, cos b) | V(t-1) scaled | R(t-1)/10] -> 2-layer LSTM(128)
    (with `memory_beams` N > 0, beyond Fig. 1: also the N-beam scan of remembered depth points,
    `depth_memory.MemoryScan`, which whoever drives the network adds to each observation)
    -> Gaussian policy over (linear, angular) velocity (tanh-squashed mean, learned log-std;
       `action_dist` says whether a draw is clipped to the range or squashed by the same tanh)
    -> value

About 0.55 M parameters (`count_parameters`); the 2.2 M version in shared/facts.md bounded PPO at
~200 samples/s on this machine, so this one is smaller on purpose.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from factorynav.tasks.nav_env import DEPTH_RANGE_M
from factorynav.tasks.robot import ACTION_HIGH, ACTION_LOW

VECTOR_DIM = 6
MEMORY_KEY = "memory_scan"  # the observation key of a memory input (`depth_memory.MemoryScan.add_to`)


# the network's sizes (Fig. 1 draws the layers, the paper states no widths) and what each accepts
SHAPE_LIMITS = {"rgb_embed": 1024, "depth_embed": 1024, "lstm_hidden": 1024, "lstm_layers": 4}


@dataclass(frozen=True)
class NetConfig:
    rgb_embed: int = 128
    depth_embed: int = 64
    lstm_hidden: int = 128
    lstm_layers: int = 2
    init_log_std: float = -0.5
    # "physical": one std per action in m/s and rad/s (the shipped models); "normalised": per-action
    # std in units of half the action range, so one value means the same spread for speed and turn
    std_units: str = "physical"
    # 0: Fig. 1's inputs only. N > 0: the LSTM also reads an N-beam scan of what the depth camera saw
    # (`depth_memory.MemoryScan`, observation-derived, kept in odometry), for the corners out of view
    memory_beams: int = 0
    memory_reach: float = 3.0  # m: the scan's range; farther (or nothing) reads as 1
    # "clipped_gaussian": a Gaussian around the squashed mean, its draws clipped by the env (the shipped
    # models); "tanh_gaussian": a Gaussian before the tanh, its draws squashed like the mean, so no
    # draw lands beyond the range (`TanhGaussian`); the greedy action is the same function of the net
    action_dist: str = "clipped_gaussian"

    def __post_init__(self):
        for name, most in SHAPE_LIMITS.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= most:
                raise ValueError(f"{name} must be a whole number in [1, {most}], got {v!r}")
        if self.std_units not in ("physical", "normalised"):
            raise ValueError(f"std_units must be 'physical' or 'normalised', got {self.std_units!r}")
        if self.action_dist not in ACTION_DISTRIBUTIONS:
            raise ValueError(f"action_dist must be one of {list(ACTION_DISTRIBUTIONS)}, got {self.action_dist!r}")
        if self.action_dist == "tanh_gaussian" and self.std_units != "normalised":
            raise ValueError("action_dist 'tanh_gaussian' draws before the tanh, where the std is in normalised "
                             "units: it needs std_units 'normalised'")
        if isinstance(self.memory_beams, bool) or not isinstance(self.memory_beams, int) or not (
                self.memory_beams == 0 or 4 <= self.memory_beams <= 360):
            raise ValueError(f"memory_beams must be 0 (no memory input) or a whole number in [4, 360], got {self.memory_beams!r}")
        if isinstance(self.memory_reach, bool) or not isinstance(self.memory_reach, (int, float)) or not (
                0.3 <= self.memory_reach <= 3.0):
            raise ValueError(f"memory_reach must be a number of metres in [0.3, 3.0] (the memory keeps points within 3 m), "
                             f"got {self.memory_reach!r}")


def squash_to_range(pre: torch.Tensor, low: torch.Tensor, span: torch.Tensor) -> torch.Tensor:
    """The mean head's pre-tanh output -> an action in [low, low + 2 span]: the greedy action of
    both distributions, and a `TanhGaussian` draw's action."""
    return low + span * (torch.tanh(pre) + 1)


class ClippedGaussian(torch.distributions.Normal):
    """A Gaussian around the squashed mean; a draw beyond the action range is clipped by the env.

    Every clipped draw moves the robot alike yet pulls the mean outward by its own amount, so near
    a bound the gradient pushes the mean into the tanh's flat end (Fujita & Maeda 2018)."""

    def to_action(self, raw: torch.Tensor) -> torch.Tensor:
        return raw


class TanhGaussian(torch.distributions.Normal):
    """A Gaussian over the pre-tanh output; a draw u becomes low + span * (tanh(u) + 1).

    PPO's ratio needs only the density of u (the squash's Jacobian cancels), so `log_prob` takes
    the stored pre-tanh draw; `mean` is the greedy action, the squashed location."""

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, low: torch.Tensor, span: torch.Tensor):
        super().__init__(loc, scale, validate_args=False)
        self.low, self.span = low, span

    def to_action(self, raw: torch.Tensor) -> torch.Tensor:
        return squash_to_range(raw, self.low, self.span)

    @property
    def mean(self) -> torch.Tensor:
        return self.to_action(self.loc)

    def entropy(self) -> torch.Tensor:
        """Of the action, per dimension: the Gaussian's plus E[log |da/du|], from one reparameterised
        draw, so a spread that piles the draws on the bounds earns no bonus."""
        u = self.rsample()
        log_dtanh = 2 * (math.log(2.0) - u - torch.nn.functional.softplus(-2 * u))  # log(1 - tanh(u)^2), stable
        return super().entropy() + torch.log(self.span) + log_dtanh


ACTION_DISTRIBUTIONS = ("clipped_gaussian", "tanh_gaussian")  # NetConfig.action_dist; `heads` builds them


def scale_frames(rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Channels-last uint8 RGB and depth in metres -> channels-first [0, 1] inputs of the CNNs."""
    return rgb.float().div(255.0).movedim(-1, -3), depth.float().div(DEPTH_RANGE_M).movedim(-1, -3)


def preprocess(obs: dict, device=None) -> dict:
    """Batched observation dict (numpy or torch, leading batch dims) -> float tensors for the net."""
    t = {k: torch.as_tensor(v, device=device) for k, v in obs.items()}
    rgb, depth = scale_frames(t["rgb"], t["depth"])
    dist, bearing = t["target"][..., 0].float(), t["target"][..., 1].float()
    high = torch.as_tensor(ACTION_HIGH, device=rgb.device)
    vec = torch.cat([torch.stack([dist / 10.0, torch.sin(bearing), torch.cos(bearing)], -1),
                     t["prev_velocity"].float() / high, (t["prev_reward"].float() / 10.0).clamp(-1.5, 1.5)], -1)
    x = {"rgb": rgb, "depth": depth, "vec": vec}
    if MEMORY_KEY in t:  # already in [0, 1] of the scan's reach
        x["memory"] = t[MEMORY_KEY].float()
    return x


RGB_CNN_FEATURES, DEPTH_CNN_FEATURES = 32 * 4 * 6, 32 * 5 * 7  # flattened outputs for 48x64 RGB, 24x32 depth


def rgb_cnn_layers() -> list[nn.Module]:
    """Fig. 1's RGB convolutions, up to the flattened features (the region classifier uses them too)."""
    return [nn.Conv2d(3, 16, 5, stride=2), nn.ReLU(), nn.Conv2d(16, 32, 3, stride=2), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2), nn.ReLU(), nn.Flatten()]


def depth_cnn_layers() -> list[nn.Module]:
    return [nn.Conv2d(1, 16, 3, stride=2), nn.ReLU(), nn.Conv2d(16, 32, 3, stride=2), nn.ReLU(), nn.Flatten()]


class LocalRegionNet(nn.Module):
    def __init__(self, cfg: NetConfig = NetConfig()):
        super().__init__()
        self.cfg = cfg
        self.rgb = nn.Sequential(*rgb_cnn_layers(), nn.Linear(RGB_CNN_FEATURES, cfg.rgb_embed), nn.ReLU())
        self.depth = nn.Sequential(*depth_cnn_layers(), nn.Linear(DEPTH_CNN_FEATURES, cfg.depth_embed), nn.ReLU())
        self.lstm = nn.LSTM(cfg.rgb_embed + cfg.depth_embed + VECTOR_DIM + cfg.memory_beams, cfg.lstm_hidden,
                            cfg.lstm_layers)
        self.mean = nn.Linear(cfg.lstm_hidden, 2)
        self.value = nn.Linear(cfg.lstm_hidden, 1)
        self.log_std = nn.Parameter(torch.full((2,), cfg.init_log_std))
        self.register_buffer("action_low", torch.as_tensor(ACTION_LOW))
        self.register_buffer("action_high", torch.as_tensor(ACTION_HIGH))
        nn.init.orthogonal_(self.mean.weight, 0.01)
        nn.init.zeros_(self.mean.bias)
        nn.init.orthogonal_(self.value.weight, 1.0)

    def initial_state(self, batch: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
        shape = (self.cfg.lstm_layers, batch, self.cfg.lstm_hidden)
        return torch.zeros(shape, device=device), torch.zeros(shape, device=device)

    def embed(self, x: dict) -> torch.Tensor:
        """(T, B, ...) inputs -> (T, B, E) embeddings."""
        lead = x["vec"].shape[:-1]
        rgb = self.rgb(x["rgb"].reshape(-1, *x["rgb"].shape[-3:]))
        depth = self.depth(x["depth"].reshape(-1, *x["depth"].shape[-3:]))
        parts = [rgb, depth, x["vec"].reshape(-1, VECTOR_DIM)]
        if self.cfg.memory_beams:
            if "memory" not in x:
                raise ValueError(f"this network reads a {self.cfg.memory_beams}-beam memory scan: its observations need "
                                 f"'{MEMORY_KEY}' (added by depth_memory.MemoryScan); these have {sorted(x)}")
            parts.append(x["memory"].reshape(-1, self.cfg.memory_beams))
        return torch.cat(parts, -1).reshape(*lead, -1)

    def unroll(self, x: dict, episode_start: torch.Tensor, state):
        """Run T steps for B envs. `episode_start` (T, B) zeroes the state before that step.

        Returns (features (T, B, H), final state)."""
        emb = self.embed(x)
        h, c = state
        # One cuDNN-style LSTM call per stretch without a reset, instead of one call per step: the
        # state is zeroed only at the time steps where some env starts a new episode.
        reset_times = torch.nonzero(episode_start.any(dim=1)).flatten().tolist()
        bounds = sorted(set([0, *reset_times, emb.shape[0]]))
        out = []
        for t0, t1 in zip(bounds[:-1], bounds[1:]):
            keep = (~episode_start[t0]).float().view(1, -1, 1)
            y, (h, c) = self.lstm(emb[t0:t1], (h * keep, c * keep))
            out.append(y)
        return torch.cat(out), (h, c)

    def heads(self, feat: torch.Tensor):
        """Features -> (the policy, a `ClippedGaussian` or `TanhGaussian`, and the value)."""
        span = (self.action_high - self.action_low) / 2
        pre = self.mean(feat)
        if self.cfg.action_dist == "tanh_gaussian":
            dist = TanhGaussian(pre, self.log_std.exp().expand_as(pre), self.action_low, span)
        else:
            mean = squash_to_range(pre, self.action_low, span)
            std = self.log_std.exp() * (span if self.cfg.std_units == "normalised" else 1.0)
            dist = ClippedGaussian(mean, std.expand_as(mean))
        return dist, self.value(feat).squeeze(-1)


@contextlib.contextmanager
def acting_step():
    """No-grad context for a trainer's per-step acting (batch 1-2, one time step) on the CPU.

    oneDNN's per-call setup dominates at that size (measured, one thread, two envs: LSTM step
    0.29 -> 0.12 ms, depth CNN 0.14 -> 0.09 ms, a whole acting step 1.5 -> 1.1 ms without it), while
    the PPO update (minibatches of 32-step chunks) is 2x faster with it, so only acting turns it off. The agents keep
    the default: shipped results must re-run to the same records (`factorynav verify`)."""
    was = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = False  # not flags(): that warns about Intel-GPU TF32 on every call
    try:
        with torch.no_grad():
            yield
    finally:
        torch.backends.mkldnn.enabled = was


def count_parameters(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))


def as_numpy_action(a: torch.Tensor) -> np.ndarray:
    return a.detach().cpu().numpy().astype(np.float32)
