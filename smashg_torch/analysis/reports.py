"""The cross-validation report: markdown tables, the summary line, the files.

In: the metrics of :func:`smashg_torch.analysis.crossval.cross_validate`. Out: markdown
(:func:`metrics_table`, :func:`report_markdown` ...) and, by :func:`write_report`,
``metrics.json``, ``metrics.md``, ``confusion.png`` (and ``config.yaml``) in one folder.
"""
from __future__ import annotations

import math
from pathlib import Path

from ..fileio import atomic_write, write_json

COLUMNS = {"one_step": "one-step", "one_step_static": "no-motion", "k_step": "{k}-step", "rollout": "rollout",
           "dtw": "rollout DTW", "final": "final pose"}


def _fmt(v, pct=False) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{100 * v:.0f}%" if pct else f"{v:.2f}"


def metrics_table(result: dict) -> str:
    """Markdown table: one row per gesture and one for all clips."""
    u, k = result["units"], result["k"]
    keys = [key for key in COLUMNS if key in result["overall"]]
    head = "| gesture | clips | " + " | ".join(f"{COLUMNS[key].format(k=k)} ({u})" for key in keys) + " | recognised |"
    lines = [head, "|---|---:|" + "---:|" * len(keys) + "---:|"]
    rows = list(result["per_gesture"].items()) + [("**all**", result["overall"])]
    for g, m in rows:
        cells = " | ".join(_fmt(m.get(key)) for key in keys)
        lines.append(f"| {g} | {m['clips']} | {cells} | {_fmt(m['recognition_accuracy'], pct=True)} |")
    return "\n".join(lines)


def settle_table(result: dict) -> str:
    """Markdown table of the long-rollout measures per gesture."""
    u = result["units"]
    if "end_long" not in result["overall"]:
        return ""
    lines = [f"| gesture | 3x end ({u}) | end spread ({u}) | drift ({u}) |", "|---|---:|---:|---:|"]
    for g, m in list(result["per_gesture"].items()) + [("**all**", result["overall"])]:
        lines.append(f"| {g} | {_fmt(m.get('end_long'))} | {_fmt(m.get('end_spread'))} | {_fmt(m.get('drift'))} |")
    return "\n".join(lines)


def summary_line(result: dict) -> str:
    r, t = result["recognition"], result["timing"]
    how = "highest log-likelihood" if r["method"] == "likelihood" else "lowest one-step error"
    return (f"recognition ({how}): {_fmt(r['accuracy'], pct=True)} of {r['clips']} held-out clips "
            f"(chance {_fmt(r['chance'], pct=True)}); {result['folds']} folds, {t['models_fitted']} models fitted "
            f"in {t['fit_seconds']:.1f} s ({t['fit_seconds_per_model']:.2f} s each), wall {t['wall_seconds']:.1f} s"
            + (f"; {result['overall']['diverged']} rollouts diverged (their means show as n/a)" if result["overall"]["diverged"] else ""))


def confusion_markdown(result: dict) -> str:
    r = result["recognition"]
    lines = ["| true \\ recognised | " + " | ".join(r["labels"]) + " |", "|---|" + "---:|" * len(r["labels"])]
    for g, row in zip(r["labels"], r["confusion"]):
        lines.append(f"| {g} | " + " | ".join(str(v) for v in row) + " |")
    return "\n".join(lines)


def report_markdown(result: dict) -> str:
    m = result["model"]
    params = ", ".join(f"{k}={v}" for k, v in m["params"].items()) or "defaults"
    scheme = "leave-one-clip-out" if result["leave_one_out"] else f"{result['folds']}-fold"
    return f"""# Cross-validated evaluation: {m['name']}

Dataset `{result['dataset']}` ({result['kind']}), model `{m['name']}` ({params}); {scheme} per
gesture: fold j holds out clip j of every gesture and fits one model per gesture on the rest.
Errors in {result['units']} ({'mean per-joint distance of wrist-centred keypoints' if result['units'] == 'mm' else 'Euclidean distance of raw states'}):
*one-step* from each true frame to the next; *no-motion* predicting no change; *{result['k']}-step*
{result['k']} steps of the model from every valid frame; *rollout DTW* and *final pose* from the
clip's own first frame, as many steps as the clip has. *Settling*: the same rollout run three
times as long; its last frame against the mean real end pose of the gesture's training clips
(*3x end*), their own spread around that mean (*end spread*), and how far it moved between
the clip's length and three times it (*drift*).

{metrics_table(result)}

{settle_table(result)}

{summary_line(result)}.

{confusion_markdown(result)}

![confusion matrix](confusion.png)
{validity_markdown(result)}"""


def validity_markdown(result: dict) -> str:
    v = result.get("validity")
    if not v:
        return ""
    from .validity import markdown_table

    return f"""
## Hand validity of the rollouts

Each scored rollout against its held-out clip (palm rigidity and bone-length change in mm,
the IK fit's joint-limit violation, `encode(decode(z))` mismatch), beside the held-out clips
themselves (the data's own jitter):

{markdown_table({"held-out clips": v["real"], "rollouts": v["rollouts"]})}
"""


def write_report(result: dict, out: str | Path, config_yaml: str | None = None) -> dict[str, Path]:
    """Write metrics.json, metrics.md, confusion.png (and config.yaml) into ``out``, each atomically."""
    from .recognition import plot_confusion

    out = Path(out)
    r = result["recognition"]
    files = {"confusion": plot_confusion(r["confusion"], r["labels"], out / "confusion.png",
                                         title=f"{result['model']['name']}, {r['method'].replace('_', '-')}")}
    files["markdown"] = atomic_write(out / "metrics.md", lambda tmp: Path(tmp).write_text(report_markdown(result)))
    if config_yaml is not None:
        files["config"] = atomic_write(out / "config.yaml", lambda tmp: Path(tmp).write_text(config_yaml))
    # metrics.json last: when it is there, the rest of the report is too
    files["metrics"] = write_json(out / "metrics.json", result, allow_nan=False)
    return files
