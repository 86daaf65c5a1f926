"""The files a report writes from its sections' results: report.json, report.md, report.html,
td_samples.npz and the figures, all into the staging folder, then swapped in."""

from __future__ import annotations

import json

import numpy as np

from common.outputs import StagedOutput

from .config import ReportConfig
from .figures import figures
from .model import Report
from .render import build_doc

# -- outputs --------------------------------------------------------------------------------


def write_outputs(cfg: ReportConfig, staged: StagedOutput, report: Report, paper: dict, tele: dict) -> None:
    """Everything into the staging folder, then swapped in (see common.outputs)."""
    with staged as tmp:
        arrays = {}
        for name in paper:
            key = name.replace(":", "_")
            arrays[f"td_paper__{key}"] = paper[name]
            arrays[f"td_telescoping__{key}"] = np.concatenate(tele[name].deltas)
            arrays[f"td_telescoping_lengths__{key}"] = np.array([len(d) for d in tele[name].deltas])
            arrays[f"v0__{key}"] = tele[name].v0
            arrays[f"returns__{key}"] = tele[name].returns
        np.savez_compressed(tmp / "td_samples.npz", **arrays)
        data = report.to_dict()
        report.fields["figures"] = data["figures"] = figures(tmp, data, paper)
        (tmp / "report.json").write_text(json.dumps(data, indent=2, default=_json_default, allow_nan=False) + "\n")
        doc = build_doc(data)
        (tmp / "report.md").write_text(doc.to_markdown())
        (tmp / "report.html").write_text(doc.to_html(tmp))


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.floating | np.integer | np.bool_):
        return o.item()
    raise TypeError(type(o).__name__)
