"""The leaderboard as a static site: plain HTML and PNGs that open from disk (no server, no CDN).

    site/index.html           Table I layout beside the paper's row, SPL and collision tables for both
                              scored splits, success bars with 95 % intervals, the route picture and
                              training curves when given, episode videos when given, how to submit
    site/agents/<slug>.html   one page per agent: every run's results header (version, checkpoint
                              hash, code revision, date), its cells, success against geodesic length

Built only from what `tables.build` read (the validated results files), like every other table.
"""

from __future__ import annotations

import html
import re
import shutil
from pathlib import Path

from factorynav.benchmark import metrics
from factorynav.leaderboard import tables

CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0 1.4em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.7em; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.paper td { background: #f1f1f1; font-style: italic; }
img { max-width: 100%; } code, pre { background: #f6f6f6; } pre { padding: 0.7em; overflow-x: auto; }
"""

SUBMIT = """<h2 id="submit">How to submit</h2>
<p>Evaluate your agent on every task and both scored splits (fixed episodes, deterministic for a seed),
check the files, and open a pull request that adds them under <code>shipped/results/&lt;agent&gt;/</code>:</p>
<pre>factorynav benchmark --agent my_pkg.my_module:MyAgent --workers 2 --results-dir shipped/results
factorynav validate --complete shipped/results/my_pkg.my_module_MyAgent/*.jsonl
factorynav verify shipped/results/my_pkg.my_module_MyAgent/FactoryNav-Region1-v0-heldout-seed0.jsonl
factorynav leaderboard      # rebuilds LEADERBOARD.md, the tables and this site</pre>
<p>Validation re-derives every record from the task (success, arrival radius, step limit, SPL) and the
shipped episodes (their hash, ids and geodesics); verification re-runs a sample of episodes with the
agent and checkpoint named in the header and compares them record by record.</p>
"""


def slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", label).strip("_") or "agent"


def _page(title: str, body: str, root: str = "") -> str:
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{CSS}</style></head><body>\n<p><a href=\"{root}index.html\">FactoryNav leaderboard</a></p>\n"
            f"{body}\n</body></html>\n")


def _table_html(head: list[str], rows: list[list[str]], metric: str, split: str, link=None) -> str:
    out = [f'<table data-metric="{metric}" data-split="{split}"><thead><tr>']
    out += [f"<th>{html.escape(h)}</th>" for h in head]
    out.append("</tr></thead><tbody>")
    for row in rows:
        paper = row[0] == tables.PAPER_ROW_NAME
        out.append('<tr class="paper">' if paper else "<tr>")
        name = html.escape(row[0])
        if link and not paper:
            name = f'<a href="{link(row[0])}">{name}</a>'
        out.append(f'<td data-agent="{html.escape(row[0])}">{name}</td>')
        for (task, _), cell in zip(tables.COLUMNS, row[1:]):
            out.append(f'<td class="num" data-task="{task}">{html.escape(cell)}</td>')
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _geodesic_figure(runs: dict, label: str, path: Path) -> Path | None:
    """Success rate against the episode's geodesic length (5 m bins), per scored split."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6, 3.2))
    drawn = False
    for split, name in tables.SPLITS.items():
        recs = [r for (a, s, _t), rs in runs.items() if a == label and s == split for r in rs]
        if not recs:
            continue
        geo = np.array([r["geodesic_distance"] for r in recs])
        ok = np.array([bool(r["success"]) for r in recs])
        edges = np.arange(0, geo.max() + 5, 5.0)
        idx = np.digitize(geo, edges) - 1
        xs = [edges[i] + 2.5 for i in range(len(edges) - 1) if (idx == i).any()]
        ys = [ok[idx == i].mean() for i in range(len(edges) - 1) if (idx == i).any()]
        ax.plot(xs, ys, marker="o", label=name)
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xlabel("geodesic length of the episode (m, 5 m bins)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def build_site(built: dict, out_dir: str | Path, figures: dict[str, str | Path] | None = None,
               videos: list[str | Path] = ()) -> Path:
    """Write the site into `out_dir` from `tables.build(...)`'s result; `figures` maps a caption to a
    PNG to show on the front page (bars, route, curves), `videos` are MP4s to embed. Returns index.html."""
    out = Path(out_dir)
    if out.exists():
        shutil.rmtree(out)  # a rebuilt site never keeps pages of agents that left the board
    (out / "agents").mkdir(parents=True)
    (out / "figures").mkdir()
    runs, headers = built["runs"], built["headers"]
    labels = sorted({a for (a, _s, _t) in runs})
    link = lambda label: f"agents/{slug(label)}.html"  # noqa: E731
    body = ["<h1>FactoryNav leaderboard</h1>",
            "<p>Map-less visual navigation of a mobile robot in a four-region factory (RGB-D, the target's "
            "polar coordinates, continuous velocity). Rows are agents; † marks privileged agents (they see "
            "the map and their pose), ‡ agents that see their pose and the target's position but no map. "
            "The paper's row is its Table I. 95 % Wilson intervals are in the bar charts; the failures table "
            "counts failed episodes by target, with an interval that treats a target's episodes as a cluster. "
            '<a href="#submit">How to submit</a>.</p>']
    for split, split_name in tables.SPLITS.items():
        for metric, metric_name in tables.TABLE_METRICS.items():
            head, rows = tables.table(runs, metric, split)
            body.append(f"<h2>{html.escape(metric_name[0].upper() + metric_name[1:])}, {html.escape(split_name)}</h2>")
            body.append(_table_html(head, rows, metric, split, link))
    head, rows = tables.failure_table(runs, "heldout")
    body.append("<h2>Failures by target, held-out targets</h2><table class=\"failures\"><thead><tr>"
                + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr></thead><tbody>"
                + "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
                + "</tbody></table>")
    for caption, src in (figures or {}).items():
        src = Path(src)
        if src.is_file():
            shutil.copyfile(src, out / "figures" / src.name)
            body.append(f"<h2>{html.escape(caption)}</h2><img src=\"figures/{src.name}\" alt=\"{html.escape(caption)}\">")
    if videos:
        (out / "videos").mkdir()
        body.append("<h2>Episodes</h2>")
        for v in map(Path, videos):
            shutil.copyfile(v, out / "videos" / v.name)
            body.append(f"<figure><video controls width=\"640\" src=\"videos/{v.name}\"></video>"
                        f"<figcaption>{html.escape(v.stem)}</figcaption></figure>")
    body.append("<h2>Agents</h2><ul>" + "".join(
        f'<li><a href="{link(a)}">{html.escape(a)}</a></li>' for a in labels) + "</ul>")
    body.append(SUBMIT)
    (out / "index.html").write_text(_page("FactoryNav leaderboard", "\n".join(body)))

    for label in labels:
        mine = [h for h in headers if tables.agent_label(h) == label]
        rows = []
        for h in sorted(mine, key=lambda h: (h["split"], h["task"])):
            recs = runs[(label, h["split"], h["task"])]
            ok = [bool(r["success"]) for r in recs]
            lo, hi = metrics.wilson_interval(sum(ok), len(recs))
            clo, chi = metrics.clustered_wilson_interval(ok, tables.targets_of(recs, h["task"], h["split"]))
            a = h["agent"]
            rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in (
                h["task"], h["split"], len(recs), f"{100 * metrics.success_rate(recs):.1f} % [{100 * lo:.0f}, {100 * hi:.0f}]",
                f"[{100 * clo:.0f}, {100 * chi:.0f}]",
                f"{metrics.spl(recs):.3f}", f"{100 * metrics.collision_rate(recs):.1f} %", a["version"],
                (a.get("checkpoint_hash") or "—")[:16], h["code_revision"][:12], h["date"][:10], tables.machine_label(h),
                f"✓ {len(h['verification']['episodes_verified'])} episodes" if h.get("verification") else "—")) + "</tr>")
        spec = mine[0]["agent"]
        page = [f"<h1>{html.escape(label)}</h1>",
                f"<p>agent <code>{html.escape(spec['name'])}</code>, spec <code>{html.escape(str(spec.get('spec', spec['name'])))}</code>, "
                f"version {html.escape(str(spec['version']))}, kwargs <code>{html.escape(str(spec.get('kwargs', {})))}</code></p>",
                '<table class="runs"><thead><tr>' + "".join(f"<th>{c}</th>" for c in (
                    "task", "split", "episodes", "success [95 % CI]", "95 % CI by target", "SPL", "collisions", "version",
                    "checkpoint hash", "code revision", "date", "machine", "verified")) + "</tr></thead><tbody>" + "".join(rows) + "</tbody></table>"]
        fig = _geodesic_figure(runs, label, out / "agents" / f"{slug(label)}_geodesic.png")
        if fig:
            page.append(f'<h2>Success against geodesic length</h2><img src="{fig.name}" alt="success against geodesic length">')
        (out / "agents" / f"{slug(label)}.html").write_text(_page(label, "\n".join(page), root="../"))
    return out / "index.html"
