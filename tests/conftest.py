import pytest
import torch

import robkinet as rk

ROBOTS = ["planar2", "ur10e", "ammr9"]
BATCH_SHAPES = [(), (1,), (3, 5)]


@pytest.fixture(params=ROBOTS)
def any_robot(request):
    return rk.robot(request.param)


def random_q(robot, shape, dtype=torch.float64, seed=0):
    """Configurations ``shape + (dof,)`` uniform within the robot's joint limits."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = robot.joint_limits
    u = torch.rand(*shape, robot.dof, generator=g, dtype=torch.float64)
    return (lo + (hi - lo) * u).to(dtype)
