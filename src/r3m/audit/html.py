"""``report.html``: the audit as one self-contained page to browse (no server, no network).

The page holds the ranked pairs as JSON in a ``<script type="application/json">`` block
(every ``<`` escaped, so no text of the data can close the block or add markup) and a short
script that renders them with ``textContent`` into a table: a search box over id, prompt and
responses, sorting by any column, the prompt and both responses side by side. Above it: the
run's settings, a histogram of delta and, with injected flips, the detection curve, both
inline SVG drawn here.
"""

from __future__ import annotations

import html
import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

from r3m.losses import r3m_threshold

__all__ = ["HTML_ROWS", "delta_histogram", "detection_curve", "margin_histogram", "render_html"]

HTML_ROWS = 5000
"""Most pairs the page lists (the top of the ranking); suspects.jsonl has all."""

_WIDTH, _HEIGHT, _PAD = 460, 220, 36

_STYLE = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.3em} h2{font-size:1.1em;margin-top:1.4em}
.figs{display:flex;flex-wrap:wrap;gap:1.5em} figure{margin:0} figcaption{font-size:12px;color:#555}
table{border-collapse:collapse;width:100%}
th,td{border:1px solid #ddd;padding:4px 6px;vertical-align:top}
th{background:#f4f4f4;cursor:pointer;position:sticky;top:0;white-space:nowrap}
th.asc::after{content:" \\25B2"} th.desc::after{content:" \\25BC"}
td.text{white-space:pre-wrap;max-width:28em;font-size:12px}
td.num{text-align:right;font-variant-numeric:tabular-nums}
tr.injected td:first-child{border-left:4px solid #d62728}
#settings td{font-size:12px} #search{width:24em;padding:4px;margin:0.5em 0}
"""

_SCRIPT = """
const rows = JSON.parse(document.getElementById('rows').textContent);
const columns = JSON.parse(document.getElementById('columns').textContent);
const body = document.querySelector('#suspects tbody');
const search = document.getElementById('search');
const count = document.getElementById('count');
let key = 'rank', ascending = true;
function render() {
  const query = search.value.trim().toLowerCase();
  const shown = rows.filter(r => !query || [r.id, r.prompt, r.chosen, r.rejected]
      .some(v => String(v).toLowerCase().includes(query)));
  shown.sort((a, b) => {
    const x = a[key], y = b[key];
    const order = (typeof x === 'number' && typeof y === 'number') ? x - y
        : String(x).localeCompare(String(y));
    return ascending ? order : -order;
  });
  const fragment = document.createDocumentFragment();
  for (const r of shown) {
    const tr = document.createElement('tr');
    if (r.injected_flip) tr.className = 'injected';
    for (const c of columns) {
      const td = document.createElement('td');
      const v = r[c.key];
      td.className = c.text ? 'text' : 'num';
      td.textContent = (typeof v === 'number' && !Number.isInteger(v)) ? v.toFixed(3)
          : (v === null || v === undefined ? '' : String(c.key === 'rank' ? v + 1 : v));
      tr.appendChild(td);
    }
    fragment.appendChild(tr);
  }
  body.replaceChildren(fragment);
  count.textContent = shown.length + ' of ' + rows.length + ' pairs';
  document.querySelectorAll('#suspects th').forEach(th => {
    th.className = th.dataset.key === key ? (ascending ? 'asc' : 'desc') : '';
  });
}
document.querySelectorAll('#suspects th').forEach(th => th.addEventListener('click', () => {
  ascending = th.dataset.key === key ? !ascending : true;
  key = th.dataset.key;
  render();
}));
search.addEventListener('input', render);
render();
"""


def _json_block(element_id: str, value: Any) -> str:
    text = json.dumps(value, ensure_ascii=False).replace("<", "\\u003c")
    return f'<script type="application/json" id="{element_id}">{text}</script>'


def _axes(x_label: str, y_label: str) -> str:
    x0, y0, x1 = _PAD, _HEIGHT - _PAD, _WIDTH - 8
    return (
        f'<line x1="{x0}" y1="{y0}" x2="{x1}" y2="{y0}" stroke="#333"/>'
        f'<line x1="{x0}" y1="8" x2="{x0}" y2="{y0}" stroke="#333"/>'
        f'<text x="{(x0 + x1) / 2}" y="{_HEIGHT - 6}" text-anchor="middle" '
        f'font-size="11">{html.escape(x_label)}</text>'
        f'<text x="10" y="{y0 / 2}" font-size="11" transform="rotate(-90 10 {y0 / 2})" '
        f'text-anchor="middle">{html.escape(y_label)}</text>'
    )


def _svg(body: str, title: str) -> str:
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{_WIDTH}" height="{_HEIGHT}" '
        f'role="img" aria-label="{html.escape(title)}">{body}</svg>'
    )


def _ticks(low: float, high: float, axis: str) -> str:
    """Three labelled ticks (low, middle, high) on the x or y axis."""
    parts = []
    for share in (0.0, 0.5, 1.0):
        value = low + share * (high - low)
        label = f"{value:.3g}"
        if axis == "x":
            x = _PAD + share * (_WIDTH - 8 - _PAD)
            anchor = {0.0: "start", 1.0: "end"}.get(share, "middle")  # inside the frame
            parts.append(
                f'<text x="{x:.1f}" y="{_HEIGHT - _PAD + 13}" font-size="10" '
                f'text-anchor="{anchor}">{label}</text>'
            )
        else:
            y = (_HEIGHT - _PAD) - share * (_HEIGHT - _PAD - 8)
            parts.append(
                f'<text x="{_PAD - 3}" y="{y + 3:.1f}" font-size="10" '
                f'text-anchor="end">{label}</text>'
            )
    return "".join(parts)


def _bars(values: NDArray[np.float64], label: str, color: str, bins: int = 30) -> str:
    """Histogram bars of ``values`` with labelled axes (SVG elements)."""
    counts, edges = np.histogram(values, bins=bins)
    top = max(int(counts.max()), 1)
    width = (_WIDTH - 8 - _PAD) / bins
    bars = "".join(
        f'<rect x="{_PAD + i * width:.1f}" y="{(_HEIGHT - _PAD) - h:.1f}" '
        f'width="{max(width - 1, 1):.1f}" height="{h:.1f}" fill="{color}"/>'
        for i, h in enumerate(counts / top * (_HEIGHT - _PAD - 8))
    )
    return bars + _axes(label, "pairs") + _ticks(edges[0], edges[-1], "x") + _ticks(0, top, "y")


def delta_histogram(delta: NDArray[np.floating]) -> tuple[str, str]:
    """Inline SVG of the positive deltas' histogram (the zero ones are counted in words)
    and its caption."""
    values = np.asarray(delta, dtype=np.float64)
    positive = values[values > 0]
    zero = values.size - positive.size
    title = f"delta of the {positive.size} pairs with delta > 0 ({zero} pairs have delta = 0)"
    if not positive.size:
        return _svg(_axes("delta", "pairs"), title), title
    return _svg(_bars(positive, "delta", "#d62728"), title), title


def margin_histogram(margin: NDArray[np.floating], threshold: float) -> tuple[str, str]:
    """Inline SVG of the held-out margins' histogram with R^3M's threshold (pairs left of it
    have delta > 0) and its caption."""
    values = np.asarray(margin, dtype=np.float64)
    low, high = float(values.min()), float(values.max())
    body = _bars(values, "held-out margin r(chosen) - r(rejected)", "#7f7f7f")
    if high > low and low <= threshold <= high:
        x = _PAD + (threshold - low) / (high - low) * (_WIDTH - 8 - _PAD)
        body += (
            f'<line x1="{x:.1f}" y1="8" x2="{x:.1f}" y2="{_HEIGHT - _PAD}" stroke="#d62728" '
            'stroke-dasharray="4 3"/>'
        )
    title = f"held-out margins; dashed: the threshold log(1/lam - 1) = {threshold:.3g}"
    return _svg(body, title), title


def detection_curve(rank: NDArray[np.integer], truth: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Share of the injected flips found (recall) after reviewing the top 0, 1, ..., n pairs
    of the ranking: ``n + 1`` values from 0 to 1."""
    found = np.asarray(truth, dtype=bool)[np.argsort(rank, kind="stable")]
    total = max(int(found.sum()), 1)
    return np.concatenate([[0.0], np.cumsum(found) / total])


def _curve_svg(recall: NDArray[np.float64]) -> tuple[str, str]:
    n = recall.size - 1
    span_x, span_y = _WIDTH - 8 - _PAD, _HEIGHT - _PAD - 8
    step = max(1, n // 400)
    points = " ".join(
        f"{_PAD + i / n * span_x:.1f},{(_HEIGHT - _PAD) - recall[i] * span_y:.1f}"
        for i in [*range(0, n, step), n]
    )
    diagonal = (
        f'<line x1="{_PAD}" y1="{_HEIGHT - _PAD}" x2="{_PAD + span_x}" y2="8" '
        f'stroke="#999" stroke-dasharray="4 3"/>'
    )
    body = (
        f'<polyline points="{points}" fill="none" stroke="#1f77b4" stroke-width="2"/>'
        + diagonal
        + _axes("share of pairs reviewed, top first", "share of injected flips found")
        + _ticks(0, 1, "x")
        + _ticks(0, 1, "y")
    )
    title = "detection curve: injected flips found against pairs reviewed (dashed: random)"
    return _svg(body, title), title


def _figures(
    summary: dict[str, Any],
    rows: list[dict[str, Any]],
    delta: NDArray[np.floating],
    margin: NDArray[np.floating] | None,
) -> tuple[list[str], list[str]]:
    """The page's figures (delta histogram; margin histogram when ``margin`` is given; the
    detection curve when the audit injected flips) and its sentence on the injected flips."""
    hist, hist_title = delta_histogram(delta)
    figures = [f"<figure>{hist}<figcaption>{html.escape(hist_title)}</figcaption></figure>"]
    if margin is not None and np.size(margin):
        lam = float(summary["lam"])
        spread, spread_title = margin_histogram(margin, r3m_threshold(lam))
        figures.append(
            f"<figure>{spread}<figcaption>{html.escape(spread_title)}</figcaption></figure>"
        )
    lines = []
    if "detection" in summary:
        truth = np.array([row["injected_flip"] for row in rows], bool)
        ranks = np.array([row["rank"] for row in rows])
        curve, curve_title = _curve_svg(detection_curve(ranks, truth))
        figures.append(
            f"<figure>{curve}<figcaption>{html.escape(curve_title)}</figcaption></figure>"
        )
        d = summary["detection"]
        lines.append(
            f"Injected flips: {d['k']} pairs. AUROC {d['auroc']:.3f}, precision@{d['k']} "
            f"{d['precision_at_k']:.3f} (random {d['random_precision']:.3f})."
        )
    return figures, lines


def render_html(
    summary: dict[str, Any],
    rows: list[dict[str, Any]],
    delta: NDArray[np.floating],
    margin: NDArray[np.floating] | None = None,
) -> str:
    """The page for an audit's ``summary`` and ranked ``rows`` (full texts in ``prompt``,
    ``chosen``, ``rejected``), every pair's ``delta`` and (drawn when given) ``margin``."""
    columns: list[dict[str, Any]] = [
        {"key": "rank", "label": "rank"},
        {"key": "id", "label": "id"},
        {"key": "delta", "label": "delta"},
        {"key": "margin", "label": "margin"},
        {"key": "fold", "label": "fold"},
        {"key": "prompt", "label": "prompt (end)", "text": True},
        {"key": "chosen", "label": "chosen", "text": True},
        {"key": "rejected", "label": "rejected", "text": True},
    ]
    if rows and "label_quality" in rows[0]:
        columns.insert(4, {"key": "label_quality", "label": "label quality"})
    if summary.get("config", {}).get("inject_flips"):
        columns.insert(2, {"key": "injected_flip", "label": "injected"})
    shown = rows[:HTML_ROWS]
    figures, lines = _figures(summary, rows, delta, margin)
    settings = {
        "data": summary["data"],
        "pairs": summary["pairs"],
        "features": summary["features"],
        "preset": summary.get("preset"),
        "lambda": f"{summary['lam']:.4f} ({summary['lam_rule']})",
        "estimated corruption rate": f"{summary['corruption_estimate']:.1%}",
        "held-out agreement with the labels": f"{summary['heldout_accuracy']:.1%}",
        "flagged": f"{summary['flagged']} ({summary['sparsity']:.2%})",
        "seconds": f"{summary['seconds']:.1f}",
        **{f"config.{k}": v for k, v in summary["config"].items()},
    }
    table = "".join(
        f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(str(v))}</td></tr>"
        for k, v in settings.items()
        if v is not None
    )
    heads = "".join(f'<th data-key="{c["key"]}">{html.escape(c["label"])}</th>' for c in columns)
    limited = (
        f" The page lists the top {HTML_ROWS}; suspects.jsonl has all {len(rows)}."
        if len(rows) > HTML_ROWS
        else ""
    )
    title = f"Preference audit of {summary['data']}"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>{html.escape(title)}</title><style>{_STYLE}</style></head>
<body>
<h1>{html.escape(title)}</h1>
<p>{summary["pairs"]} pairs, most suspicious first: a large delta means the reward learned
from the other pairs prefers the <em>rejected</em> response. {" ".join(lines)}{limited}</p>
<div class="figs">{"".join(figures)}</div>
<details><summary>Settings</summary><table id="settings">{table}</table></details>
<h2>Pairs</h2>
<input id="search" type="search" placeholder="search id, prompt, responses" aria-label="search">
<span id="count"></span>
<table id="suspects"><thead><tr>{heads}</tr></thead><tbody></tbody></table>
{_json_block("columns", columns)}
{_json_block("rows", shown)}
<script>{_SCRIPT}</script>
</body></html>
"""
