"""Per-epoch scoring shared by the tasks: predictions and `eval --json` outputs written per run,
then the eval-table layout built from those saved files (image-weighted average), so the table
is exactly what `flypose-data eval` and `eval-table` give on them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..io import atomic_write_bytes, write_json


def score_runs(folder: Path, name: str, iou_type: str, runs: list[tuple[str, str, bool, Path, list[dict]]],
               max_dets: Any = None):
    """`runs`: (key, display name, averaged, ground-truth file, results). Returns the table and
    each run's EvalResult by key."""
    import yaml

    from ..eval_table import format_markdown, run_suite
    from ..evaluate import evaluate

    folder.mkdir(parents=True, exist_ok=True)
    sets, results = [], {}
    for key, display, averaged, gt_file, preds in runs:
        pred_path = write_json(folder / f"predictions-{key}.json", preds)
        result = results[key] = evaluate(gt_file, pred_path, iou_type, max_dets=max_dets)
        write_json(folder / f"eval-{key}.json", result.to_dict(), indent=True)
        sets.append({"name": display, "from": f"eval-{key}.json", "average": averaged})
    suite: dict[str, Any] = {"name": name, "type": iou_type, "sets": sets}
    if max_dets is not None:
        suite["max_dets"] = max_dets
    atomic_write_bytes(folder / "table.yaml", yaml.safe_dump(suite, sort_keys=False).encode())
    table = run_suite(folder / "table.yaml")
    atomic_write_bytes(folder / "table.md", (format_markdown(table) + "\n").encode())
    write_json(folder / "table.json", table.to_dict(), indent=True)
    return table, results
