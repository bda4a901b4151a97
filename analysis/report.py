"""The report of ``python -m analysis all``: one folder, an ``index.html`` that embeds every
artifact with relative links only (no scripts, no CDN: it reads offline, and the folder can be
moved or zipped as it is)."""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path

from analysis.artifacts import TITLES, Output

_STYLE = """
body { font-family: sans-serif; max-width: 1500px; margin: 1.5em auto; padding: 0 1em; color: #222; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 2em; }
img { max-width: 100%; border: 1px solid #eee; }
table { border-collapse: collapse; font-size: 12px; margin: .6em 0; }
th, td { border: 1px solid #ccc; padding: 2px 6px; text-align: left; }
th { background: #f3f3f3; }
.caption, .files, .missing { font-size: 12px; color: #555; }
.missing { color: #a33; }
"""


def write_index(out: Path, made: Sequence[Output], missing: dict[str, str], source: str) -> Path:
    """``out/index.html`` with a section per artifact made and a line per one that could not be."""
    toc = "".join(f'<li><a href="#{o.name}">{html.escape(TITLES[o.name])}</a></li>' for o in made)
    toc += "".join(
        f'<li class="missing">{html.escape(TITLES[n])}: not made: {html.escape(why)}</li>'
        for n, why in missing.items()
    )
    sections = "".join(f'<h2 id="{o.name}">{html.escape(TITLES[o.name])}</h2>{o.html}' for o in made)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>LwH reproduction: analysis report</title>
<style>{_STYLE}</style></head><body>
<h1>LwH reproduction: analysis report</h1>
<p class="caption">From {html.escape(source)}. Every artifact's runs, seeds, commits and the runs left out
are in <a href="provenance.json">provenance.json</a>.</p>
<ul>{toc}</ul>
{sections}
</body></html>
"""
    path = out / "index.html"
    path.write_text(page)
    return path
