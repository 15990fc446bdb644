import numpy as np
import torch

from smashg_torch import layout as L


def test_layout_shape_and_tree():
    assert len(L.JOINT_NAMES) == 21 and len(L.BONES) == 20
    assert L.JOINT_NAMES[L.THUMB_TIP] == "thumb_tip" and L.JOINT_NAMES[L.PINKY_MCP] == "pinky_mcp"
    # every parent precedes its child, so one forward pass accumulates the tree
    assert all(p < c for p, c in L.BONES)
    # each fingertip is reached from the wrist through exactly 4 bones
    for tip in L.FINGERTIPS:
        depth, k = 0, tip
        while L.PARENTS[k] != -1:
            k, depth = L.PARENTS[k], depth + 1
        assert depth == 4


def test_zimmermann_round_trip_and_order():
    pts = np.arange(21 * 3, dtype=float).reshape(21, 3)
    zb = L.to_zimmermann(pts)
    # Zimmermann: index 1 is the thumb tip, 4 the thumb base; 17 the pinky tip
    assert np.array_equal(zb[1], pts[L.THUMB_TIP])
    assert np.array_equal(zb[4], pts[1])
    assert np.array_equal(zb[17], pts[L.PINKY_TIP])
    assert np.array_equal(L.from_zimmermann(zb), pts)
    t = torch.as_tensor(pts)[None].repeat(2, 1, 1)
    assert torch.equal(L.from_zimmermann(L.to_zimmermann(t)), t)


def test_mano_round_trip_and_order():
    pts = np.random.default_rng(0).normal(size=(5, 21, 3))
    joints, tips = L.to_mano(pts)
    assert joints.shape == (5, 16, 3) and tips.shape == (5, 5, 3)
    # MANO joint 13 is the thumb's first joint, 1 the index MCP, 7 the pinky MCP; tips thumb first
    assert np.array_equal(joints[:, 13], pts[:, 1])
    assert np.array_equal(joints[:, 1], pts[:, L.INDEX_MCP])
    assert np.array_equal(joints[:, 7], pts[:, L.PINKY_MCP])
    assert np.array_equal(tips[:, 0], pts[:, L.THUMB_TIP])
    assert np.array_equal(L.from_mano(joints, tips), pts)


def test_bad_shape_is_rejected():
    import pytest

    with pytest.raises(ValueError, match="21"):
        L.to_zimmermann(np.zeros((20, 3)))
