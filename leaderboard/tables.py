"""Tables in the layout of the paper's Table I, built only from results files.

Rows are agents, columns region 1-4 and the entire environment; the paper's own row stands beside
them. One table per (metric, split), each as Markdown, CSV and LaTeX, plus a bar chart of success
with 95 % Wilson intervals, and the generated leaderboard page.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

from factorynav.benchmark import metrics
from factorynav.benchmark.results import ResultsError, validate_file
from factorynav.tasks.episodes import episodes_for
from factorynav.tasks.registration import TASKS
from factorynav.leaderboard.verify import verification_of

# one column per task, in the registration's order (a new region's task becomes a column)
COLUMNS = [(task_id, f"region {spec.region}" if spec.region else "entire env") for task_id, spec in TASKS.items()]
# Table I of the paper (success rate of its distributed LSTM-PPO; split not stated there).
PAPER_ROW_NAME = "paper (Table I)"
PAPER_SUCCESS = {"FactoryNav-Region1-v0": 0.95, "FactoryNav-Region2-v0": 0.77, "FactoryNav-Region3-v0": 0.78,
                 "FactoryNav-Region4-v0": 0.86, "FactoryNav-Full-v0": 0.84}
TABLE_METRICS = metrics.TABLE_METRICS  # the metrics registered with a table (benchmark/metrics.py)
SPLITS = {"heldout": "held-out targets", "train": "training targets"}


@dataclass
class Cell:
    value: float
    episodes: int
    successes: int


def agent_label(header: dict) -> str:
    agent = header["agent"]
    kwargs = ",".join(f"{k}={Path(str(v)).name}" for k, v in sorted(agent.get("kwargs", {}).items()))
    return agent["name"] + (f"[{kwargs}]" if kwargs else "") + (
        " †" if agent["privileged"] else " ‡" if agent.get("localized") else "")


def machine_label(header: dict) -> str:
    """Where a run was made (exact re-runs are per machine: `results.platform_info`); "—" for files
    written before the header recorded it."""
    plat = header.get("platform")
    return f"{plat.get('cpu', '?')} ({plat.get('cpu_capability', '?')})" if plat else "—"


def collect(results_files, require_complete: bool = True) -> tuple[dict, list[dict], list[str]]:
    """{(agent, split, task): records}, the headers used, and the files rejected (with reasons).

    A table cell holds one run: two valid files for the same agent label, task and split (same seed
    or not) raise ResultsError naming both, rather than one of them being picked silently."""
    runs, headers, rejected, source = {}, [], [], {}
    for path in sorted(results_files):
        try:
            run = validate_file(path, require_complete=require_complete)
        except ResultsError as e:
            rejected.append(str(e))
            continue
        h = run.header
        label = agent_label(h)
        key = (label, h["split"], h["task"])
        if key in runs:
            other, other_seed = source[key]
            same = "the same seed" if other_seed == h["seed"] else f"seeds {other_seed} and {h['seed']}"
            raise ResultsError(f"two results files for {label} on {h['task']}/{h['split']} ({same}): {other} and "
                               f"{path}; a table cell takes one run: move one of them out of the results folder")
        runs[key] = run.records
        source[key] = (str(path), h["seed"])
        headers.append({**h, "path": str(path), "verification": verification_of(path)})
    return runs, headers, rejected


def table(runs: dict, metric: str, split: str, paper_row: bool = True) -> tuple[list[str], list[list[str]]]:
    """Header and rows of strings for one (metric, split)."""
    fn = metrics.METRICS[metric]
    agents = sorted({a for (a, s, _t) in runs if s == split})
    head = ["agent"] + [name for _, name in COLUMNS]
    rows = []
    for agent in agents:
        row = [agent]
        for task, _ in COLUMNS:
            recs = runs.get((agent, split, task))
            row.append("—" if not recs else _fmt(metric, fn(recs)))
        rows.append(row)
    if paper_row and metric == "success_rate":
        rows.append([PAPER_ROW_NAME] + [_fmt(metric, PAPER_SUCCESS[t]) for t, _ in COLUMNS])
    return head, rows


def targets_of(records, task: str, split: str) -> list[str]:
    """The target id of each record's episode (results files name episodes, the episodes file their
    targets; the file's episodes hash was checked when it was read)."""
    target = {e["episode_id"]: e["target_id"] for e in episodes_for(task, split)}
    return [target[r["episode_id"]] for r in records]


def failure_table(runs: dict, split: str, worst: int = 3) -> tuple[list[str], list[list[str]]]:
    """Per run on `split`: success with its Wilson interval and the wider one that counts episodes of
    one target as a cluster, how many targets failed at least once, and the most-failed targets."""
    head = ["agent", "task", "success", "95 % Wilson", "95 % by target", "targets failed", "most failed (failures/episodes)"]
    rows = []
    order = {task: i for i, (task, _) in enumerate(COLUMNS)}
    for (agent, s, task), recs in sorted(runs.items(), key=lambda kv: (order.get(kv[0][2], 99), kv[0][0])):
        if s != split:
            continue
        ok = [bool(r["success"]) for r in recs]
        tids = targets_of(recs, task, split)
        per: dict[str, list[int]] = {}
        for good, t in zip(ok, tids):
            per.setdefault(t, [0, 0])[1] += 1
            per[t][0] += not good
        failed = sorted(((f, n, t) for t, (f, n) in per.items() if f), key=lambda x: (-x[0], -x[0] / x[1], x[2]))
        wl, wh = metrics.wilson_interval(sum(ok), len(ok))
        cl, ch = metrics.clustered_wilson_interval(ok, tids)
        rows.append([agent, task, _fmt("success_rate", sum(ok) / len(ok)), f"{100 * wl:.1f}–{100 * wh:.1f} %",
                     f"{100 * cl:.1f}–{100 * ch:.1f} %", f"{len(failed)} of {len(per)}",
                     ", ".join(f"{t} {f}/{n}" for f, n, t in failed[:worst]) or "—"])
    return head, rows


def channel_table(runs: dict, split: str) -> tuple[list[str], list[list[str]]]:
    """Success on the tasks that span regions, by how many channels the episode's shortest route
    crosses (from the episodes file): where a distributed agent loses, at the handovers or inside a
    region. Each cell is successes / episodes (percent), one column per count the split has."""
    spanning = [task for task, _ in COLUMNS if TASKS[task].region is None]
    crossed = {task: {e["episode_id"]: len(e["channels_crossed"]) for e in episodes_for(task, split)} for task in spanning}
    present = sorted({n for by_episode in crossed.values() for n in by_episode.values()})
    head = ["agent", "task"] + [f"{n} channel{'s' * (n != 1)}" for n in present]
    rows = []
    for (agent, s, task), recs in sorted(runs.items(), key=lambda kv: (kv[0][2], kv[0][0])):
        if s != split or task not in crossed:
            continue
        tally = {n: [0, 0] for n in present}
        for r in recs:
            cell = tally[crossed[task][r["episode_id"]]]
            cell[0] += bool(r["success"])
            cell[1] += 1
        rows.append([agent, task] + [f"{k}/{n} ({100 * k / n:.0f} %)" if n else "—" for k, n in tally.values()])
    return head, rows


def _fmt(metric: str, v: float) -> str:
    return f"{100 * v:.1f} %" if metric.endswith("rate") else f"{v:.3f}"


def to_markdown(head, rows) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def to_csv(head, rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    w.writerows([[c.replace(" %", "%") for c in r] for r in rows])
    return buf.getvalue()


def to_latex(head, rows, caption: str) -> str:
    esc = lambda s: s.replace("%", r"\%").replace("†", r"$^\dagger$").replace("‡", r"$^\ddagger$").replace("—", "--").replace("_", r"\_")  # noqa: E731
    out = [r"\begin{table}[t]", r"\centering", f"\\caption{{{esc(caption)}}}",
           r"\begin{tabular}{l" + "r" * (len(head) - 1) + "}", r"\toprule",
           " & ".join(esc(h) for h in head) + r" \\", r"\midrule"]
    out += [" & ".join(esc(c) for c in r) + r" \\" for r in rows]
    out += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(out) + "\n"


def write_formats(stem: Path, head, rows, caption: str) -> list[str]:
    """One table as `stem`.md, .csv and .tex; the paths written."""
    paths = []
    for ext, text in (("md", to_markdown(head, rows)), ("csv", to_csv(head, rows)), ("tex", to_latex(head, rows, caption))):
        path = Path(f"{stem}.{ext}")
        path.write_text(text)
        paths.append(str(path))
    return paths


def bar_chart(runs: dict, split: str, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    agents = sorted({a for (a, s, _t) in runs if s == split})
    fig, ax = plt.subplots(figsize=(10, 4.2))
    width = 0.8 / max(1, len(agents) + 1)
    x = np.arange(len(COLUMNS))
    for k, agent in enumerate(agents):
        vals, lo, hi = [], [], []
        for task, _ in COLUMNS:
            recs = runs.get((agent, split, task)) or []
            n, s = len(recs), sum(bool(r["success"]) for r in recs)
            v = s / n if n else float("nan")
            a, b = metrics.wilson_interval(s, n) if n else (float("nan"), float("nan"))
            vals.append(v)
            lo.append(v - a)
            hi.append(b - v)
        ax.bar(x + k * width, vals, width, yerr=[lo, hi], capsize=3, label=agent)
    ax.bar(x + len(agents) * width, [PAPER_SUCCESS[t] for t, _ in COLUMNS], width, color="lightgrey",
           edgecolor="black", hatch="//", label=PAPER_ROW_NAME)
    ax.set_xticks(x + width * len(agents) / 2, [name for _, name in COLUMNS])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95 % Wilson interval)")
    ax.set_title(f"FactoryNav success rate, {SPLITS[split]}")
    ax.legend(fontsize=8, ncol=min(4, len(agents) + 1), loc="upper center", bbox_to_anchor=(0.5, -0.1), frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def build(results_files, out_dir: str | Path, require_complete: bool = True) -> dict:
    """Write every table (MD/CSV/LaTeX), the bar charts and LEADERBOARD.md into `out_dir`."""
    out = Path(out_dir)
    (out / "tables").mkdir(parents=True, exist_ok=True)
    runs, headers, rejected = collect(results_files, require_complete=require_complete)
    written, sections = [], []
    for split, split_name in SPLITS.items():
        for metric, metric_name in TABLE_METRICS.items():
            head, rows = table(runs, metric, split)
            stem = out / "tables" / f"{metric}_{split}"
            caption = f"FactoryNav {metric_name}, {split_name}"
            written += write_formats(stem, head, rows, caption)
            sections.append((caption, to_markdown(head, rows)))
        written.append(str(bar_chart(runs, split, out / "figures" / f"success_{split}.png")))
    head, rows = failure_table(runs, "heldout")
    caption = "Failures by target, held-out targets"
    written += write_formats(out / "tables" / "failures_heldout", head, rows, caption)
    failures = ["## " + caption, "",
                "A split's 100 episodes share about 40 targets, and the episodes of one target share its "
                "difficulty, so the Wilson interval, which counts episodes as independent, can be too narrow; "
                "the interval by target uses the effective sample size of episodes clustered by target "
                "(`metrics.clustered_wilson_interval`).", "", to_markdown(head, rows)]
    channel_sections = []
    for split, split_name in SPLITS.items():
        head, rows = channel_table(runs, split)
        channel_caption = f"Success by channels crossed, {split_name}"
        written += write_formats(out / "tables" / f"by_channels_{split}", head, rows, channel_caption)
        if rows:
            channel_sections += ["## " + channel_caption, "", "The full map's episodes by the number of channels their "
                                 "shortest route crosses (the episodes file's `channels_crossed`): successes / "
                                 "episodes.", "", to_markdown(head, rows)]
    page = ["# FactoryNav leaderboard", "",
            "Generated by `factorynav leaderboard` from the results files in `shipped/results/`; "
            "do not edit by hand. † marks privileged agents (they see the map and their pose); ‡ agents that see their pose and the target's position (no map). "
            "The paper's row is its Table I (it does not say which targets it scored).", ""]
    for caption, md in sections:
        page += [f"## {caption}", "", md]
    page += ["![success, held-out targets](figures/success_heldout.png)", ""] + failures + channel_sections + [
             "",
             "## Runs", "", "Verified: `factorynav verify FILE --record` re-ran that many of the file's episodes "
             "with the agent and checkpoint of its header and got the same records (for these very file bytes).", "",
             "| agent | version | task | split | episodes | checkpoint | code revision | date | machine | verified |",
             "|---|---|---|---|---:|---|---|---|---|---|"]
    for h in headers:
        n = len(runs[(agent_label(h), h["split"], h["task"])])
        v = h.get("verification")
        page.append(f"| {h['agent']['name']} | {h['agent']['version']} | {h['task']} | {h['split']} | {n} | "
                    f"{(h['agent']['checkpoint_hash'] or '—')[:12]} | {h['code_revision'][:12]} | {h['date'][:10]} | "
                    f"{machine_label(h)} | " + (f"✓ {len(v['episodes_verified'])} episodes" if v else "—") + " |")
    if rejected:
        page += ["", "## Rejected results files", ""] + [f"- {r}" for r in rejected]
    (out / "LEADERBOARD.md").write_text("\n".join(page) + "\n")
    written.append(str(out / "LEADERBOARD.md"))
    return {"written": written, "rejected": rejected, "runs": runs, "headers": headers}
