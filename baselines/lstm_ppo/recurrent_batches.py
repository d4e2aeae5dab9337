"""Recurrent PPO bookkeeping: GAE and sequence-chunk minibatches that carry their initial LSTM state.

The rollout stores, for every step t and env n, the LSTM state the policy *used* at that step
(after any reset). A minibatch is a set of chunks (t0, n) of length L; each chunk starts from the
stored state at (t0, n) and re-zeroes the state at episode starts inside it, so re-running the net
over the chunk reproduces exactly what the policy computed while acting.
"""

from __future__ import annotations

import numpy as np
import torch


def compute_gae(rewards, values, dones, last_value, gamma: float, lam: float):
    """Advantages and returns (T, N). `dones[t]` true: the episode ended at step t (no bootstrap)."""
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(T)):
        next_value = last_value if t == T - 1 else values[t + 1]
        nonterminal = 1.0 - dones[t].float()
        delta = rewards[t] + gamma * next_value * nonterminal - values[t]
        last = delta + gamma * lam * nonterminal * last
        adv[t] = last
    return adv, adv + values


def chunk_starts(num_steps: int, num_envs: int, seq_len: int) -> list[tuple[int, int]]:
    if num_steps % seq_len:
        raise ValueError(f"rollout length {num_steps} must be a multiple of the sequence length {seq_len}")
    return [(t0, n) for n in range(num_envs) for t0 in range(0, num_steps, seq_len)]


def minibatches(chunks, num_minibatches: int, rng: np.random.Generator):
    if num_minibatches < 1 or num_minibatches > len(chunks):
        raise ValueError(f"num_minibatches must be between 1 and {len(chunks)}, got {num_minibatches}")
    order = rng.permutation(len(chunks))
    for part in np.array_split(order, num_minibatches):
        yield [chunks[i] for i in part]


def gather(tensor: torch.Tensor, chunks, seq_len: int) -> torch.Tensor:
    """(T, N, ...) -> (L, B, ...) for the chunks [(t0, n), ...]."""
    return torch.stack([tensor[t0:t0 + seq_len, n] for t0, n in chunks], dim=1)


def gather_state(states_h: torch.Tensor, states_c: torch.Tensor, chunks):
    """Stored per-step states (T, layers, N, H) -> the chunks' initial (h, c), each (layers, B, H)."""
    h = torch.stack([states_h[t0, :, n] for t0, n in chunks], dim=1)
    c = torch.stack([states_c[t0, :, n] for t0, n in chunks], dim=1)
    return h, c
