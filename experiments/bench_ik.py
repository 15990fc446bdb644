#!/usr/bin/env python
"""Speed and accuracy of the batched IK (``smashg_torch.hand_model.ik``) against the same solver run frame
by frame (the study's way), on targets made by the hand model itself and on the built-in gestures.

    python experiments/bench_ik.py                        # 300 frames, CPU
    python experiments/bench_ik.py --frames 300 --device cuda
    python experiments/bench_ik.py --loop-frames 300      # time frame by frame on every frame (slow)

Targets:

- ``self``: a ``--frames`` sequence from the hand model: every 15 frames a random pose drawn
  uniformly within the joint limits, eased in between (so it stays within the limits), a
  wandering global orientation (up to ~60 deg from palm-to-camera), scale 0.85-1.15 and a
  position 0.4-0.6 m in front of the camera. Known angles, exact keypoints.
- ``gestures``: the built-in synthetic dataset (``generate_dataset``, ``--clips`` per gesture),
  noisy keypoints with dropped frames, each clip fitted as one batch; errors are against the
  clean keypoints (``keypoints_clean``), which the generator's own kinematics and per-clip hand
  proportions made, so they include the model mismatch; no joint-angle truth in the model's axes.

Modes: ``batched`` the default fit of a whole clip (smoothness across frames, one shape for the
clip, then more steps); ``batched, per-frame terms only`` the same batch without those, so it
does exactly the work of ``frame by frame``, which runs that solver on one frame at a time (on
the gestures, frame by frame covers the first clips up to ``--loop-frames`` frames).

Columns: ``ms/frame`` wall time of the fit divided by the frames (frame by frame: over the first
``--loop-frames`` frames); ``joint err`` mean distance of the 21 fitted keypoints to the truth
after the per-frame scale and translation (mm); ``angle err`` mean geodesic angle between fitted
and true rotation of the 15 finger joints (deg); ``limit viol.`` largest distance of an output
angle outside its limit (deg; the solver clips, so 0), with in brackets how far the solution
lay outside before clipping. Timings depend on the machine and on what else runs on it.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from smashg_torch.data.synthetic import generate_dataset  # noqa: E402
from smashg_torch.hand_model import load_hand_model  # noqa: E402
from smashg_torch.hand_model.anatomy import limit_violation, pose_to_angles, sample_angles  # noqa: E402
from smashg_torch.hand_model.ik import IKSettings, fit_keypoints  # noqa: E402
from smashg_torch.hand_model.poses import poses_to_mesh  # noqa: E402


def smooth_sequence(model, frames: int, rng: np.random.Generator, every: int = 15):
    """Known poses: (global_orient, hand_pose, scale, transl) and the model's keypoints (T, 21, 3)."""
    keys = np.arange(0, frames + every, every)
    lim = model.limits.double().cpu().numpy()
    key_angles = sample_angles(lim, len(keys), rng)
    u = np.arange(frames) / every
    i = np.minimum(u.astype(int), len(keys) - 2)
    w = u - i
    w = 0.5 - 0.5 * np.cos(np.pi * w)  # ease in and out
    angles = (1 - w)[:, None, None] * key_angles[i] + w[:, None, None] * key_angles[i + 1]
    F = model.joint_frames.double().cpu().numpy()
    hand_pose = np.einsum("jak,tja->tjk", F[1:], angles[:, 1:]).reshape(frames, 45)
    key_rot = Rotation.from_rotvec(rng.normal(0.0, 0.6, (len(keys), 3)))
    global_orient = Slerp(keys, key_rot)(np.clip(np.arange(frames), 0, keys[-1])).as_rotvec()
    scale = np.interp(np.arange(frames), keys, rng.uniform(0.85, 1.15, len(keys)))
    transl = np.stack([np.interp(np.arange(frames), keys, rng.normal(0, s, len(keys))) for s in (0.04, 0.04)]
                      + [np.interp(np.arange(frames), keys, rng.uniform(0.4, 0.6, len(keys)))], 1)
    with torch.no_grad():
        _, kp = model(global_orient, hand_pose, None, scale, transl)
    return global_orient, hand_pose, kp.double().cpu().numpy()


def angle_error_deg(hand_pose_true: np.ndarray, hand_pose_fit: np.ndarray) -> float:
    a = Rotation.from_rotvec(hand_pose_true.reshape(-1, 3))
    b = Rotation.from_rotvec(hand_pose_fit.reshape(-1, 3))
    return float(np.rad2deg((a.inv() * b).magnitude()).mean())


def violation_deg(model, hand_pose: np.ndarray) -> float:
    pose = torch.as_tensor(hand_pose.reshape(-1, 15, 3), dtype=torch.float64)
    F = model.joint_frames.double().cpu()
    a = pose_to_angles(pose, F[1:])
    return float(np.rad2deg(limit_violation(a, model.limits.double().cpu()[1:]).max()))


def timed_fit(keypoints, mask, model, settings, batched: bool, device):
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    out = fit_keypoints(keypoints, mask, model, settings=settings, batched=batched, log=lambda m: None)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return out, time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--loop-frames", type=int, default=60, help="frames timed frame by frame (default 60)")
    p.add_argument("--clips", type=int, default=3, help="built-in dataset clips per gesture (default 3)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--iters", type=int, default=IKSettings.iters)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, help="also write the rows here")
    p.add_argument("--no-render", action="store_true", help="skip the rendering frames/s")
    args = p.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("error: --device cuda: CUDA is not available here", file=sys.stderr)
        return 2
    warnings.simplefilter("ignore")
    model = load_hand_model("builtin", device=args.device)
    rng = np.random.default_rng(args.seed)
    settings = IKSettings(iters=args.iters)
    rows = []

    # --- self-generated targets: the default fit, the same fit without the clip-wide terms
    # (smoothness, shape) so that it does exactly the per-frame work, and that frame by frame
    go, hp, kp = smooth_sequence(model, args.frames, rng)
    plain = IKSettings(iters=args.iters, smooth_weight=0.0, fit_shape=False)
    n_loop = min(args.loop_frames, args.frames)
    timed_fit(kp[:20], None, model, settings, True, args.device)  # warm-up
    timed_fit(kp[:2], None, model, plain, False, args.device)
    for label, st, batched, n in (("batched", settings, True, args.frames), ("batched, per-frame terms only", plain, True, args.frames),
                                  ("frame by frame", plain, False, n_loop)):
        out, sec = timed_fit(kp[:n], None, model, st, batched, args.device)
        meta = json.loads(out["meta"])
        rows.append({"targets": "self", "mode": label, "frames": n,
                     "ms_per_frame": 1000 * sec / n, "joint_err_mm": 1000 * float(np.nanmean(out["residual"])),
                     "angle_err_deg": angle_error_deg(hp[:n], out["hand_pose"]),
                     "violation_deg": violation_deg(model, out["hand_pose"]), "clipped_deg": meta["max_clipped_deg"]})

    # --- built-in gestures (noisy, with drops), one batch per clip
    ds = generate_dataset(n_clips=args.clips, seed=args.seed)
    loop_budget = args.loop_frames
    for batched in (True, False):
        st = settings if batched else plain
        frames = secs = 0.0
        errs, viol, clipped = [], [], []
        for clip in ds.clips:
            if not batched and frames >= loop_budget:
                break
            out, sec = timed_fit(clip.keypoints, clip.mask, model, st, batched, args.device)
            _, _, fitted = poses_to_mesh(out, hand=model)
            clean = clip.extra["keypoints_clean"]
            # error after the fit's own per-frame scale (the truth's scale is the generator's)
            errs.append(np.linalg.norm(fitted - clean, axis=-1).mean(-1))
            viol.append(violation_deg(model, out["hand_pose"]))
            clipped.append(json.loads(out["meta"])["max_clipped_deg"])
            frames += len(clip)
            secs += sec
        rows.append({"targets": f"gestures ({len(errs)} clips)", "mode": "batched" if batched else "frame by frame",
                     "frames": int(frames), "ms_per_frame": 1000 * secs / frames,
                     "joint_err_mm": 1000 * float(np.mean(np.concatenate(errs))), "angle_err_deg": None,
                     "violation_deg": max(viol), "clipped_deg": max(clipped)})

    print(f"IK benchmark: builtin hand ({model.num_vertices} vertices), {settings.iters} Levenberg-Marquardt steps, "
          f"device {args.device}, torch {torch.__version__}, {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), "
          f"torch threads during the solve: {settings.cpu_threads if args.device == 'cpu' else 'n/a'}")
    print()
    print("| targets | mode | frames | ms/frame | joint err (mm) | angle err (deg) | limit viol. (deg) |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for r in rows:
        ang = "n/a" if r["angle_err_deg"] is None else f"{r['angle_err_deg']:.2f}"
        print(f"| {r['targets']} | {r['mode']} | {r['frames']} | {r['ms_per_frame']:.2f} | {r['joint_err_mm']:.2f} | {ang} | "
              f"{r['violation_deg']:.2f} ({r['clipped_deg']:.1f}) |")
    speed = rows[2]["ms_per_frame"] / rows[1]["ms_per_frame"]
    speed_default = rows[2]["ms_per_frame"] / rows[0]["ms_per_frame"]
    print(f"\nbatched vs frame by frame on the self targets: {speed:.0f}x faster per frame for the same work, "
          f"{speed_default:.0f}x with the default clip-wide terms (smoothness, shape fit and {max(settings.iters // 2, 1)} more steps)")
    render_rows = [] if args.no_render else render_rates(model, ds.clips[0])
    if render_rows:
        print(f"\nrendering the fit of {ds.clips[0].name} ({len(ds.clips[0])} frames) at 640x480:\n")
        print("| backend | render only (frames/s) | side by side + H.264 mp4 (frames/s) |")
        print("|---|---:|---:|")
        for r in render_rows:
            print(f"| {r['backend']} | {r['render_fps']:.1f} | {r['video_fps']:.1f} |")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "speedup": speed, "device": args.device, "render": render_rows}, indent=1))
    return 0


def render_rates(model, clip) -> list[dict]:
    """Frames/s of each GL-free or GL backend that works here: mesh only, and the whole
    side-by-side video (skeleton, mesh, H.264 encoding)."""
    import tempfile

    from smashg_torch.errors import RenderError
    from smashg_torch.rendering.mesh import MeshRenderer
    from smashg_torch.rendering.pipeline import render_sequence

    out = fit_keypoints(clip.keypoints, clip.mask, model, log=lambda m: None)
    vertices, faces, _ = poses_to_mesh(out, hand=model)
    rows = []
    for backend in ("egl", "matplotlib"):
        try:
            renderer = MeshRenderer((640, 480), backend=backend)
        except RenderError as exc:
            print(f"({backend}: not available: {exc})")
            continue
        with renderer:
            renderer.set_view(vertices.reshape(-1, 3))
            renderer.render(vertices[0], faces)  # warm-up (shader compilation)
            t0 = time.perf_counter()
            for v in vertices:
                renderer.render(v, faces)
            render_fps = len(vertices) / (time.perf_counter() - t0)
            with tempfile.TemporaryDirectory() as tmp:
                res = render_sequence(vertices, faces, clip.keypoints, clip.mask, fitted=out["mask"], mp4=Path(tmp) / "v.mp4",
                                      size=(640, 480), side_by_side_view=True, renderer=renderer)
        rows.append({"backend": backend, "render_fps": render_fps, "video_fps": res.render_fps})
    return rows


if __name__ == "__main__":
    sys.exit(main())
