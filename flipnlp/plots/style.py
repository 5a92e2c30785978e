"""The figures' one style: a method's line, the bounds' line, saving as PNG and SVG."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from flipnlp.methods import Method


def method_style(method: Method) -> dict:
    """Line style of a method in every figure: its colour, dash and legend from :class:`Method`."""
    return {
        "color": method.color,
        "lw": 2.0 if method.is_ipopt else 1.6,
        "ls": method.linestyle,
        "label": method.legend,
    }


BOUND = {"color": "0.45", "lw": 0.9, "ls": ":"}


def save(fig, path: Path, formats=("png", "svg")) -> list[Path]:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for ext in formats:
        target = path.with_suffix(f".{ext}")
        fig.savefig(target, dpi=140)  # every figure lays itself out (tight or constrained): no second draw to crop
        written.append(target)
    plt.close(fig)
    return written
