"""Metrics logs and training curves of `train.loop`: JSON lines and a PNG per task."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

import jax

METRICS_FILE = "metrics.jsonl"
CURVES_FILE = "curves.png"


class MetricsLog:
    """JSON-lines metrics of one task; written by process 0 only."""

    def __init__(self, path):
        self.path = Path(path)
        self.enabled = jax.process_index() == 0

    def records(self) -> list[dict]:
        """Every record written so far."""
        if not self.path.exists():
            return []
        with open(self.path) as f:
            return [json.loads(line) for line in f if line.strip()]

    def truncate_after(self, step: int) -> None:
        """Drops records of steps > `step` (those a resumed run will redo)."""
        if not self.enabled or not self.path.exists():
            return
        kept = [r for r in self.records() if r["step"] <= step]
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in kept))
        os.replace(tmp, self.path)

    def append(self, record: Mapping[str, Any]) -> None:
        """Appends one record (a JSON object with at least "kind" and "step")."""
        if self.enabled:
            with open(self.path, "a") as f:
                f.write(json.dumps(dict(record)) + "\n")


def plot_curves(records: list[dict], path, title: str) -> None:
    """PNG of training terms, validation losses and validation scores against step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    skip = ("step", "epoch", "seconds", "epoch_seconds", "nonfinite")
    is_loss = lambda name: "loss" in name or "l2" in name  # noqa: E731
    panels = (("train", "train", lambda name: True), ("val", "validation losses", is_loss),
              ("val", "validation scores", lambda name: not is_loss(name)))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for ax, (kind, label, keep) in zip(axes, panels):
        rows = [r for r in records if r["kind"] == kind]
        names = sorted({k for r in rows for k, v in r.items() if k not in skip and keep(k)
                        and isinstance(v, (int, float))})
        for name in names:
            points = [(r["step"], r[name]) for r in rows if r.get(name) is not None]
            ax.plot(*zip(*points), label=name, marker="." if kind == "val" else None)
        ax.set_xlabel("step")
        ax.set_title(f"{title}: {label}")
        ax.grid(alpha=0.3)
        if names:
            ax.legend(fontsize=7)
    fig.tight_layout()
    tmp = Path(path).with_name(Path(path).name + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)
