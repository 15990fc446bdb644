"""Fields of several gestures in one space: rebasing is exact, mixes are weighted sums, schedules hand over smoothly."""
import numpy as np
import pytest
import torch

from smashg_torch.dynamics import GestureModel, Standardizer, VectorField, integrate
from smashg_torch.errors import SmashgError
from smashg_torch.synthesis.fields import (
    MixedField,
    RebasedField,
    ReturnField,
    ScheduledField,
    check_weights,
    common_space,
    cosine_ramp,
)


class Linear(VectorField):
    def __init__(self, A, b):
        super().__init__()
        self.register_buffer("A", torch.as_tensor(np.asarray(A, float)))
        self.register_buffer("b", torch.as_tensor(np.asarray(b, float)))
        self.dim = self.A.shape[0]

    def f(self, z):
        return z @ self.A.T + self.b


class Dyn:
    solver = "euler"

    def __init__(self, field):
        self._f = field

    def field(self):
        return self._f


def test_a_rebased_field_is_the_same_motion_in_raw_units(rng):
    A, b = rng.normal(size=(3, 3)) * 0.1, rng.normal(size=3)
    own = Standardizer(rng.normal(size=3), rng.uniform(0.5, 2, 3))
    target = Standardizer(rng.normal(size=3), rng.uniform(0.5, 2, 3))
    inner = Linear(A, b)
    x = rng.normal(size=(5, 3))
    # dx/dt from the own space: scale_own * f(z_own); from the rebased field: scale_target * g(z_target)
    dx_own = own.scale * inner.f(torch.as_tensor(own.transform(x))).numpy()
    dx_target = target.scale * RebasedField(inner, own, target).f(torch.as_tensor(target.transform(x))).numpy()
    np.testing.assert_allclose(dx_target, dx_own, rtol=1e-12, atol=1e-12)


def test_common_space_uses_shared_standardisers_as_they_are_and_rebases_others(rng):
    std = Standardizer(np.zeros(2), np.ones(2))
    a = GestureModel(Dyn(Linear(np.eye(2), [0, 0])), std, "a", None, {})
    b = GestureModel(Dyn(Linear(-np.eye(2), [1, 0])), Standardizer(np.zeros(2), np.ones(2)), "b", None, {})
    space = common_space({"a": a, "b": b})
    assert space.shared and space.fields["b"] is b.field()
    c = GestureModel(Dyn(Linear(-np.eye(2), [1, 0])), Standardizer(np.ones(2), 2 * np.ones(2)), "c", None, {})
    space = common_space({"a": a, "c": c})
    assert not space.shared and isinstance(space.fields["c"], RebasedField)
    with pytest.raises(SmashgError, match="different states"):
        common_space({"a": a, "d": GestureModel(Dyn(Linear(np.eye(3), [0, 0, 0])), Standardizer(np.zeros(3), np.ones(3)), "d", None, {})})


def test_mixed_field_is_the_weighted_sum_and_weights_are_checked(rng):
    f1, f2 = Linear(rng.normal(size=(3, 3)), rng.normal(size=3)), Linear(rng.normal(size=(3, 3)), rng.normal(size=3))
    z = torch.as_tensor(rng.normal(size=(4, 3)))
    np.testing.assert_allclose(MixedField([f1, f2], [0.5, 0.5]).f(z).numpy(), 0.5 * (f1.f(z) + f2.f(z)).numpy(), rtol=1e-14)
    assert torch.equal(MixedField([f1, f2], [1.0, 0.0]).f(z), f1.f(z))
    for bad, msg in (([0.5, 0.6], "sum to 1"), ([1.5, -0.5], ">= 0"), ([float("nan"), 1.0], "finite")):
        with pytest.raises(SmashgError, match=msg):
            check_weights(bad)


def test_return_field_has_a_speed_limit_and_arrives():
    target = np.array([3.0, 4.0])
    field = ReturnField(target, speed=0.5, tau=1.0)
    v = field.f(torch.zeros(1, 2)).numpy()[0]
    assert np.linalg.norm(v) == pytest.approx(0.5) and np.allclose(v / np.linalg.norm(v), target / 5)
    z = integrate(field, np.zeros((1, 2)), 40, 0.5, "rk4").numpy()[0]
    assert np.linalg.norm(z[-1] - target) < 1e-3
    assert (np.linalg.norm(np.diff(z, axis=0), axis=1) <= 0.5 * 0.5 + 1e-9).all()


def test_scheduled_weights_ramp_smoothly_and_sum_to_one():
    assert cosine_ramp(-1) == 0 and cosine_ramp(0.5) == pytest.approx(0.5) and cosine_ramp(2) == 1
    a, b = Linear(np.zeros((1, 1)), [1.0]), Linear(np.zeros((1, 1)), [-1.0])
    s = ScheduledField([a, b], [0, 1], [0.0, 10.0], 4.0)
    assert s.weights(5.0) == {0: 1.0} and s.weights(14.5) == {1: 1.0}
    w = s.weights(12.0)
    assert sum(w.values()) == pytest.approx(1.0) and w[1] == pytest.approx(0.5)
    # the velocity goes from +1 to -1 continuously: no step of the rk4 path changes by more than the ramp allows
    z = integrate(s, np.zeros((1, 1)), 40, 0.5, "rk4").numpy()[0, :, 0]
    v = np.diff(z) / 0.5
    assert v[0] == pytest.approx(1.0) and v[-1] == pytest.approx(-1.0)
    assert np.abs(np.diff(v)).max() < 0.5  # a hard switch would change it by 2 in one frame
    with pytest.raises(SmashgError, match="longer than the shortest phase"):
        ScheduledField([a, b], [0, 1], [0.0, 2.0], 4.0)


def test_second_order_models_are_refused_with_a_clear_message():
    import dataclasses

    std = Standardizer(np.zeros(4), np.ones(4))
    a = GestureModel(Dyn(Linear(np.eye(4), np.zeros(4))), std, "a", None, {})
    b = dataclasses.replace(GestureModel(Dyn(Linear(-np.eye(4), np.zeros(4))), std, "b", None, {}), order=2)
    assert common_space({"a": a, "a2": a}).shared
    with pytest.raises(SmashgError, match=r"first-order models; the model\(s\) of 'b' learn a second-order state"):
        common_space({"a": a, "b": b})
