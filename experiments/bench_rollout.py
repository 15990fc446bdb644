"""How fast is a batched rollout? The study's per-sample loop against numpy, torch and onnxruntime.

    python experiments/bench_rollout.py [--starts 1000] [--steps 30] [--repeats 3] [--loop-starts 100]

Fits kernel ridge for "ok" on the built-in synthetic data, then rolls out ``--starts`` noisy
starts (sigma 0.1 around the first frames of the "ok" clips) for ``--steps`` steps of the
study's map (delta = 1) with:

(a) the study's loop: scikit-learn ``KernelRidge.predict`` on one sample at a time, per step
    (the estimator holds the model's own fitted arrays); if ``--loop-starts`` is smaller than
    ``--starts`` it is timed on that many starts and scaled linearly, which the table says;
(b) the batched numpy map, :func:`smashg_torch.synthesis.rollout`;
(c) batched torch :func:`~smashg_torch.dynamics.integrate`, Euler and RK4, float64 and float32;
(d) onnxruntime (CPU): the exported field stepped from numpy (:func:`~smashg_torch.dynamics.onnx.onnx_rollout`),
    Euler and RK4, and a whole unrolled Euler rollout graph.

Threads: ``--threads`` (default 1) for torch, onnxruntime and BLAS alike; on a shared 2-vCPU
machine OpenMP with 2 threads can be many times slower than 1 thread and erratic.

Every method, the study's loop included, gets the same timing: one warm-up run, then the best
of ``--repeats`` runs; export and session creation are not timed. Deviations: Euler rows
against (b), RK4 rows against torch RK4 in float64 (RK4 is a different, more accurate
integrator of the same field, so it is not compared with the map).
"""
from __future__ import annotations

import argparse
import copy
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from sklearn.kernel_ridge import KernelRidge

from smashg_torch.data.synthetic import generate_dataset
from smashg_torch.dynamics import integrate
from smashg_torch.dynamics.onnx import OnnxField, export_field, export_rollout, onnx_rollout
from smashg_torch.features import clip_states
from smashg_torch.features import FeatureSpec
from smashg_torch.synthesis import first_valid, rollout
from smashg_torch.dynamics.fitting import fit_models


def best_time(fn, repeats):
    out = fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def study_loop(est: KernelRidge, z0: np.ndarray, steps: int, residual: bool) -> np.ndarray:
    """One sample at a time, one ``predict`` per step, as the study's code did."""
    out = np.empty((len(z0), steps + 1, z0.shape[1]))
    for i in range(len(z0)):
        z = z0[i]
        out[i, 0] = z
        for t in range(steps):
            pred = est.predict(z.reshape(1, -1))[0]
            z = z + pred if residual else pred
            out[i, t + 1] = z
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--starts", type=int, default=1000)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--loop-starts", type=int, default=100, help="starts the study's loop is timed on (scaled to --starts)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1,
                   help="threads for torch, onnxruntime and numpy's BLAS (default: 1; 0 = each library's default)")
    args = p.parse_args(argv)
    if args.threads > 0:
        from threadpoolctl import threadpool_limits

        torch.set_num_threads(args.threads)
        threadpool_limits(args.threads)
    S, T = args.starts, args.steps

    dataset = generate_dataset()
    model = fit_models(dataset, ["ok"], "krr")["ok"]
    dyn = model.dynamics
    spec = FeatureSpec(**model.feature_spec)
    firsts = []
    for clip in dataset.by_label("ok"):
        states = clip_states(clip, spec)
        firsts.append(model.standardizer.transform(states[first_valid(states)]))
    rng = np.random.default_rng(args.seed)
    z0 = np.stack([firsts[i % len(firsts)] for i in range(S)]) + 0.1 * rng.standard_normal((S, model.dim))

    # the study's estimator, holding the very arrays the model fitted
    est = KernelRidge(alpha=dyn.alpha, kernel=dyn.kernel, gamma=dyn.gamma)
    est.X_fit_, est.dual_coef_ = dyn.X_fit, dyn.dual_coef

    field64 = model.field()
    field32 = copy.deepcopy(field64).float()
    tmp = Path(tempfile.mkdtemp(prefix="bench_rollout_"))
    threads = args.threads or None
    sessions = {dt: OnnxField(export_field(field64, tmp / f"f_{dt}.onnx", dt), ["CPUExecutionProvider"], threads)
                for dt in ("float64", "float32")}
    unrolled = OnnxField(export_rollout(field64, tmp / "roll.onnx", T, 1.0, "euler"), ["CPUExecutionProvider"], threads)

    def torch_run(field, solver):
        def run():
            with torch.no_grad():
                return integrate(field, z0, T, 1.0, solver).numpy()
        return run

    rows = []
    n_loop = min(S, args.loop_starts)
    t_loop, traj_loop = best_time(lambda: study_loop(est, z0[:n_loop], T, dyn.target == "residual"), args.repeats)
    t_a = t_loop * S / n_loop
    t_b, ref_map = best_time(lambda: rollout(model, z0, T, 1.0), args.repeats)
    ref_rk4 = torch_run(field64, "rk4")()
    note = f" (timed on {n_loop} starts, scaled x{S / n_loop:g})" if n_loop < S else ""
    rows.append((f"(a) study loop: KernelRidge.predict per sample per step{note}", t_a,
                 np.abs(traj_loop - ref_map[:n_loop]).max(), "(b)"))
    rows.append(("(b) numpy batched map (synthesis.rollout)", t_b, 0.0, "(b)"))
    for solver in ("euler", "rk4"):
        for name, field in (("float64", field64), ("float32", field32)):
            t, out = best_time(torch_run(field, solver), args.repeats)
            ref = ref_map if solver == "euler" else ref_rk4
            rows.append((f"(c) torch integrate {solver} {name}", t, np.abs(out - ref).max(),
                         "(b)" if solver == "euler" else "torch rk4 f64"))
    for solver in ("euler", "rk4"):
        for name in ("float64", "float32"):
            t, out = best_time(lambda: onnx_rollout(sessions[name], z0, T, 1.0, solver), args.repeats)
            ref = ref_map if solver == "euler" else ref_rk4
            rows.append((f"(d) onnxruntime field, {solver} {name}", t, np.abs(out - ref).max(),
                         "(b)" if solver == "euler" else "torch rk4 f64"))
    t, out = best_time(lambda: unrolled.run(z0), args.repeats)
    rows.append(("(d) onnxruntime unrolled euler graph float64", t, np.abs(out - ref_map).max(), "(b)"))

    print(f"\n{S} starts x {T} steps, D={model.dim}, {len(dyn.X_fit)} kernel centres; threads: "
          f"{args.threads or 'library defaults'} (torch {torch.get_num_threads()}); one warm-up, then best of {args.repeats}, for every method\n")
    print("| method | total s | ms per step | speed-up vs (a) | max abs dev | vs |")
    print("|---|---:|---:|---:|---:|---|")
    for name, t, dev, ref in rows:
        print(f"| {name} | {t:.4g} | {1e3 * t / T:.4g} | {t_a / t:,.0f}x | {dev:.1e} | {ref} |")


if __name__ == "__main__":
    main()
