"""Export a learned vector field to ONNX and run it with onnxruntime.

    python -m smashg_torch.export --gesture ok --model krr [--checkpoints checkpoints]
                                  [--out PATH.onnx] [--float32] [--opset 17]
                                  [--rollout-steps N [--delta 1.0] [--solver euler]]

Two kinds of graph, a field and a whole rollout (described below, from
:mod:`smashg_torch.dynamics.onnx`).

The command writes ``field.onnx`` (``field_float32.onnx`` with ``--float32``; ``rollout_<solver>
_<steps>[_float32].onnx`` with ``--rollout-steps``) into the checkpoint folder
``<checkpoints>/<gesture>/<model>/``, and next to it ``<file>.onnx.json``: dim, model,
gesture, dtype, and the standardiser's mean and scale, so that a deployment can map raw
states ``x`` to ``z = (x - mean) / scale`` and back. The graph is written under a temporary
name and checked against torch; only a graph that passes the check is renamed to its name
(a failed check leaves nothing, and an earlier file of that name as it was). Any
:class:`~smashg_torch.dynamics.field.VectorField` exports: nothing here is specific to a model.

The graphs are made by torch's TorchScript-based exporter (``dynamo=False``): the newer
``torch.export`` one needs the ``onnxscript`` package, which this project does not depend on.
"""
from __future__ import annotations

import argparse
import json

from . import DEFAULT_MODEL
from .cli import ArgumentParser, user_errors
from .options import DEFAULT_OPSET, FIXED_SOLVERS, MAX_EXPORT_DELTA as MAX_DELTA, MAX_ROLLOUT_STEPS, module_doc

# the export code (torch, onnx: seconds to import) is imported once the command line has been read


def parse_args(argv=None):
    lib = module_doc("smashg_torch.dynamics.onnx")
    graphs = lib[lib.index("Two kinds of graph"):].split("\n\n", 2)  # defined once, in the library
    p = ArgumentParser(prog="python -m smashg_torch.export", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="\n\n".join(graphs[:2]) + "\n\n" + f"Limits (checked before any work): --rollout-steps <= {MAX_ROLLOUT_STEPS}, "
                              f"0 < --delta <= {MAX_DELTA:g}; --out must be a file name in a writable folder.")
    p.add_argument("--gesture", required=True, help="the gesture the model was trained on (e.g. ok, thumbs-up, all)")
    p.add_argument("--model", default=DEFAULT_MODEL, help=f"model name (default: {DEFAULT_MODEL})")
    p.add_argument("--checkpoints", default="checkpoints", help="checkpoint folder of train (default: checkpoints)")
    p.add_argument("--out", default=None, help="ONNX file to write (default: in the checkpoint folder)")
    p.add_argument("--float32", action="store_true", help="export in float32 (default: float64)")
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET, help=f"ONNX opset (default: {DEFAULT_OPSET})")
    p.add_argument("--rollout-steps", type=int, default=None,
                   help=f"export a whole rollout of this many fixed steps (at most {MAX_ROLLOUT_STEPS}) instead of the field")
    p.add_argument("--delta", type=float, default=1.0, help="step length of --rollout-steps (default: 1, the study's map)")
    p.add_argument("--solver", default="euler", choices=FIXED_SOLVERS, help="solver of --rollout-steps (default: euler)")
    return p.parse_args(argv)


@user_errors
def main(argv=None) -> None:
    args = parse_args(argv)
    from .dynamics.onnx import check_export_args, export_checkpoint, find_checkpoint

    check_export_args(args.delta, args.rollout_steps, args.out)
    folder = find_checkpoint(args.checkpoints, args.gesture, args.model)
    path, side, dev = export_checkpoint(folder, args.out, args.float32, args.opset, args.rollout_steps, args.delta, args.solver)
    kind = "field" if args.rollout_steps is None else f"{args.solver} rollout of {args.rollout_steps} steps"
    print(f"wrote {path} ({'float32' if args.float32 else 'float64'} {kind}, D={json.loads(side.read_text())['dim']}, "
          f"max |onnxruntime - torch| = {dev:.2g} on 16 random states)")
    print(f"wrote {side} (standardiser and metadata)")


if __name__ == "__main__":
    main()
