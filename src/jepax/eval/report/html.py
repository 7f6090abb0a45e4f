"""`report.html`: the report as one self-contained page (opens from the file system, no server).

Same content as report.md (rendered with Python-Markdown's tables extension, so every number on
the page is the Markdown's, which is report.json's), every figure inlined as a data URI, the
control rollouts (``eval/videos/*.gif``) of the scenarios several runs recorded shown side by
side per scenario, and a provenance block (runs, commits, the command, the protocol). No
script: nothing to fail in a browser console.
"""

from __future__ import annotations

import base64
import html
import json
import re
import sys
import time
from collections import defaultdict
from pathlib import Path

from jepax.atomic import write_text_atomic
from jepax.eval.report.labels import ARM_LABEL

CSS = """
body { font: 15px/1.45 system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em;
       color: #1d1d1f; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 13px; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: left; }
th { background: #f2f2f4; }
img { max-width: 100%; }
figure { display: inline-block; margin: 0.4em; text-align: center; }
figcaption { font-size: 12px; color: #555; }
pre { background: #f6f6f8; padding: 0.8em; overflow-x: auto; font-size: 12px; }
code { font-size: 90%; }
"""


def _data_uri(path: Path) -> str:
    mime = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg"}[path.suffix.lower()]
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode()}"


def _inline_images(body: str, root: Path) -> str:
    """``<img src="figures/x.png">`` -> the file as a data URI (a missing file raises)."""

    def repl(m: re.Match) -> str:
        src = html.unescape(m.group(2))
        if src.startswith("data:"):
            return m.group(0)
        path = (root / src).resolve()
        if not path.is_file():
            raise FileNotFoundError(f"report.html: figure {src} not found under {root}")
        return f"{m.group(1)}{_data_uri(path)}{m.group(3)}"

    return re.sub(r'(<img [^>]*src=")([^"]+)(")', repl, body)


def rollouts_section(runs: list[dict]) -> str:
    """Rollout GIFs of the scenarios more than one run recorded, one row per scenario."""
    by_scenario: dict[str, list[tuple[str, Path]]] = defaultdict(list)
    for r in runs:
        videos = Path(r["dir"]) / "eval" / "videos"
        name = f"{ARM_LABEL.get(r['arm'], r['arm'])} (seed {r['seed']})"
        for gif in sorted(videos.glob("*.gif")) if videos.is_dir() else []:
            by_scenario[gif.stem].append((name, gif))
    shared = {k: v for k, v in sorted(by_scenario.items()) if len(v) > 1}
    if not shared:
        return ""
    parts = [
        "<h2>Control rollouts, paired</h2>",
        "<p>The same scenario (start state, goal) for every run that recorded it: executed "
        "frames (left) beside the goal image (right) of each.</p>",
    ]
    for scenario, items in shared.items():
        figs = "".join(
            f'<figure><img src="{_data_uri(gif)}" alt="{html.escape(name)} {scenario}">'
            f"<figcaption>{html.escape(name)}</figcaption></figure>"
            for name, gif in items
        )
        parts.append(f"<h3>{html.escape(scenario)}</h3><div>{figs}</div>")
    return "\n".join(parts)


def provenance_section(runs: list[dict], numbers: dict) -> str:
    rows = "".join(
        f"<tr><td>{html.escape(str(r['arm']))}</td><td>{r['seed']}</td>"
        f"<td><code>{html.escape(r['dir'])}</code></td>"
        f"<td><code>{html.escape(str(r.get('git_commit') or 'unknown'))}</code></td></tr>"
        for r in runs
    )
    protocol = {k: v for k, v in numbers.items() if k in ("protocol",)}
    if "lewm" in numbers and isinstance(numbers["lewm"], dict):
        protocol["lewm_protocol"] = numbers["lewm"].get("protocol")
    return (
        "<h2>Provenance</h2>"
        f"<p>Written {time.strftime('%Y-%m-%d %H:%M:%S')} by "
        f"<code>{html.escape(' '.join(['jepax', *sys.argv[1:]]))}</code>.</p>"
        "<table><tr><th>arm</th><th>seed</th><th>run</th><th>git commit</th></tr>"
        f"{rows}</table>"
        "<details><summary>Protocol (as in report.json)</summary><pre>"
        f"{html.escape(json.dumps(protocol, indent=2, default=str))}</pre></details>"
    )


def write_html(out: Path, md: str, numbers: dict, runs: list[dict]) -> Path:
    """Write ``out/report.html`` from the report's Markdown (figures relative to ``out``)."""
    import markdown

    body = markdown.markdown(md, extensions=["tables"], output_format="html")
    body = _inline_images(body, out)
    page = (
        "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width, initial-scale=1'>"
        f"<title>jepax report</title><style>{CSS}</style></head><body>\n"
        f"{body}\n{rollouts_section(runs)}\n{provenance_section(runs, numbers)}\n"
        "</body></html>\n"
    )
    write_text_atomic(out / "report.html", page)
    return out / "report.html"
