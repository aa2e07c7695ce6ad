import pytest
import torch

import robkinet as rk
from robkinet.kinematics.transforms import vee_so3
from robkinet.methods import METHOD_NAMES
from robkinet.robots import ROBOT_NAMES
from robkinet.scenarios import SCENARIO_NAMES, urdf_spec

#: a URDF robot beside the registered ones, so URDF chains and scenarios get every property test
PANDA_URDF = ("example-robot-data:panda_description/urdf/panda.urdf", "panda_hand")
URDF_ROBOT = "urdf:panda"
#: every robot and scenario the tests run their properties over: the registries plus one URDF
ROBOTS = [*ROBOT_NAMES, URDF_ROBOT]
SCENARIOS = [*SCENARIO_NAMES, urdf_spec(*PANDA_URDF)]
METHODS = list(METHOD_NAMES)
BATCH_SHAPES = [(), (1,), (3, 5)]


def make_robot(name: str):
    """A robot of :data:`ROBOTS` by name (the URDF one through ``robot_from_urdf``)."""
    return rk.robot_from_urdf(*PANDA_URDF) if name == URDF_ROBOT else rk.robot(name)


@pytest.fixture(params=ROBOTS)
def any_robot(request):
    return make_robot(request.param)


def random_q(robot, shape, dtype=torch.float64, seed=0):
    """Configurations ``shape + (dof,)`` uniform within the robot's joint limits."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = robot.joint_limits
    u = torch.rand(*shape, robot.dof, generator=g, dtype=torch.float64)
    return (lo + (hi - lo) * u).to(dtype)


def fd_geometric_jacobian(chain, q, h=1e-6):
    """Central finite differences of ``chain.forward_unchecked`` in float64 → ``(n, 6, dof)``, rows
    linear velocity then angular velocity (from ``dR Rᵀ``): the reference for ``jacobian``."""
    R = chain.forward_unchecked(q)[:, :3, :3]
    cols = []
    for e in torch.eye(chain.dof, dtype=torch.float64):
        Tp, Tm = chain.forward_unchecked(q + h * e), chain.forward_unchecked(q - h * e)
        dp = (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * h)
        W = (Tp[:, :3, :3] - Tm[:, :3, :3]) / (2 * h) @ R.transpose(1, 2)
        cols.append(torch.cat([dp, vee_so3(W)], 1))
    return torch.stack(cols, dim=-1)
