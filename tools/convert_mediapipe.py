#!/usr/bin/env python
"""Convert MediaPipe's hand models (palm detector, hand landmarks) from TFLite to ONNX, once.

What it downloads
    ``pip download --no-deps mediapipe==0.10.21`` (the wheel for the running Python, ~36 MB,
    Apache-2.0). Nothing is installed: the wheel is a zip and the three models are read out of
    ``mediapipe/modules/``:

    ======================================================  ==========================  =========
    model in the wheel                                      converter                   ONNX file
    ======================================================  ==========================  =========
    palm_detection/palm_detection_full.tflite (192x192)     tf2onnx 1.17, opset 17 [1]  palm_detection_full.onnx
    hand_landmark/hand_landmark_full.tflite   (224x224)     tflite2onnx 0.4.1 [2]       hand_landmark_full.onnx
    hand_landmark/hand_landmark_lite.tflite   (224x224)     tflite2onnx 0.4.1 [2]       hand_landmark_lite.onnx
    ======================================================  ==========================  =========

    [1] ``python -m tf2onnx.convert --tflite X.tflite --output X.onnx --opset 17``; needs
        ``tensorflow-cpu`` (for the conversion only). The ONNX input stays NHWC [1,192,192,3].
        tflite2onnx fails on this model (IndexError in its layout pass).
    [2] ``tflite2onnx.convert(X.tflite, X.onnx)``, no TensorFlow needed, opset 11. It turns
        the input into NCHW [1,3,224,224]. The estimator reads the layout from the model.

Run it in a side virtual environment, never in the project's (TensorFlow pins and pulls a
lot)::

    python3.11 -m venv /tmp/convvenv
    /tmp/convvenv/bin/pip install tflite2onnx==0.4.1 tf2onnx==1.17.0 tensorflow-cpu
    /tmp/convvenv/bin/python tools/convert_mediapipe.py            # writes smashg_torch/pose/models/
    /tmp/convvenv/bin/python tools/convert_mediapipe.py --verify   # also compares ORT with TFLite

It writes the three .onnx files, ``SHA256SUMS`` (of the ONNX files; ``sha256sum -c
SHA256SUMS`` inside the folder checks them) and ``SOURCE_SHA256SUMS`` (of the TFLite files
they came from) into ``smashg_torch/pose/models/``. ``--verify`` (needs
onnxruntime in the side environment too) runs each ONNX model under onnxruntime and the
TFLite original under ``tf.lite.Interpreter`` on the same random input and prints the max
absolute difference per output (about 1e-4 is expected).

The output is reproducible byte for byte (same converter versions): the converters run with
a fixed hash seed, generated constant names are renumbered and the weights sorted.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

MEDIAPIPE_VERSION = "0.10.21"
REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO / "smashg_torch" / "pose" / "models"

#: onnx name -> (path inside the wheel, converter)
MODELS = {
    "palm_detection_full.onnx": ("mediapipe/modules/palm_detection/palm_detection_full.tflite", "tf2onnx"),
    "hand_landmark_full.onnx": ("mediapipe/modules/hand_landmark/hand_landmark_full.tflite", "tflite2onnx"),
    "hand_landmark_lite.onnx": ("mediapipe/modules/hand_landmark/hand_landmark_lite.tflite", "tflite2onnx"),
}


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def download_wheel(dest: Path) -> Path:
    """pip-download the mediapipe wheel (no dependencies) into ``dest``; return its path."""
    subprocess.run(
        [sys.executable, "-m", "pip", "download", "--no-deps", f"mediapipe=={MEDIAPIPE_VERSION}", "-d", str(dest)],
        check=True,
    )
    wheels = sorted(dest.glob(f"mediapipe-{MEDIAPIPE_VERSION}-*.whl"))
    if not wheels:
        raise SystemExit(f"pip download left no mediapipe-{MEDIAPIPE_VERSION} wheel in {dest}")
    return wheels[0]


def convert(tflite: Path, onnx_out: Path, converter: str) -> None:
    """Run one converter in a subprocess; a fixed hash seed keeps the converters' node naming
    (and so the output bytes) the same from run to run."""
    onnx_out.unlink(missing_ok=True)  # tflite2onnx will not overwrite
    if converter == "tflite2onnx":
        cmd = [sys.executable, "-c", "import sys, tflite2onnx; tflite2onnx.convert(sys.argv[1], sys.argv[2])", str(tflite), str(onnx_out)]
    elif converter == "tf2onnx":
        cmd = [sys.executable, "-m", "tf2onnx.convert", "--tflite", str(tflite), "--output", str(onnx_out), "--opset", "17"]
    else:
        raise ValueError(converter)
    subprocess.run(cmd, check=True, env={**os.environ, "PYTHONHASHSEED": "0"})


def _rename_generated_constants(graph) -> None:
    """tf2onnx numbers the constants it makes (``const_fold_opt__635``, ``roi__299``) differently
    from run to run; number them by their first use in the (stable) node order instead."""
    import re

    generated = re.compile(r"^(.*)__\d+$")
    init_names = {t.name for t in graph.initializer}
    new_names: dict[str, str] = {}
    for node in graph.node:
        for name in node.input:
            if name in init_names and generated.match(name) and name not in new_names:
                new_names[name] = f"{generated.match(name).group(1)}__c{len(new_names)}"
    for node in graph.node:
        node.input[:] = [new_names.get(n, n) for n in node.input]
    for t in graph.initializer:
        t.name = new_names.get(t.name, t.name)


def store_weights_as_float16(onnx_path: Path) -> int:
    """Store every float32 weight that float16 represents exactly as float16 + a Cast node
    (and sort the weights by name, for reproducible bytes).

    MediaPipe ships its weights in float16 and both converters widen them to float32, which
    doubles the files. Narrowing back is lossless (only exactly representable tensors are
    touched) and onnxruntime folds the Casts when it loads the model. Returns bytes saved.
    """
    import numpy as np
    import onnx
    from onnx import helper, numpy_helper

    model = onnx.load(str(onnx_path))
    graph = model.graph
    _rename_generated_constants(graph)
    graph_inputs = {i.name for i in graph.input}
    casts, saved = [], 0
    for init in list(graph.initializer):
        weights = numpy_helper.to_array(init)
        if weights.dtype != np.float32 or weights.size < 16 or init.name in graph_inputs:
            continue
        narrow = weights.astype(np.float16)
        if not np.array_equal(narrow.astype(np.float32), weights):
            continue
        name = init.name
        init.CopyFrom(numpy_helper.from_array(narrow, name=f"{name}__fp16"))
        casts.append(helper.make_node("Cast", [f"{name}__fp16"], [name], to=onnx.TensorProto.FLOAT))
        saved += weights.nbytes - narrow.nbytes
    nodes = sorted(casts, key=lambda n: n.output[0]) + list(graph.node)
    del graph.node[:]
    graph.node.extend(nodes)
    for field in (graph.initializer, graph.value_info):
        items = sorted(field, key=lambda t: t.name)
        del field[:]
        field.extend(items)
    graph.doc_string = ""  # tf2onnx writes the (temporary) source path here
    onnx.checker.check_model(model)
    onnx.save(model, str(onnx_path))
    return saved


def verify(tflite: Path, onnx_path: Path) -> float:
    """Max abs difference between TFLite and onnxruntime outputs on one random input in [0, 1]."""
    import numpy as np
    import onnxruntime as ort
    import tensorflow as tf

    interp = tf.lite.Interpreter(model_path=str(tflite))
    interp.allocate_tensors()
    inp = interp.get_input_details()[0]
    x_nhwc = np.random.default_rng(0).random(inp["shape"], dtype=np.float32)
    interp.set_tensor(inp["index"], x_nhwc)
    interp.invoke()
    # both converters keep the TFLite tensor names (Identity, Identity_1, ...)
    ref = {d["name"]: interp.get_tensor(d["index"]) for d in interp.get_output_details()}

    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    onnx_in = sess.get_inputs()[0]
    x = x_nhwc if list(onnx_in.shape[1:]) == list(x_nhwc.shape[1:]) else x_nhwc.transpose(0, 3, 1, 2)
    names = [o.name for o in sess.get_outputs()]
    got = dict(zip(names, sess.run(None, {onnx_in.name: np.ascontiguousarray(x)})))
    if set(got) != set(ref):
        raise SystemExit(f"{onnx_path.name}: outputs {sorted(got)} differ from the TFLite outputs {sorted(ref)}")
    worst = max(float(np.abs(ref[n].reshape(-1) - got[n].reshape(-1)).max()) for n in names)
    return worst


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--wheel", type=Path, help="a mediapipe-0.10.21 wheel already on disk (skips pip download)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (default: %(default)s)")
    parser.add_argument("--verify", action="store_true", help="compare onnxruntime with the TFLite interpreter")
    args = parser.parse_args(argv)

    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        wheel = args.wheel or download_wheel(tmp)
        sums, sources = [], []
        with zipfile.ZipFile(wheel) as zf:
            for onnx_name, (member, converter) in MODELS.items():
                tflite = tmp / Path(member).name
                tflite.write_bytes(zf.read(member))
                onnx_path = args.out / onnx_name
                print(f"{member} -> {onnx_path} ({converter})", flush=True)
                convert(tflite, onnx_path, converter)
                saved = store_weights_as_float16(onnx_path)
                print(f"  weights stored as float16: {saved / 1e6:.1f} MB saved, {onnx_path.stat().st_size / 1e6:.1f} MB", flush=True)
                sums.append((sha256(onnx_path), onnx_name))
                sources.append((sha256(tflite), member))
                if args.verify:
                    print(f"  max |onnxruntime - tflite| = {verify(tflite, onnx_path):.2e}", flush=True)
    # SHA256SUMS is checkable with `sha256sum -c SHA256SUMS` from inside the models folder
    (args.out / "SHA256SUMS").write_text("".join(f"{h}  {name}\n" for h, name in sums))
    (args.out / "SOURCE_SHA256SUMS").write_text(
        f"# TFLite originals, inside the mediapipe {MEDIAPIPE_VERSION} wheel\n"
        + "".join(f"{h}  {name}\n" for h, name in sources)
    )
    print(f"wrote {args.out / 'SHA256SUMS'} and SOURCE_SHA256SUMS")


if __name__ == "__main__":
    main()
