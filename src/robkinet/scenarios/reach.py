"""A generic reaching scenario for any chain (a URDF robot, a DH table): reach a 6-D pose.

The network outputs every joint of the chain; targets are FK of configurations drawn uniformly
within the joint limits (so every target is reachable); success is position within 1 mm,
orientation within 1° and joints within limits. A joint whose limits span [−π, π] is answered
as an angle (periodic, no seam); so is a revolute joint with at least :data:`ANGULAR_SPAN` of
range, about its mid-range and clamped into its limits (``TrainConfig.angular``).

URDF scenarios are named by a spec string that :func:`robkinet.scenarios.scenario` (and so
``load_run``, ``robkinet evaluate`` and ``robkinet sample``) rebuilds them from:
``"urdf:PATH#END_LINK"`` plus optional ``#base=LINK``, ``#mobile``, ``#collide`` (exact
self-collision check) and ``#scene=FILE`` (obstacles, a :class:`~robkinet.collision.Scene`
JSON file; implies ``#collide``) — see :func:`urdf_spec`. With collisions, targets are FK of
collision-free configurations and ``ok`` requires the answer to be collision-free.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import MappingProxyType

import torch

from ..errors import InvalidInputError
from ..kinematics import Chain, exp_so3, make_transform
from ..kinematics.chains import newton_step
from .base import ROT_WEIGHT, Scenario, ScenarioKernelSpec

__all__ = ["ReachScenario", "urdf_spec", "urdf_scenario", "URDF_PREFIX", "URDF_TRAIN_DEFAULTS"]

URDF_PREFIX = "urdf:"
#: configurations drawn once (fixed seed) to measure the workspace's size for the features
_REACH_SAMPLES = 4096
#: a revolute joint with at least this range (radians) is answered as an angle, see
#: :class:`~robkinet.nn.BoundedHead` (the Panda's ±166° joints are; its ±101° shoulder is not)
ANGULAR_SPAN = 1.5 * math.pi
#: the training cost keeps every collision sphere this far (m) from the obstacles and from the
#: other links' spheres; the exact check asks only for no contact
COLLISION_MARGIN = 0.01
#: damping of the Newton step after which training may take the collision cost
#: (``TrainConfig.collision_at``; :meth:`ReachScenario.pose_step_unchecked`)
STEP_DAMPING = 1e-4
#: candidate start configurations the heads' homes are picked from (see ReachScenario.homes)
_HOME_CANDIDATES = 4096
#: the training recipe of a URDF robot (``"urdf:..."`` scenarios; ``robkinet train --urdf``
#: uses it for every field not set by a flag or ``--config``): 8 winner-takes-all heads, new
#: targets every epoch, small batches at a lower rate (the shipped Panda's and UR5's settings),
#: and ``sin``-bounded joints: with the straight-through clamp, a redundant joint the loss keeps
#: pushing past a limit winds up without bound (TIAGo's lift: raw outputs ~3e7 by epoch 26 and
#: the run diverged, at lr 1e-3 and at 5e-4); ``sin`` stops at the limit. The shipped suite arms
#: were trained with it; 150 epochs keep a 6-8-DOF arm within 15 min on one CPU thread (the
#: README's suite table has the measured times). The ``TrainConfig`` defaults (60 epochs, 1 head)
#: leave the UR5 and the Panda far from 1 mm.
URDF_TRAIN_DEFAULTS = MappingProxyType({"epochs": 150, "heads": 8, "batch_size": 128, "lr": 1e-3,
                                        "bound": "sin", "redraw_targets": True, "grad_pca": 0})


class ReachScenario(Scenario):
    """Reach a full pose with any :class:`~robkinet.kinematics.Chain`; outputs = its joints.

    Features: the target position over the workspace's reach (measured from FK of random
    configurations) and the first and third columns of its rotation (9 values).
    Loss: position (m) + ``ROT_WEIGHT`` · rotation (rad, 1° ≙ 1 mm) + joint-limit hinge.
    """

    position_tolerance = 1e-3
    rotation_tolerance = math.radians(1.0)

    def __init__(self, chain: Chain, name: str | None = None, scene=None, collide: bool = False):
        if not isinstance(chain, Chain):
            raise InvalidInputError(f"chain: expected a robkinet Chain, got {type(chain).__name__}")
        if scene is not None or collide:
            from ..collision import CollisionChecker, SphereModel

            #: the exact self- and scene-collision check (see :class:`Scenario`)
            self.collision = CollisionChecker.for_robot(chain, scene)
            #: the differentiable sphere model of the same robot and scene (training's cost)
            self.spheres = SphereModel(chain, self.collision)
        lo, hi = chain.joint_limits
        periodic = tuple(bool(a <= -math.pi + 1e-6 and b >= math.pi - 1e-6)
                         for a, b in zip(lo.tolist(), hi.tolist(), strict=True))
        angular = tuple(r and b - a >= ANGULAR_SPAN
                        for r, a, b in zip(chain.revolute, lo.tolist(), hi.tolist(), strict=True))
        super().__init__(chain, chain.joint_names, lo, hi, periodic, angular=angular)
        self.name = name or f"reach-{chain.name}"
        g = torch.Generator().manual_seed(0)
        u = torch.rand(_REACH_SAMPLES, chain.dof, generator=g, dtype=torch.float64)
        with torch.no_grad():
            p = chain.forward_unchecked(lo + (hi - lo) * u)[..., :3, 3]
        #: largest distance of the end effector from the base origin over random configurations
        self.reach = float(torch.linalg.vector_norm(p, dim=-1).max().clamp_min(1e-3))

    def homes(self, k):
        """Head 0 starts at mid-range (:attr:`home`); the others at configurations spread over
        the inner 60 % of every joint's range (the full turn for periodic joints) by
        farthest-point sampling in range-normalised coordinates from a fixed-seed draw, so that
        heads descend into different solution branches. The network pins only its bounded
        outputs to a home (:meth:`~robkinet.nn.ConfigNet.start_at`); angular ones start from
        the random initialisation, so on the Panda the homes differ at the start only in its
        three bounded joints (spread over all seven as here: what the shipped-style runs used)."""
        k = int(k)
        span = self.upper - self.lower
        g = torch.Generator().manual_seed(0)
        u = torch.rand(_HOME_CANDIDATES, self.out_dim, generator=g, dtype=torch.float64)
        inner = torch.tensor([0.0 if p else 0.2 for p in self.periodic], dtype=torch.float64)
        cand = self.lower + span * (inner + (1 - 2 * inner) * u)
        chosen = [self.home]
        dist = torch.full((len(cand),), math.inf, dtype=torch.float64)
        while len(chosen) < k:
            d = (cand - chosen[-1]) / span
            d = torch.where(torch.tensor(self.periodic), torch.remainder(d + 0.5, 1.0) - 0.5, d)
            dist = torch.minimum(dist, d.norm(dim=-1))
            chosen.append(cand[int(dist.argmax())])
        return torch.stack(chosen[:k])

    def _sample_labelled(self, n, generator):
        """FK of configurations uniform within the limits; with collisions, only of those the
        exact check finds collision-free (drawn until ``n`` are)."""
        q = torch.empty(0, self.out_dim, dtype=torch.float64)
        while len(q) < n:
            u = torch.rand(n - len(q), self.out_dim, generator=generator, dtype=torch.float64)
            draw = self.lower + (self.upper - self.lower) * u
            if self.collision is not None:
                draw = draw[self.collision.check(draw, distances=False).collision_free]
            q = torch.cat([q, draw])
        with torch.no_grad():
            return self.robot.forward_unchecked(q), q

    def features_unchecked(self, targets):
        R = targets[..., :3, :3]
        return torch.cat([targets[..., :3, 3] / self.reach, R[..., :, 0], R[..., :, 2]], dim=-1)

    def loss_from_errors(self, configs, position_error, rotation_error):
        return position_error + ROT_WEIGHT * rotation_error + self.limit_violation(configs)

    def kernel_spec(self):
        """The pose and limits in kernel form (with a collision model, the exact collision
        check runs after the kernels)."""
        chain = self.robot.kernel_spec()
        if chain is None or not self._hooks_of(ReachScenario):
            return None
        return ScenarioKernelSpec("joints", chain, "pose", (0.0, 0.0, 0.0, *[self.reach] * 3),
                                  self.position_tolerance, self.rotation_tolerance,
                                  loss_weights=(ROT_WEIGHT, 1.0, 0.0))

    def collision_cost_unchecked(self, configs):
        """The sphere model's hinge cost at :data:`COLLISION_MARGIN` (None without collisions)."""
        if self.collision is None:
            return None
        return self.spheres.collision_cost_unchecked(configs, COLLISION_MARGIN)

    def pose_step_unchecked(self, configs, targets):
        """One damped Newton step towards the targets
        (:func:`~robkinet.kinematics.chains.newton_step`, damping :data:`STEP_DAMPING`),
        clamped into the joint limits: about where the refinement takes an answer that is a
        few millimetres off (its first LM step, undamped)."""
        q = newton_step(self.robot, configs, targets.to(configs), STEP_DAMPING)
        return torch.minimum(torch.maximum(q, self.lower.to(configs)), self.upper.to(configs))

    def target_from_values(self, values):
        if len(values) not in (3, 6) or not all(math.isfinite(v) for v in values):
            raise InvalidInputError(f"{self.name} target: expected X Y Z [RX RY RZ] (metres; rotation "
                                    f"vector in radians, default none), finite, got {list(values)}")
        v = torch.tensor([float(x) for x in values] + [0.0] * (6 - len(values)), dtype=torch.float64)
        return make_transform(exp_so3(v[3:]), v[:3])[None]


def urdf_spec(path: str | Path, end_link: str, base_link: str | None = None,
              mobile: bool = False, collide: bool = False, scene: str | Path | None = None) -> str:
    """The scenario name of a URDF robot:
    ``"urdf:/abs/path.urdf#END[#base=BASE][#mobile][#collide][#scene=FILE]"`` (a file of
    example-robot-data may be named ``example-robot-data:RELATIVE/PATH.urdf``, which stays as it
    is, so the name works on any machine with the package). ``scene`` is a
    :class:`~robkinet.collision.Scene` JSON file; a relative one is found relative to the run
    directory when the scenario is rebuilt from a run (``load_run``), else to the working
    directory."""
    if not end_link or "#" in end_link or (base_link and "#" in base_link):
        raise InvalidInputError("URDF link names must be non-empty and contain no '#'")
    from ..kinematics.urdf import EXAMPLE_PREFIX

    if not str(path).startswith(EXAMPLE_PREFIX):  # a package file keeps its portable name
        path = Path(path).expanduser().resolve()
    for what, value in (("URDF path", path), ("scene path", scene)):
        if value is not None and "#" in str(value):
            raise InvalidInputError(f"{what} must not contain '#': {value}")
    return (f"{URDF_PREFIX}{path}#{end_link}" + (f"#base={base_link}" if base_link else "")
            + ("#mobile" if mobile else "") + ("#collide" if collide and scene is None else "")
            + (f"#scene={scene}" if scene is not None else ""))


def urdf_scenario(spec: str, base_dir: str | Path | None = None) -> ReachScenario:
    """The :class:`ReachScenario` of a URDF robot from its spec (see :func:`urdf_spec`); a
    relative scene file is looked up in ``base_dir`` (default: the working directory)."""
    from ..collision import Scene
    from ..kinematics.urdf import robot_from_urdf

    parts = spec[len(URDF_PREFIX):].split("#") if spec.startswith(URDF_PREFIX) else []
    if len(parts) < 2 or not parts[0] or not parts[1]:
        raise InvalidInputError(f"URDF scenario {spec!r}: expected 'urdf:PATH#END_LINK"
                                "[#base=LINK][#mobile][#collide][#scene=FILE]'")
    base, mobile, collide, scene = None, False, False, None
    for opt in parts[2:]:
        if opt in ("mobile", "collide"):
            mobile, collide = mobile or opt == "mobile", collide or opt == "collide"
        elif opt.startswith("base="):
            base = opt[len("base="):]
        elif opt.startswith("scene="):
            file = Path(opt[len("scene="):]).expanduser()
            scene = Scene.from_json(file if file.is_absolute() else Path(base_dir or ".") / file)
        else:
            raise InvalidInputError(f"URDF scenario {spec!r}: unknown option {opt!r} "
                                    "(valid: base=LINK, mobile, collide, scene=FILE)")
    scn = ReachScenario(robot_from_urdf(parts[0], parts[1], base, mobile=mobile), name=spec,
                        scene=scene, collide=collide)
    scn.train_defaults = URDF_TRAIN_DEFAULTS
    return scn
