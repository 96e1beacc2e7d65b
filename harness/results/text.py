"""Text helpers shared by the leaderboard and the report renderers."""

from __future__ import annotations

# Characters LaTeX treats specially in text, and how to write them (one pass per character, so an
# escape is never escaped again).
_LATEX = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def latex_escape(value: object) -> str:
    """``value`` as LaTeX text: every special character escaped."""
    return "".join(_LATEX.get(ch, ch) for ch in str(value))
