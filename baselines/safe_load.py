"""Checkpoints are data, never code: every checkpoint FactoryNav reads goes through `load_data`.

`torch.load(..., weights_only=True)` unpickles only tensors and plain data (dicts, lists, numbers,
strings); a file whose unpickling would call anything else (a crafted `__reduce__` running
`os.system`, say) is refused before any of it runs. What FactoryNav saves stays within that: weights,
optimizer state, configs as dicts, RNG states as tensors, lists and ints.
"""

from __future__ import annotations

import pickle
from pathlib import Path


class CheckpointError(ValueError):
    """A file that is not a checkpoint FactoryNav can load as data; the message is one line naming it."""


def _reason(e: BaseException) -> str:
    lines = [x.strip() for x in str(e).splitlines() if x.strip()]
    for x in lines:  # torch's weights_only refusal names what the pickle wanted to call
        if "GLOBAL" in x or "Unsupported" in x:
            return x.rstrip(".")
    return f"{type(e).__name__}: {lines[0] if lines else ''}".rstrip(": ")


def load_data(path: str | Path, what: str = "checkpoint"):
    """torch.load as data only; CheckpointError (one line, naming the file) for anything else."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        if "Weights only load failed" in str(e) and "GLOBAL" in str(e):  # it names a callable to run
            raise CheckpointError(f"{path}: refused to load this {what}: it holds code or objects other than "
                                  f"tensors and plain data ({_reason(e)}); checkpoints are loaded as data only "
                                  "(torch.load weights_only=True), nothing in it was run") from None
        raise CheckpointError(f"{path} is not a readable {what}: {_reason(e)}") from None
    except Exception as e:
        raise CheckpointError(f"{path} is not a readable {what}: {_reason(e)}") from None
