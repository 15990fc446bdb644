"""Leaderboard: the cross-validated evaluation of each model on the built-in data, one table.

    python experiments/leaderboard.py                          (krr, rff, gp, node, eflow; 3 folds)
    python experiments/leaderboard.py --models krr,gp --folds 9 trainer.max_epochs=100
    python -m smashg_torch.data.lasa --out data/lasa && python experiments/leaderboard.py --data data/lasa --models krr --folds 7 --out runs/leaderboard_lasa

Runs the cross-validation of ``smashg_torch.evaluate`` in-process for every model (the same configs, so any extra
``key=value`` Hydra override applies to all), writes each report to ``OUT/<model>/`` and
prints one markdown row per model, for the README; the table also goes to
``OUT/leaderboard.md`` and ``OUT/leaderboard.json``. Besides the errors: whether rollouts
settle (three times the clip's length: the end against the real end poses' spread, and the
drift after the clip's length) and, for hands, the rollouts' validity (palm rigidity against
the held-out clips', the IK fit's joint-limit violation, the encode/decode mismatch). A model that is not available yet (no
implementation or no ``configs/model/<name>.yaml``) is listed as skipped.

``--data`` may be any dataset folder, e.g. the LASA development shapes (a ``state`` dataset in
mm, ``smashg_torch.data.lasa``); only the default folder is filled with the built-in data when
absent, any other must exist. (On LASA the evaluation is ``smashg_torch.evaluate``'s: one
model per shape, recognition among all shapes; ``experiments/lasa_benchmark.py`` is the
per-shape LASA benchmark against the study's kernel ridge.)
"""
from __future__ import annotations

import argparse
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from smashg_torch.errors import ConfigError, SmashgError  # noqa: E402
from smashg_torch.analysis.crossval import evaluate_config  # noqa: E402
from smashg_torch.config import compose  # noqa: E402
from smashg_torch.fileio import atomic_write, write_json  # noqa: E402

DEFAULT_MODELS = "krr,rff,gp,node,eflow"
DEFAULT_DATA = "package:camera"  # the built-in data as the camera sees it (shipped); data/builtin: the generator


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python experiments/leaderboard.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", default=DEFAULT_MODELS, help=f"comma-separated model names (default: {DEFAULT_MODELS})")
    p.add_argument("--folds", type=int, default=3, help="cross-validation folds (default: 3; 0 for leave-one-clip-out)")
    p.add_argument("--k", type=int, default=5, help="horizon of the k-step error (default: 5)")
    p.add_argument("--data", default=DEFAULT_DATA,
                   help=f"dataset (default: {DEFAULT_DATA}, the shipped camera data; data/builtin, the generator, is made if absent; any other folder must exist)")
    p.add_argument("--out", default="runs/leaderboard", help="output folder (default: runs/leaderboard)")
    p.add_argument("overrides", nargs="*", help="extra Hydra overrides for every model, e.g. trainer.max_epochs=50")
    return p.parse_args(argv)


def _model_available(name: str) -> str | None:
    """None if the model can be used, else why not."""
    from smashg_torch.dynamics import model_class
    from smashg_torch.config import CONFIG_DIR

    try:
        model_class(name)
    except ConfigError as exc:
        return str(exc)
    if not (CONFIG_DIR / "model" / f"{name}.yaml").is_file():
        return f"no configs/model/{name}.yaml"
    return None


def _f(v, fmt="{:.2f}"):
    return "n/a" if v is None else fmt.format(v)


def leaderboard_table(entries: list[dict]) -> str:
    done = [e for e in entries if e["status"] == "ok"]
    u = done[0]["units"] if done else "mm"
    k = done[0]["k"] if done else 5
    hands = any(e.get("validity") for e in done)
    head = (f"| model | one-step ({u}) | {k}-step ({u}) | rollout DTW ({u}) | final pose ({u}) | recognition | "
            f"3x-length end / end spread | drift ({u}) |")
    if hands:
        head += " palm rigidity vs real | IK limits (deg) | encode(decode) |"
    head += " fit s/model |"
    lines = [head, "|---|" + "---:|" * (head.count("|") - 2)]
    for e in entries:
        if e["status"] != "ok":
            lines.append(f"| {e['model']} | {e['status']}: {e['reason']} |" + " |" * (head.count("|") - 3))
            continue
        o = e["overall"]
        settle = (f"{_f(o.get('end_long'))} / {_f(o.get('end_spread'))}" if o.get("end_long") is not None else "n/a")
        row = (f"| {e['model']} | {_f(o.get('one_step'))} | {_f(o.get('k_step'))} | {_f(o.get('dtw'))} | "
               f"{_f(o.get('final'))} | {_f(e['accuracy'], '{:.0%}')} | {settle} | {_f(o.get('drift'))} |")
        if hands:
            v = e.get("validity") or {}
            r, s_ = v.get("rollouts", {}), v.get("real", {})
            ratio = (r["palm_mm"] / s_["palm_mm"]) if r.get("palm_mm") and s_.get("palm_mm") else None
            row += (f" {_f(r.get('palm_mm'))} / {_f(s_.get('palm_mm'))} mm ({_f(ratio, '{:.2f}x')}) | "
                    f"{_f(r.get('limit_deg'), '{:.1f}')} (real {_f(s_.get('limit_deg'), '{:.1f}')}) | {_f(r.get('consistency'), '{:.0e}')} |")
        lines.append(row + f" {_f(e['fit_seconds_per_model'], '{:.2f}')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    if not models:
        print("error: --models is empty", file=sys.stderr)
        return 2
    if args.folds == 1 or args.folds < 0:
        print(f"error: --folds must be 0 (leave-one-clip-out) or >= 2, got {args.folds}", file=sys.stderr)
        return 2
    generate = Path(args.data) == Path("data/builtin")  # the generator's data is made when named and absent
    if not generate and args.data != "package:camera" and not (Path(args.data) / "dataset.json").is_file():
        print(f"error: {args.data}: no dataset here (no dataset.json); make one first, e.g. "
              f"python -m smashg_torch.data.lasa --out {args.data}", file=sys.stderr)
        return 2
    out = Path(args.out)
    folds = "null" if args.folds == 0 else str(args.folds)
    entries = []
    for name in models:
        entry = {"model": name}
        why = _model_available(name)
        if why:
            entries.append(entry | {"status": "skipped", "reason": why})
            print(f"{name}: skipped ({why})", file=sys.stderr)
            continue
        t0 = time.perf_counter()
        try:
            cfg = compose("evaluate", [f"model={name}", f"folds={folds}", f"k={args.k}", f"data.path={args.data}", f"data.generate={str(generate).lower()}",
                                       f"out={out / name}", *args.overrides])
            result = evaluate_config(cfg)[0]
        except SmashgError as exc:
            entries.append(entry | {"status": "failed", "reason": str(exc)})
            print(f"{name}: failed ({exc})", file=sys.stderr)
            continue
        except Exception as exc:  # one broken model must not lose the others' rows
            traceback.print_exc()
            entries.append(entry | {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"})
            continue
        wall = time.perf_counter() - t0
        entries.append(entry | {
            "status": "ok", "units": result["units"], "k": result["k"], "folds": result["folds"],
            "overall": result["overall"], "accuracy": result["recognition"]["accuracy"],
            "recognition": result["recognition"]["method"],
            "fit_seconds_per_model": result["timing"]["fit_seconds_per_model"], "wall_seconds": wall,
            "validity": result.get("validity"),
        })
        print(f"{name}: done in {wall:.1f} s -> {out / name}/metrics.md", file=sys.stderr)
    table = leaderboard_table(entries)
    ok = [e for e in entries if e["status"] == "ok"]
    notes = ""
    if ok:
        base = ok[0]["overall"].get("one_step_static")
        notes = (f"\n\n{ok[0]['folds']}-fold cross-validation per gesture on `{args.data}`; the no-motion one-step "
                 f"baseline is {_f(base)} {ok[0]['units']}. Recognition: " +
                 ", ".join(f"{e['model']} by {e['recognition'].replace('_', '-')}" for e in ok) + ". Wall: " +
                 ", ".join(f"{e['model']} {e['wall_seconds']:.0f} s" for e in ok) + ".")
    atomic_write(out / "leaderboard.md", lambda tmp: Path(tmp).write_text(table + notes + "\n"))
    write_json(out / "leaderboard.json", entries)
    print(table + notes)
    return 1 if any(e["status"] == "failed" for e in entries) else 0


if __name__ == "__main__":
    sys.exit(main())
