"""Tables rendered: GitHub markdown and LaTeX (no tabulate or jinja needed)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd


def markdown(df: pd.DataFrame, floats: str = "{:.3f}") -> str:
    """A GitHub markdown table of ``df`` (no tabulate needed)."""

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "" if np.isnan(v) else floats.format(v)
        return str(v).replace("|", "\\|").replace("\n", " ")

    head = "| " + " | ".join(map(str, df.columns)) + " |"
    rule = "|" + "|".join("---:" if pd.api.types.is_numeric_dtype(df[c]) else "---" for c in df.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join([head, rule, *body])


_TEX = {
    "σ_h": r"$\sigma_h$",
    "β": r"$\beta$",
    "γ": r"$\gamma$",
    "λ": r"$\lambda$",
    "τ": r"$\tau$",
    "–": "--",
    "·": r"$\cdot$",
    "§": r"\S",
}


def tex_escape(text: str) -> str:
    """Text for LaTeX: special characters escaped, the Greek letters used here as math."""
    out = []
    for ch in str(text):
        out.append(
            {"&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{", "}": r"\}"}.get(ch, ch)
        )
    s = "".join(out).replace("~", r"\textasciitilde{}").replace("^", r"\textasciicircum{}")
    for k, v in _TEX.items():
        s = s.replace(k.replace("_", r"\_"), v)
    return s


def latex(df: pd.DataFrame, caption: str, label: str) -> str:
    """A booktabs table of ``df`` with ``caption``."""
    spec = "l" * len(df.columns)
    lines = [
        r"\begin{table}[t]",
        r"\centering\small",
        rf"\begin{{tabular}}{{{spec}}}",
        r"\toprule",
        " & ".join(tex_escape(c) for c in df.columns) + r" \\",
        r"\midrule",
    ]
    for row in df.itertuples(index=False):
        lines.append(
            " & ".join(tex_escape(v if not isinstance(v, float) else f"{v:.3g}") for v in row) + r" \\"
        )
    lines += [
        r"\bottomrule",
        r"\end{tabular}",
        rf"\caption{{{tex_escape(caption)}}}",
        rf"\label{{{label}}}",
        r"\end{table}",
    ]
    return "\n".join(lines) + "\n"
