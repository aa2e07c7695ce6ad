import math

import pytest
import torch

from robkinet.errors import InvalidInputError
from robkinet.nn import BOUNDS, BoundedHead, ConfigNet

LO = torch.tensor([-math.pi, -2.0])
HI = torch.tensor([math.pi, 1.0])


@pytest.mark.parametrize("bound", BOUNDS)
def test_head_stays_inside_limits_for_any_raw(bound):
    head = BoundedHead(LO, HI, (True, False), bound)
    raw = torch.randn(1000, 3, generator=torch.Generator().manual_seed(0)) * 1e3
    q = head(raw)
    assert q.shape == (1000, 2)
    assert bool((q >= LO).all()) and bool((q <= HI).all())


def test_periodic_output_has_no_seam():
    head = BoundedHead(LO, HI, (True, False))
    a = torch.linspace(-4 * math.pi, 4 * math.pi, 2001)
    raw = torch.stack([torch.cos(a), torch.sin(a), torch.zeros_like(a)], -1)
    th = head(raw)[:, 0]
    # the angle wraps, but its cosine/sine move continuously with the raw direction
    step = (torch.stack([torch.cos(th), torch.sin(th)], -1).diff(dim=0)).norm(dim=-1)
    assert float(step.max()) < 2 * (a[1] - a[0]) and torch.allclose(torch.cos(th), torch.cos(a), atol=1e-5)


@pytest.mark.parametrize("bound", BOUNDS)
def test_raw_of_inverts_the_head(bound):
    head = BoundedHead(LO, HI, (True, False), bound)
    q = torch.tensor([2.5, -0.7])
    assert torch.allclose(head(head.raw_of(q)), q, atol=1e-5)


def test_sin_bound_reaches_the_limits_exactly():
    head = BoundedHead(LO, HI, (True, False), "sin")
    q = head(torch.tensor([[1.0, 0.0, math.pi / 2], [1.0, 0.0, -math.pi / 2]]))
    assert float(q[0, 1]) == pytest.approx(1.0, abs=1e-6)
    assert float(q[1, 1]) == pytest.approx(-2.0, abs=1e-6)


def test_clamp_bound_passes_gradient_at_the_limit():
    head = BoundedHead(LO, HI, (True, False), "clamp")
    raw = torch.tensor([[1.0, 0.0, 5.0]], requires_grad=True)
    head(raw)[0, 1].backward()
    assert float(raw.grad[0, 2]) == pytest.approx(1.5)  # half range, straight through


def test_start_at_home_answers_home_everywhere_for_bounded_outputs():
    net = ConfigNet(3, LO, HI, (True, False), (32, 32), home=torch.tensor([0.0, 0.5]),
                    home_scale=0.0)
    q = net(torch.randn(64, 3))[:, 0]
    assert torch.allclose(q[:, 1], torch.full((64,), 0.5), atol=1e-5)
    assert float(q[:, 0].detach().std()) > 0  # the periodic output keeps its random start


def test_each_head_starts_at_its_own_home():
    homes = torch.tensor([[0.0, 0.5], [0.0, -1.5], [0.0, 0.8]])
    net = ConfigNet(3, LO, HI, (True, False), (32, 32), home=homes, home_scale=0.0, heads=3)
    q = net(torch.randn(16, 3))
    assert q.shape == (16, 3, 2)
    assert torch.allclose(q[..., 1], homes[:, 1].expand(16, 3), atol=1e-5)
    with pytest.raises(InvalidInputError, match="home"):
        ConfigNet(3, LO, HI, (True, False), (8,), home=homes[:2], heads=3)
    with pytest.raises(InvalidInputError, match="heads"):
        ConfigNet(3, LO, HI, (True, False), (8,), heads=0)


def test_angular_output_follows_the_circle_inside_its_limits_and_passes_gradient():
    lo, hi = torch.tensor([-2.9]), torch.tensor([2.9])
    head = BoundedHead(lo, hi, (False,), "sin", angular=(True,))
    assert head.raw_dim == 2 and head.angular == (True,)
    a = torch.linspace(-math.pi, math.pi, 721)
    q = head(torch.stack([torch.cos(a), torch.sin(a)], -1))[:, 0]
    assert bool((q >= lo).all()) and bool((q <= hi).all())
    inside = a.abs() <= 2.9
    assert torch.allclose(q[inside], a[inside], atol=1e-5)  # mid-range 0: the raw direction's angle
    assert torch.allclose(q[~inside].abs(), torch.tensor(2.9))  # the gap is clamped to a limit
    # straight-through at the limit: a clamped answer still feels the loss (and can come back)
    raw = torch.tensor([[-1.0, 0.01]], requires_grad=True)
    head(raw)[0, 0].backward()
    assert float(raw.grad.abs().sum()) > 0
    # offset range: the angle is measured from mid-range; raw_of/embed invert it
    shifted = BoundedHead(torch.tensor([-0.5]), torch.tensor([5.0]), (False,), "clamp", angular=(True,))
    q = torch.tensor([4.0])
    assert torch.allclose(shifted(shifted.raw_of(q)), q, atol=1e-5)
    assert torch.allclose(shifted.embed(q[None]), shifted.raw_of(q)[None], atol=1e-6)


def test_angular_outputs_keep_their_random_start():
    net = ConfigNet(3, torch.tensor([-2.9, -1.0]), torch.tensor([2.9, 1.0]), (False, False), (32,),
                    home=torch.tensor([0.0, 0.5]), home_scale=0.0, angular=(True, False))
    q = net(torch.randn(64, 3))[:, 0]
    assert torch.allclose(q[:, 1], torch.full((64,), 0.5), atol=1e-5)
    assert float(q[:, 0].detach().std()) > 0
