"""Inverse kinematics: a hand model's pose fitted to 3-D keypoints, all frames of a clip in one
batched optimisation (``python -m smashg_torch.ik`` is its command line).

Recipe, for the valid frames of a clip stacked into one batch ``(B, 21, 3)``:

1. scale, global orientation and translation in closed form: a batched similarity (Umeyama)
   alignment of the model's rest wrist and four knuckles to the target's;
2. an analytic start for the fingers: down the tree, each joint's swing (twist-free rotation)
   that points its bone along the target bone, read in the joint's anatomical axes
   (:mod:`smashg_torch.hand_model.anatomy`) and clipped to the joint limits;
3. refinement of all frames at once: ``iters`` Levenberg-Marquardt steps (each frame's small
   normal equations, batched, with the analytic Jacobian of the bone directions) on the free
   anatomical angles and the global orientation. The loss is the study's bone colinearity,
   ``sum over the 20 bones of 1 - cos(model bone, target bone)`` (robust to differing bone
   lengths), plus squared hinge penalties outside the joint limits, a small pull of every
   angle toward 0 and temporal smoothness (each frame's angles toward the mean of its two
   neighbours, when both are fitted);
4. one set of shape coefficients for the clip (ridge least squares: the posed keypoints are
   linear in them) and half as many further steps with it;
5. the angles are clipped to their limits and, per frame, scale and translation are refit in
   closed form to all 21 keypoints; ``residual`` is the mean keypoint distance after that.

``batched=False`` (the command's ``--frame-by-frame``) runs the same solver on one frame at a time (no smoothness, no shape), as
the study did; it gives the same poses on clean data, some 20-40 times slower. ``init`` (API)
warm-starts from a previous solution instead of step 2.

Frames with ``mask`` False, NaN values or degenerate knuckles (collinear or coincident: the
palm's orientation is undefined) are left out of the fit, reported, and get a pose
interpolated from their neighbours (slerp for the orientation, linear for the rest).

:func:`fit_keypoints` returns the POSES arrays (:mod:`.poses`, the file format) and, in memory
only, ``clipped_deg`` (T,): how far each frame's angles lay outside the joint limits before they
were clipped (a validity measure; not saved). :func:`fit_input_file` is the whole command: read a
clip (or a dataset folder's clip), fit, write ``POSES.npz`` atomically; a bad input (missing
file, bad MANO file, unknown hand model, no valid frame, ``iters`` outside 0..1000, ``out`` a
folder or under a file) raises :class:`IKError` (or another user error) before anything is
written.
"""
from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

from ..cli import check_writable
from ..errors import SmashgError
from ..layout import BONES, CANONICAL_FROM_MANO21, INDEX_MCP, MANO21_FROM_CANONICAL, MIDDLE_MCP, NUM_KEYPOINTS, PINKY_MCP, RING_MCP, WRIST
from . import HAND_MODELS, HandModel, load_hand_model
from .anatomy import MANO_CHILD, MANO_PARENTS, NUM_JOINTS
from .lbs import batch_rodrigues, left_jacobian, tree_levels
from .inputs import read_input, short_list
from .poses import FORMAT_NAME, FORMAT_VERSION, save_poses

from ..options import MAX_ITERS  # noqa: E402,F401  (the most steps fit_input_file accepts)
PALM_KEYPOINTS = (WRIST, INDEX_MCP, MIDDLE_MCP, RING_MCP, PINKY_MCP)
_PARENT = torch.tensor([p for p, _ in BONES])
_CHILD = torch.tensor([c for _, c in BONES])


def _downstream() -> np.ndarray:
    """(16, 20): 1 where MANO joint j turns canonical bone b (j is the bone's start or above it)."""
    parent21 = list(MANO_PARENTS) + [15, 3, 6, 12, 9]  # the tips hang off the last joints
    out = np.zeros((NUM_JOINTS, len(BONES)))
    for b, (start, _) in enumerate(BONES):
        q = int(CANONICAL_FROM_MANO21[start])  # the MANO-21 index of canonical keypoint `start`
        while q != -1:
            if q < NUM_JOINTS:
                out[q, b] = 1.0
            q = parent21[q]
    return out


_DOWNSTREAM = _downstream()


class IKError(SmashgError):
    """The keypoints cannot be fitted (no valid frame, bad shapes)."""


from ..options import IKSettings  # noqa: E402,F401  (the fit's settings, importable without torch)


# ----------------------------------------------------------------------------------------
# stage 1: closed-form similarity alignment
# ----------------------------------------------------------------------------------------


def similarity_align(src: torch.Tensor, dst: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Batched Umeyama: ``dst ≈ s R src + t``. src ``(N, 3)`` or ``(B, N, 3)``, dst ``(B, N, 3)``
    -> s ``(B,)``, R ``(B, 3, 3)`` (proper rotations), t ``(B, 3)``."""
    src = src.expand_as(dst)
    mu_s, mu_d = src.mean(1, keepdim=True), dst.mean(1, keepdim=True)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.transpose(1, 2) @ xs / src.shape[1]  # (B, 3, 3) = Σ_d,s
    U, S, Vh = torch.linalg.svd(cov)
    d = torch.sign(torch.linalg.det(U) * torch.linalg.det(Vh))
    D = torch.ones_like(S)
    D[:, 2] = torch.where(d == 0, torch.ones_like(d), d)
    R = U @ torch.diag_embed(D) @ Vh
    var_s = (xs**2).sum((1, 2)) / src.shape[1]
    s = (S * D).sum(1) / var_s
    t = mu_d[:, 0] - s[:, None] * (R @ mu_s[:, 0, :, None])[..., 0]
    return s, R, t


def degenerate_palms(keypoints: np.ndarray, ratio: float) -> np.ndarray:
    """``(T, 21, 3)`` -> ``(T,)`` True where the wrist and four knuckles are (nearly) collinear or coincide."""
    palm = keypoints[:, PALM_KEYPOINTS]
    centred = palm - palm.mean(1, keepdims=True)
    sv = np.linalg.svd(centred, compute_uv=False)  # (T, 3)
    return (sv[:, 0] < 1e-4) | (sv[:, 1] < ratio * sv[:, 0])


# ----------------------------------------------------------------------------------------
# stage 2: analytic swing start
# ----------------------------------------------------------------------------------------


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / torch.linalg.vector_norm(x, dim=-1, keepdim=True).clamp_min(1e-9)


def swing_start(model: HandModel, targets_model: torch.Tensor, betas: torch.Tensor) -> torch.Tensor:
    """Anatomical angles ``(B, 16, 3)`` pointing each bone at its target, joint by joint down
    the tree. targets_model ``(B, 21, 3)`` canonical keypoints already in the model's rest frame
    (global rotation undone). The root's angles are 0."""
    B = targets_model.shape[0]
    dev, dt = targets_model.device, targets_model.dtype
    rest = model.rest_keypoints(betas[:1])[0][MANO21_FROM_CANONICAL]  # (21, 3) MANO order
    Y = targets_model[:, MANO21_FROM_CANONICAL]
    F, lim = model.joint_frames, model.limits
    handed = 1.0 if model.side == "left" else -1.0
    free = lim[..., 1] > lim[..., 0]
    angles = torch.zeros(B, NUM_JOINTS, 3, dtype=dt, device=dev)
    G = torch.eye(3, dtype=dt, device=dev).expand(B, NUM_JOINTS, 3, 3).clone()
    for level in tree_levels(model.parents)[1:]:
        j = torch.as_tensor(level, device=dev)
        c = torch.as_tensor([MANO_CHILD[i] for i in level], device=dev)
        par = torch.as_tensor([model.parents[i] for i in level], device=dev)
        G_p = G[:, par]  # (B, n, 3, 3)
        d_world = _unit(Y[:, c] - Y[:, j])
        d_local = (G_p.transpose(-1, -2) @ d_world[..., None])[..., 0]
        # (twist, spread, bend) components; the rest bone is (1, 0, 0), for a right hand (-1, 0, 0)
        # (mirrored axes), and flipping all three components turns that case into the left one
        x = handed * torch.einsum("nak,bnk->bna", F[j], d_local)
        rho = torch.linalg.vector_norm(x[..., 1:], dim=-1).clamp_min(1e-9)
        theta = torch.atan2(rho, x[..., 0])
        swing = torch.stack([torch.zeros_like(theta), -theta * x[..., 2] / rho, theta * x[..., 1] / rho], -1)
        hinge = torch.stack([torch.zeros_like(theta)] * 2 + [torch.atan2(x[..., 1], x[..., 0])], -1)
        only_bend = ~free[j, 1]  # no spread: a hinge
        a = torch.where(only_bend[None, :, None], hinge, swing)
        a = torch.maximum(torch.minimum(a, lim[j, :, 1]), lim[j, :, 0])
        angles[:, j] = a
        R = batch_rodrigues(torch.einsum("nak,bna->bnk", F[j], a))
        G[:, j] = G_p @ R
    return angles


# ----------------------------------------------------------------------------------------
# the batched solve
# ----------------------------------------------------------------------------------------


def _bone_dirs(k: torch.Tensor) -> torch.Tensor:
    return _unit(k[:, _CHILD.to(k.device)] - k[:, _PARENT.to(k.device)])


def solve(model: HandModel, targets: torch.Tensor, frame_index: np.ndarray | None = None, settings: IKSettings = IKSettings(),
          betas: torch.Tensor | None = None, init: dict | None = None, progress: bool | None = False,
          desc: str = "ik") -> dict[str, torch.Tensor]:
    """Fit ``targets`` ``(B, 21, 3)`` (all valid) in one batch. ``frame_index`` ``(B,)`` the
    frames' positions in the clip (consecutive ones are smoothed together; default 0..B-1).
    ``init``: ``{'global_orient' (B, 3), 'hand_pose' (B, 45)}`` to start from instead of the
    analytic start. Returns torch tensors: ``rot`` (B, 3, 3) global rotation, ``angles``
    (B, 16, 3) anatomical angles (clipped to the limits), ``scale`` (B,), ``transl`` (B, 3),
    ``keypoints`` (B, 21, 3) fitted, ``residual`` (B,), ``clipped`` (B,) how far (rad) the
    solution lay outside the limits before the final clipping, ``betas`` (L,) the shape used
    (fitted when ``settings.fit_shape`` and no ``betas`` are given)."""
    if model.device.type != "cpu" or not settings.cpu_threads:
        return _solve(model, targets, frame_index, settings, betas, init, progress, desc)
    threads = torch.get_num_threads()
    torch.set_num_threads(settings.cpu_threads)
    try:
        return _solve(model, targets, frame_index, settings, betas, init, progress, desc)
    finally:
        torch.set_num_threads(threads)


class _BatchSolver:
    """The constants of one batched fit, and its stages (see :func:`solve`)."""

    def __init__(self, model: HandModel, Y: torch.Tensor, frame_index, settings: IKSettings):
        self.model, self.Y, self.settings = model, Y, settings
        dev, dt = model.device, model.dtype
        self.B = B = Y.shape[0]
        F, lim = model.joint_frames, model.limits
        lo, hi = lim[..., 0], lim[..., 1]
        free = (hi > lo).clone()
        free[0] = False  # the root is the global orientation, handled separately
        self.free_idx = torch.nonzero(free.reshape(-1))[:, 0]
        self.n_free = len(self.free_idx)
        self.lo, self.hi = lo.reshape(-1)[self.free_idx], hi.reshape(-1)[self.free_idx]
        joint_of = self.free_idx // 3  # the joint of each free angle
        self.joint_of = joint_of
        self.axis_of = F.reshape(-1, 3)[self.free_idx]  # (n, 3) its rotation axis in rest coordinates (a row of F_j)
        self.parent_of = torch.as_tensor([model.parents[int(j)] for j in joint_of], device=dev)
        self.moves = torch.as_tensor(_DOWNSTREAM[joint_of.cpu().numpy()], dtype=dt, device=dev)  # (n, 20) bones an angle turns
        fi = np.arange(B) if frame_index is None else np.asarray(frame_index)
        interior = np.zeros(B, bool)  # frames whose two neighbours are the previous and next frame of the clip
        interior[1:-1] = (fi[2:] - fi[1:-1] == 1) & (fi[1:-1] - fi[:-2] == 1)
        self.w_smooth = torch.as_tensor(interior, dtype=dt, device=dev)[:, None] * settings.smooth_weight  # (B, 1)
        self.base = torch.zeros(B, NUM_JOINTS * 3, dtype=dt, device=dev)
        self.target_dirs = _bone_dirs(Y)

    def angles_of(self, p):
        return self.base.index_copy(1, self.free_idx, p).reshape(self.B, NUM_JOINTS, 3)

    def pose_of(self, p, R, betas):
        omega = torch.einsum("jak,bja->bjk", self.model.joint_frames, self.angles_of(p))
        rot = torch.cat([R[:, None], batch_rodrigues(omega[:, 1:])], 1)
        k, G = self.model.posed_keypoints(rot, betas, return_rotations=True)
        return k, G, omega

    def cost(self, dirs, p, nb):
        st = self.settings
        out = ((dirs - self.target_dirs) ** 2).sum((1, 2))  # = 2 sum (1 - cos)
        out = out + st.limit_weight * ((torch.relu(self.lo - p) + torch.relu(p - self.hi)) ** 2).sum(1)
        return out + st.prior_weight * (p**2).sum(1) + (self.w_smooth * (p - nb) ** 2).sum(1)

    def lm(self, p, R, betas, iters: int, bar=None):
        """``iters`` Levenberg-Marquardt steps per frame, all frames at once. The Jacobian is
        analytic: turning angle i by da turns every bone below its joint by ``u_i da`` (``u_i`` its
        world axis). The smoothness target (the neighbours' mean) is held fixed within a step."""
        st, B, n_free = self.settings, self.B, self.n_free
        dt, dev = p.dtype, p.device
        n = n_free + 3
        mu = torch.full((B,), 1e-3, dtype=dt, device=dev)
        eye, eye3 = torch.eye(n, dtype=dt, device=dev), torch.eye(3, dtype=dt, device=dev)
        k, G, omega = self.pose_of(p, R, betas)
        for _ in range(iters):
            nb = 0.5 * (torch.roll(p, 1, 0) + torch.roll(p, -1, 0))
            dirs = _bone_dirs(k)
            u = (G[:, self.parent_of] @ left_jacobian(omega[:, self.joint_of]) @ self.axis_of[:, :, None])[..., 0]  # (B, n_free, 3)
            J_ang = torch.linalg.cross(u[:, None], dirs[:, :, None], dim=-1) * self.moves.T[None, :, :, None]  # (B, 20, n_free, 3)
            J_rot = torch.linalg.cross(eye3.expand(B, 20, 3, 3), dirs[:, :, None].expand(B, 20, 3, 3), dim=-1)  # e_m x d
            J = torch.cat([J_ang, J_rot], 2).permute(0, 1, 3, 2).reshape(B, -1, n)  # (B, 60, n)
            r = (dirs - self.target_dirs).reshape(B, -1)
            below, above = p < self.lo, p > self.hi
            lim_r = torch.where(below, p - self.lo, torch.where(above, p - self.hi, torch.zeros_like(p)))
            d_diag = st.limit_weight * (below | above).to(dt) + st.prior_weight + self.w_smooth
            g_diag = st.limit_weight * lim_r + st.prior_weight * p + self.w_smooth * (p - nb)
            JtJ = J.transpose(1, 2) @ J
            JtJ[:, :n_free, :n_free] += torch.diag_embed(d_diag)
            g = (J.transpose(1, 2) @ r[..., None])[..., 0]
            g[:, :n_free] += g_diag
            damp = mu[:, None, None] * (torch.diag_embed(torch.diagonal(JtJ, dim1=1, dim2=2)) + 1e-6 * eye)
            step = torch.linalg.solve(JtJ + damp, -g)
            p_new = p + step[:, :n_free]
            R_new = batch_rodrigues(step[:, n_free:]) @ R  # the global step is a rotation about world axes
            k_new, G_new, omega_new = self.pose_of(p_new, R_new, betas)
            better = self.cost(_bone_dirs(k_new), p_new, nb) < self.cost(dirs, p, nb)
            p = torch.where(better[:, None], p_new, p)
            R = torch.where(better[:, None, None], R_new, R)
            k = torch.where(better[:, None, None], k_new, k)
            G = torch.where(better[:, None, None, None], G_new, G)
            omega = torch.where(better[:, None, None], omega_new, omega)
            mu = torch.where(better, mu * 0.3, mu * 10.0).clamp(1e-7, 1e7)
            if bar is not None:
                bar.update(1)
        return p, R

    @staticmethod
    def place(k, Y):
        """Per-frame scale and translation, closed form, over all keypoints: ``Y ≈ s k + t``."""
        kc, yc = k - k.mean(1, keepdim=True), Y - Y.mean(1, keepdim=True)
        scale = (kc * yc).sum((1, 2)) / (kc**2).sum((1, 2)).clamp_min(1e-12)
        return scale, Y.mean(1) - scale[:, None] * k.mean(1)

    def fit_shape(self, p, R, betas, rounds: int = 3):
        """Shared shape coefficients for fixed poses. The posed keypoints are linear in betas
        (``X0 + A beta``), so this alternates the per-frame scale and translation with a ridge
        least-squares solve for beta."""
        model, B, Y = self.model, self.B, self.Y
        L = model.num_betas
        eye = torch.eye(L, dtype=Y.dtype, device=Y.device)
        X0 = self.pose_of(p, R, torch.zeros_like(betas))[0]
        A = torch.stack([self.pose_of(p, R, eye[l : l + 1])[0] - X0 for l in range(L)], -1).reshape(B, -1, L)  # (B, 63, L)
        X0 = X0.reshape(B, -1)
        for _ in range(rounds):
            k = (X0 + A @ betas[0]).reshape(B, -1, 3)
            s, t = self.place(k, Y)
            rhs = (Y - t[:, None]).reshape(B, -1) - s[:, None] * X0  # what s A beta must explain
            # a floor on the ridge: coefficients that move no joint (six of the built-in hand's ten)
            # stay 0 instead of making H singular at shape_weight=0
            H = torch.einsum("b,bml,bmn->ln", s**2, A, A) + B * max(self.settings.shape_weight, 1e-12) * eye
            g = torch.einsum("b,bml,bm->l", s, A, rhs)
            betas = torch.linalg.solve(H, g)[None]
        return betas


def _solve(model: HandModel, targets: torch.Tensor, frame_index: np.ndarray | None = None, settings: IKSettings = IKSettings(),
          betas: torch.Tensor | None = None, init: dict | None = None, progress: bool | None = False,
          desc: str = "ik") -> dict[str, torch.Tensor]:
    from tqdm.auto import tqdm

    dev, dt = model.device, model.dtype
    Y = targets.to(device=dev, dtype=dt)
    B = Y.shape[0]
    fit_shape = settings.fit_shape and betas is None and B > 1
    betas = model._betas(betas, 1)
    F = model.joint_frames
    solver = _BatchSolver(model, Y, frame_index, settings)
    refine = max(settings.iters // 2, 1) if fit_shape else 0
    bar = tqdm(total=settings.iters + refine, desc=desc, unit="it", leave=False, disable=True if not progress else None, file=sys.stderr)
    with torch.no_grad():
        # stage 1: scale, orientation, translation from the palm
        rest = model.rest_keypoints(betas)[0]
        s, R, t = similarity_align(rest[list(PALM_KEYPOINTS)], Y[:, list(PALM_KEYPOINTS)])
        # stage 2: analytic start (or the given one), then Levenberg-Marquardt
        if init is not None:
            R = batch_rodrigues(torch.as_tensor(init["global_orient"], dtype=dt, device=dev))
            pose = torch.as_tensor(init["hand_pose"], dtype=dt, device=dev).reshape(B, NUM_JOINTS - 1, 3)
            a0 = torch.cat([torch.zeros(B, 1, 3, dtype=dt, device=dev), torch.einsum("jak,bjk->bja", F[1:], pose)], 1)
        else:
            Y_model = torch.einsum("bki,bnk->bni", R, Y - t[:, None]) / s[:, None, None]  # Rᵀ (Y - t) / s
            a0 = swing_start(model, Y_model, betas)
        p = a0.reshape(B, -1)[:, solver.free_idx].clone()
        p, R = solver.lm(p, R, betas, settings.iters, bar)
        # optional: one shape for the clip, then a shorter pose refinement with it
        if fit_shape:
            betas = solver.fit_shape(p, R, betas)
            p, R = solver.lm(p, R, betas, refine, bar)
        bar.close()
        # stage 3: clip to the limits, place each frame
        p_in = torch.maximum(torch.minimum(p, solver.hi), solver.lo)
        clipped = (p - p_in).abs().amax(1) if solver.n_free else torch.zeros(B, dtype=dt, device=dev)
        k, G, _ = solver.pose_of(p_in, R, betas)
        scale, transl = solver.place(k, Y)
        fitted = scale[:, None, None] * k + transl[:, None]
        residual = torch.linalg.vector_norm(fitted - Y, dim=-1).mean(-1)
    return {"rot": G[:, 0], "angles": solver.angles_of(p_in), "scale": scale, "transl": transl, "keypoints": fitted,
            "residual": residual, "clipped": clipped, "betas": betas[0]}


# ----------------------------------------------------------------------------------------
# a clip: validity, batching, interpolation
# ----------------------------------------------------------------------------------------


def _resolve_model(hand, mano_dir, side, device) -> HandModel:
    if isinstance(hand, HandModel):
        return hand.to(device) if device is not None else hand
    return load_hand_model(hand, mano_dir=mano_dir, side=side, device=device or "cpu")


def _interpolate(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear interpolation over frames (axis 0) of the invalid frames; edges hold the nearest."""
    T = len(valid)
    idx = np.flatnonzero(valid)
    flat = values.reshape(T, -1)
    out = flat.copy()
    for c in range(flat.shape[1]):
        out[:, c] = np.interp(np.arange(T), idx, flat[idx, c])
    return out.reshape(values.shape)


def _interpolate_rotations(rotvecs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    T = len(valid)
    idx = np.flatnonzero(valid)
    if len(idx) == 1:
        return np.repeat(rotvecs[idx], T, axis=0)
    slerp = Slerp(idx, Rotation.from_rotvec(rotvecs[idx]))
    return slerp(np.clip(np.arange(T), idx[0], idx[-1])).as_rotvec()


def fit_keypoints(keypoints, mask=None, hand: str | HandModel = "builtin", *, mano_dir=None, side: str = "left",
                  device=None, settings: IKSettings | None = None, iters: int | None = None, betas=None,
                  init: dict | None = None, batched: bool = True, progress: bool | None = False, log=None,
                  source: str | None = None) -> dict:
    """Fit a hand model to a clip of keypoints ``(T, 21, 3)`` (metres, canonical layout) with
    ``mask`` ``(T,)`` (default: all frames). Returns the POSES arrays (:mod:`.poses`) and
    ``meta`` (a JSON string). ``hand``: a model name or a :class:`HandModel`; ``batched=False``
    solves frame by frame (the study's way; no temporal term) for comparison; ``init``: a
    previous solution (``global_orient`` (T, 3), ``hand_pose`` (T, 45)) to start from;
    ``log``: called with each message about left-out frames (default: ``warnings.warn``)."""
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3):
        raise IKError(f"keypoints must have shape (T, 21, 3), got {kp.shape}")
    T = kp.shape[0]
    mask_in = np.ones(T, bool) if mask is None else np.asarray(mask, dtype=bool)
    if mask_in.shape != (T,):
        raise IKError(f"mask must have shape ({T},), got {mask_in.shape}")
    settings = settings or IKSettings()
    if iters is not None:
        settings = IKSettings(**(settings.to_dict() | {"iters": int(iters)}))
    log = log or (lambda m: warnings.warn(m, stacklevel=3))
    model = _resolve_model(hand, mano_dir, side, device)

    finite = np.isfinite(kp).all(axis=(1, 2))
    nan_frames = np.flatnonzero(mask_in & ~finite)
    degenerate = np.zeros(T, bool)
    ok = mask_in & finite
    if ok.any():
        degenerate[ok] = degenerate_palms(kp[ok], settings.degenerate_ratio)
    degenerate_frames = np.flatnonzero(degenerate)
    valid = ok & ~degenerate
    if len(nan_frames):
        log(f"{len(nan_frames)} frame(s) marked valid hold NaN or infinite values ({short_list(nan_frames)}); their pose is interpolated")
    if len(degenerate_frames):
        log(f"{len(degenerate_frames)} frame(s) have degenerate knuckles: the wrist and knuckles are collinear or coincide, "
            f"so the palm's orientation is undefined ({short_list(degenerate_frames)}); their pose is interpolated")
    if not valid.any():
        raise IKError(f"{source or 'keypoints'}: no valid frame to fit ({T} frames, {int(mask_in.sum())} marked valid)")

    idx = np.flatnonzero(valid)
    b = None if betas is None else torch.as_tensor(np.asarray(betas, dtype=np.float64)[None], dtype=model.dtype, device=model.device)
    targets = torch.as_tensor(kp[idx], dtype=model.dtype, device=model.device)
    init_v = None if init is None else {k: np.asarray(init[k])[idx] for k in ("global_orient", "hand_pose")}
    t0 = time.perf_counter()
    if batched:
        out = solve(model, targets, idx, settings, b, init_v, progress, desc=f"ik {len(idx)} frames")
    else:
        parts = []
        for n, i in enumerate(idx):
            one = None if init_v is None else {k: v[n : n + 1] for k, v in init_v.items()}
            parts.append(solve(model, targets[n : n + 1], None, settings, b, one))
        out = {k: torch.cat([p[k] for p in parts]) for k in parts[0] if k != "betas"} | {"betas": parts[0]["betas"]}
    elapsed = time.perf_counter() - t0

    rot = out["rot"].double().cpu().numpy()
    angles = out["angles"].double().cpu().numpy()
    frames = model.joint_frames.double().cpu().numpy()

    global_orient = np.zeros((T, 3))
    global_orient[idx] = Rotation.from_matrix(rot).as_rotvec()
    angle_all = np.zeros((T, NUM_JOINTS, 3))
    angle_all[idx] = angles
    scale = np.ones(T)
    transl = np.zeros((T, 3))
    scale[idx], transl[idx] = out["scale"].double().cpu().numpy(), out["transl"].double().cpu().numpy()
    residual = np.full(T, np.nan)
    residual[idx] = out["residual"].double().cpu().numpy()
    clipped_deg = np.full(T, np.nan)
    clipped_deg[idx] = np.rad2deg(out["clipped"].double().cpu().numpy())
    if len(idx) < T:
        global_orient = _interpolate_rotations(global_orient, valid)
        angle_all = _interpolate(angle_all, valid)
        scale, transl = _interpolate(scale, valid), _interpolate(transl, valid)
    hand_pose = np.einsum("jak,tja->tjk", frames[1:], angle_all[:, 1:]).reshape(T, 45)
    betas_out = out["betas"].double().cpu().numpy()
    if not batched:  # frame by frame there is no clip-wide shape
        betas_out = np.zeros(model.num_betas) if betas is None else np.asarray(betas, dtype=np.float64).reshape(-1)

    describe = model.describe()
    meta = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "hand_model": describe["hand_model"],
        "side": model.side,
        "mano_dir": describe.get("mano_dir"),
        "model": describe,
        "source": source,
        "settings": settings.to_dict() | {"batched": bool(batched), "device": str(model.device), "dtype": str(model.dtype)},
        "frames": T,
        "fitted_frames": int(len(idx)),
        "masked_frames": np.flatnonzero(~mask_in).tolist(),
        "nan_frames": nan_frames.tolist(),
        "degenerate_frames": degenerate_frames.tolist(),
        "mean_residual_m": float(np.nanmean(residual)),
        "max_clipped_deg": float(np.rad2deg(out["clipped"].max().item())),
        "seconds": elapsed,
    }
    return {
        "global_orient": global_orient,
        "hand_pose": hand_pose,
        "betas": betas_out,
        "scale": scale,
        "transl": transl,
        "residual": residual,
        "clipped_deg": clipped_deg,
        "mask": valid,
        "target_keypoints": kp,
        "meta": json.dumps(meta),
    }


def fit_input_file(input_path, out, *, clip_name: str | None = None, hand: str = "builtin", mano_dir=None,
                   side: str | None = None, device: str = "cpu", iters: int = IKSettings.iters, batched: bool = True,
                   progress: bool | None = None, log=None) -> dict:
    """Fit the hand model to a clip file or a folder's clip (``clip_name``; see
    :func:`~.inputs.read_input`) and write the POSES to exactly ``out``. ``side`` defaults to the
    clip's handedness, else left. Every argument is checked before anything is read or written
    (``iters`` 0..:data:`MAX_ITERS`, ``out`` not a folder and creatable, a known hand model, an
    available device). Returns the POSES (``meta`` a JSON string)."""
    out = Path(out)
    if not 0 <= iters <= MAX_ITERS:
        raise IKError(f"--iters must be >= 0 and <= {MAX_ITERS}, got {iters}")
    if out.is_dir():
        raise IKError(f"--out {out}: is a folder; give the POSES.npz file to write")
    check_writable(out, "--out", error=IKError)
    if hand not in HAND_MODELS:
        raise IKError(f"unknown hand model {hand!r}; known: {', '.join(HAND_MODELS)}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise IKError(f"--device {device}: CUDA is not available here")
    clip = read_input(input_path, clip_name, poses=False)
    handedness = clip.clip.handedness
    model = load_hand_model(hand, mano_dir=mano_dir, side=side or (handedness if handedness in ("left", "right") else "left"),
                            device=device)
    poses = fit_keypoints(clip.clip.keypoints, clip.clip.mask, model, iters=iters, batched=batched, progress=progress,
                          source=clip.source, log=log)
    save_poses(out, poses)
    return poses
