"""wandb logging of evaluations and leaderboard comparisons; offline by default.

Every evaluation logs its config (the results header), its summary metrics and a per-episode
`wandb.Table`. `log_comparison` logs the same tables the leaderboard shows. Mode, project, entity
and directory are settable (`--wandb-mode online --wandb-entity me` with your own server or
account); offline runs can be synced later with `wandb sync`.

`read_offline_run` reads an offline run back from disk (the `run-*.wandb` record log and the table
JSON files), with no server and no API key, for tests and for people who want to check what was
logged.
"""

from __future__ import annotations

import json
import os
import struct
import time
import zlib
from pathlib import Path

from factorynav.benchmark.results import EPISODE_FIELDS

WANDB_MODES = ("offline", "online", "disabled")
EPISODE_COLUMNS = list(EPISODE_FIELDS)  # the results format's record, column for column


def _init(project: str, entity: str | None, mode: str, directory: str | None, **kw):
    if mode not in WANDB_MODES:
        raise ValueError(f"unknown wandb mode {mode!r}; accepted: {list(WANDB_MODES)}")
    os.environ.setdefault("WANDB_SILENT", "true")
    import wandb

    if directory:
        Path(directory).mkdir(parents=True, exist_ok=True)
    return wandb.init(project=project, entity=entity, mode=mode, dir=directory, reinit="create_new", **kw)


def log_evaluation(header: dict, records: list[dict], summary: dict, project: str = "factorynav",
                   entity: str | None = None, mode: str = "offline", directory: str | None = None) -> str:
    import wandb

    agent = header["agent"]["name"]
    run = _init(project, entity, mode, directory, job_type="evaluation",
                name=f"{agent}-{header['task']}-{header['split']}-seed{header['seed']}",
                config={**{k: v for k, v in header.items() if k != "type"}, "agent_name": agent},
                tags=[agent, header["task"], header["split"]])
    try:
        run.log({f"eval/{k}": v for k, v in summary.items()})
        for k, v in summary.items():
            run.summary[f"eval/{k}"] = v
        table = wandb.Table(columns=EPISODE_COLUMNS, data=[[r.get(c) for c in EPISODE_COLUMNS] for r in records])
        run.log({"eval/episode_records": table})  # "eval/episodes" is the summary's episode count
        return run.id
    finally:
        run.finish()


def log_comparison(tables: dict[str, tuple[list[str], list[list[str]]]], figures: dict[str, str] | None = None,
                   project: str = "factorynav", entity: str | None = None, mode: str = "offline",
                   directory: str | None = None) -> str:
    """One run holding the leaderboard's tables (name -> (header, rows)) and figures."""
    import wandb

    run = _init(project, entity, mode, directory, job_type="comparison", name="leaderboard-comparison")
    try:
        payload = {f"leaderboard/{name}": wandb.Table(columns=head, data=rows) for name, (head, rows) in tables.items()}
        for name, path in (figures or {}).items():
            payload[f"leaderboard/{name}"] = wandb.Image(path)
        run.log(payload)
        return run.id
    finally:
        run.finish()


# --- reading an offline run back ------------------------------------------------------------------
_BLOCK = 32768
_HEADER = 7  # LevelDB log: crc32 (4), length (2), type (1)


def read_record_log(path: str | Path) -> list:
    """The protobuf `Record`s of a `run-*.wandb` file (a LevelDB-style log with a W&B header)."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = Path(path).read_bytes()
    if data[:4] != b":W&B":
        raise ValueError(f"{path} is not a wandb run log (no ':W&B' header)")
    pos, records, pending = 7, [], b""
    while pos + _HEADER <= len(data):
        left_in_block = _BLOCK - pos % _BLOCK
        if left_in_block < _HEADER:  # block trailer padding
            pos += left_in_block
            continue
        crc, length, kind = struct.unpack("<IHB", data[pos:pos + _HEADER])
        chunk = data[pos + _HEADER:pos + _HEADER + length]
        pos += _HEADER + length
        if kind == 0 and length == 0:
            continue
        if zlib.crc32(bytes([kind]) + chunk) & 0xFFFFFFFF != crc:
            raise ValueError(f"{path}: corrupt record at byte {pos}")
        if kind == 1:  # full
            pending = chunk
        elif kind == 2:  # first
            pending = chunk
            continue
        elif kind == 3:  # middle
            pending += chunk
            continue
        elif kind == 4:  # last
            pending += chunk
        rec = pb.Record()
        rec.ParseFromString(pending)
        records.append(rec)
        pending = b""
    return records


def _finished_records(log: Path, wait_s: float) -> list:
    """The log's records once its `exit` record is on disk.

    `run.finish()` can return while wandb-core's writer (another process) is still flushing the
    file, so a reader right after it may see a truncated log: poll until the run's last record is
    there, and say so plainly if it never comes.
    """
    deadline = time.monotonic() + wait_s
    while True:
        try:
            records = read_record_log(log)
            problem = None if any(r.WhichOneof("record_type") == "exit" for r in records) else "has no exit record"
        except ValueError as err:  # a record cut off mid-write reads as a bad checksum
            problem = str(err)
        if problem is None:
            return records
        if time.monotonic() >= deadline:
            raise ValueError(f"{log}: the run is not finished (or the file is damaged) after waiting {wait_s:g} s: "
                             f"{problem}")
        time.sleep(0.1)


def read_offline_run(run_dir: str | Path, wait_s: float = 30.0) -> dict:
    """{'config', 'history', 'summary', 'tables'} of a finished offline run folder."""
    run_dir = Path(run_dir)
    logs = list(run_dir.glob("run-*.wandb"))
    if not logs:
        raise FileNotFoundError(f"no run-*.wandb file in {run_dir}")
    config, history, summary = {}, [], {}
    for rec in _finished_records(logs[0], wait_s):
        kind = rec.WhichOneof("record_type")
        if kind == "run":
            for item in rec.run.config.update:
                config[item.key] = json.loads(item.value_json)
        elif kind == "config":
            for item in rec.config.update:
                config[item.key] = json.loads(item.value_json)
        elif kind == "history":
            history.append({(i.key or "/".join(i.nested_key)): json.loads(i.value_json) for i in rec.history.item})
        elif kind == "summary":
            for i in rec.summary.update:
                summary[i.key or "/".join(i.nested_key)] = json.loads(i.value_json)
    tables = {}
    for p in (run_dir / "files" / "media" / "table").rglob("*.table.json"):
        tables[p.name] = json.loads(p.read_text())
    return {"config": config, "history": history, "summary": summary, "tables": tables}
