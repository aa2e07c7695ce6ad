"""robkinet.collision.spheres: spheres fitted to the Panda's collision geometry contain it, the
torch sphere model rides on the checker's link poses, its collision cost is differentiable
(gradcheck) and equal to the hinge sum over every pair, its signed distances are coal's, and it
never calls free a configuration the exact checker finds colliding."""

import math

import numpy as np
import pytest
import torch

import robkinet as rk
from robkinet.collision import (
    CollisionChecker,
    LinkGeometry,
    LinkSpheres,
    Obstacle,
    Scene,
    SphereModel,
    agreement,
    fit_spheres,
    near_obstacles,
    obstacle_shape,
    surface_points,
)
from robkinet.collision.spheres import enclosing_ball, geometry_polytope, inner_radius
from robkinet.errors import InvalidInputError

pytest.importorskip("pytorch_kinematics")
pin = pytest.importorskip("pinocchio")

PANDA = "example-robot-data:panda_description/urdf/panda.urdf"
HOME = torch.tensor([[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]], dtype=torch.float64)
#: the arm folded back so that the hand is driven into link 2 (as in test_collision)
FOLDED = torch.tensor([[2.471, 0.748, 1.424, -2.926, 0.024, 0.678, -0.307]], dtype=torch.float64)


def tr(x, y, z) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = torch.tensor([x, y, z], dtype=torch.float64)
    return T


#: a shelf in front of the robot: two boards and a back wall
SHELF = Scene([Obstacle.box([0.3, 0.8, 0.02], tr(0.6, 0.0, 0.3)),
               Obstacle.box([0.3, 0.8, 0.02], tr(0.6, 0.0, 0.7)),
               Obstacle.box([0.02, 0.8, 0.6], tr(0.76, 0.0, 0.5))])


@pytest.fixture(scope="module")
def robot():
    return rk.robot_from_urdf(PANDA, "panda_hand")


@pytest.fixture(scope="module")
def checker(robot):
    return CollisionChecker.for_robot(robot, SHELF)


@pytest.fixture(scope="module")
def model(robot, checker):
    return SphereModel(robot, checker)


def random_q(robot, n, seed):
    lo, hi = robot.joint_limits
    g = torch.Generator().manual_seed(seed)
    return lo + (hi - lo) * torch.rand(n, robot.dof, generator=g, dtype=torch.float64)


def shrunk(model, checker, factor):
    """The same model with every radius times ``factor``: no longer conservative."""
    spheres = {k: LinkSpheres(k, s.centres, s.radii * factor, s.geometry_volume, s.sphere_volume)
               for k, s in model.spheres.items()}
    return SphereModel(model.robot, checker, spheres=spheres)


# -- the fit --------------------------------------------------------------------------------

def test_spheres_contain_every_link_s_geometry(model, checker):
    summary = model.summary()
    assert summary["spheres"] == 66 and summary["link_pairs"] == 20
    assert 0.2 < summary["mean_excess"] < 1.5 and 0.2 < summary["volume_excess"] < 1.0
    missed = 0
    for link, geoms in checker.link_geometries.items():
        s = model.spheres[link]
        assert s.count == 6 and s.sphere_volume > s.geometry_volume > 0
        points = torch.from_numpy(surface_points(geoms, 4000, seed=1))
        assert bool(s.contains(points).all()), link
        for g in geoms:  # the corners too: the hulls' vertices, the boxes' corners
            assert bool(s.contains(torch.from_numpy(geometry_polytope(g).vertices)).all()), link
        # the check can fail: 1 mm smaller spheres leave points out
        smaller = LinkSpheres(link, s.centres, s.radii - 1e-3, 0.0, 0.0)
        missed += int((~smaller.contains(points)).sum())
    assert missed > 100


def _primitive(kind, **fields):
    placement = torch.eye(4, dtype=torch.float64)
    placement[:3, 3] = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
    c, s = math.cos(0.4), math.sin(0.4)
    placement[:3, :3] = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float64)
    return LinkGeometry("link", "link_0", kind, placement, None, fields.get("size"),
                        fields.get("radius"), fields.get("length"), 0.0, None)


def _on_primitive(kind, g, n, rng):
    """Points on the exact surface of a primitive, in its link's frame."""
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if kind == "box":
        h = 0.5 * g.size.numpy()
        x = u / np.abs(u / h).max(1, keepdims=True)  # the ray's exit through the surface
    elif kind == "sphere":
        x = g.radius * u
    elif kind == "capsule":
        x = g.radius * u
        x[:, 2] += np.sign(u[:, 2]) * 0.5 * g.length
    else:  # a cylinder: its side and its caps
        a = rng.uniform(0, 2 * math.pi, n)
        z = rng.uniform(-0.5, 0.5, n) * g.length
        x = np.stack([g.radius * np.cos(a), g.radius * np.sin(a), z], 1)
        cap = rng.random(n) < 0.3
        rr = g.radius * np.sqrt(rng.random(cap.sum()))
        x[cap] = np.stack([rr * np.cos(a[cap]), rr * np.sin(a[cap]),
                           np.sign(z[cap]) * 0.5 * g.length], 1)
    P = g.placement.numpy()
    return x @ P[:3, :3].T + P[:3, 3]


#: one primitive of each kind, with its fields
PRIMITIVES = [
    ("box", {"size": torch.tensor([0.3, 0.1, 0.05], dtype=torch.float64)}),
    ("sphere", {"radius": 0.05}),
    ("capsule", {"radius": 0.04, "length": 0.3}),
    ("cylinder", {"radius": 0.05, "length": 0.2}),
]


@pytest.mark.parametrize("kind, fields", PRIMITIVES)
def test_fit_contains_each_primitive(kind, fields):
    g = _primitive(kind, **fields)
    s = fit_spheres([g], count=4)
    assert s.count == 4 and 0 < s.excess < 2  # containing, and not a loose wrap
    if kind != "sphere":  # an elongated solid: four spheres hug it tighter than one can
        assert s.excess < fit_spheres([g], count=1).excess / 3
    points = _on_primitive(kind, g, 3000, np.random.default_rng(0))
    assert bool(s.contains(torch.from_numpy(points)).all())
    with pytest.raises(InvalidInputError, match="count"):
        fit_spheres([g], count=0)


@pytest.mark.parametrize("kind, fields", PRIMITIVES)
def test_inner_balls_lie_inside_each_primitive_and_touch_its_surface(kind, fields):
    """``inner_radius``: the ball about a point never crosses the primitive's surface (dense
    points on it), reaches it (to 2 mm), and is 0 outside."""
    g = _primitive(kind, **fields)
    rng = np.random.default_rng(1)
    surface = (surface_points([g], 20000, seed=3) if kind == "box"  # (uniform on the faces)
               else _on_primitive(kind, g, 20000, rng))
    if kind == "capsule":  # (_on_primitive gives its caps: the side too)
        a, z = rng.uniform(0, 2 * math.pi, 20000), rng.uniform(-0.5, 0.5, 20000) * g.length
        P = g.placement.numpy()
        side = np.stack([g.radius * np.cos(a), g.radius * np.sin(a), z], 1)
        surface = np.concatenate([surface, side @ P[:3, :3].T + P[:3, 3]])
    lo, hi = surface.min(0), surface.max(0)
    points = lo + (hi - lo) * rng.random((400, 3))
    r = inner_radius(g, points)
    gap = np.linalg.norm(points[:, None] - surface[None], axis=2).min(1)
    inside = r > 0
    assert inside.sum() > 40 and (~inside).sum() > 40
    assert (r[inside] <= gap[inside] + 1e-12).all()
    assert (r[inside] >= gap[inside] - 2e-3).all()
    # and the Panda's hulls: their vertices and surface are outside every inner ball
    if kind == "box":
        hull = next(iter(CollisionChecker(PANDA).link_geometries.values()))[0]
        assert hull.kind == "convex"
        P = geometry_polytope(hull)
        pts = P.vertices.mean(0) + 0.05 * rng.normal(size=(300, 3))
        r = inner_radius(hull, pts)
        on = surface_points([hull], 20000, seed=2)
        gap = np.linalg.norm(pts[:, None] - on[None], axis=2).min(1)
        assert (r > 0).sum() > 30 and (r <= gap + 1e-12).all()
        mesh = LinkGeometry("l", "l_0", "mesh", hull.placement, hull.vertices, None, None, None,
                            0.0, None)
        assert not inner_radius(mesh, pts).any()  # coal tests a mesh's surface: no solid


def test_enclosing_ball_is_the_smallest():
    rng = np.random.default_rng(0)
    for _ in range(20):
        X = rng.normal(size=(int(rng.integers(2, 200)), 3)) * rng.uniform(0.01, 1.0, 3)
        c, r = enclosing_ball(X)
        assert (np.linalg.norm(X - c, axis=1) <= r).all()
        # no move of the centre makes it smaller
        for step in rng.normal(size=(50, 3)) * 1e-3 * r:
            assert np.linalg.norm(X - (c + step), axis=1).max() >= r - 1e-12
    c, r = enclosing_ball(np.array([[0.0, 0, 0], [2.0, 0, 0], [1.0, 0.1, 0]]))
    assert r == pytest.approx(1.0) and c.tolist() == pytest.approx([1.0, 0.0, 0.0])
    tetra = np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])
    assert enclosing_ball(tetra)[1] == pytest.approx(math.sqrt(3))


# -- the model ------------------------------------------------------------------------------

def test_centres_are_the_checker_s_link_poses_applied_to_the_spheres(model, checker, robot):
    q = torch.cat([HOME, FOLDED, random_q(robot, 18, seed=3)])
    C = model.centres(q)
    assert C.shape == (20, model.count, 3) and C.dtype == torch.float64
    poses = checker.link_poses(q)
    k = 0
    for link, s in model.spheres.items():
        T = poses[link]
        want = torch.einsum("nij,sj->nsi", T[:, :3, :3], s.centres) + T[:, None, :3, 3]
        assert float((C[:, k:k + s.count] - want).abs().max()) < 1e-9, link
        assert model.links[k:k + s.count] == (link,) * s.count
        k += s.count
    C32 = model.centres(q.float())
    assert C32.dtype == torch.float32 and float((C32 - C).abs().max()) < 1e-5


def test_cost_is_the_hinge_sum_over_every_pair_and_has_the_right_gradient(model, robot):
    q = torch.cat([FOLDED, random_q(robot, 300, seed=4)])
    for margin in (0.0, 0.02, 0.1):
        d_self, d_obs = model.distances(q)
        dense = torch.relu(margin - d_self).sum(1) + torch.relu(margin - d_obs).flatten(1).sum(1)
        cost = model.collision_cost(q, margin)
        assert torch.allclose(cost, dense, rtol=0.0, atol=1e-12)
        assert torch.equal(cost == 0, model.min_distance(q) >= margin)
    assert d_self.shape == (301, len(model.self_pairs)) and d_obs.shape == (301, model.count, 3)
    # gradients against finite differences, at configurations in contact
    cost = model.collision_cost(q, 0.03)
    hit = q[(cost > 0).nonzero()[:4, 0]].clone().requires_grad_(True)
    assert len(hit) == 4
    assert torch.autograd.gradcheck(lambda x: model.collision_cost(x, 0.03), (hit,))
    # a margin per row, and float32
    margins = torch.tensor([0.0, 0.01, 0.02, 0.03], dtype=torch.float64)
    assert torch.allclose(model.collision_cost(hit.detach(), margins),
                          torch.stack([model.collision_cost(hit[i:i + 1].detach(), float(m))[0]
                                       for i, m in enumerate(margins)]))
    c32 = model.collision_cost(hit.detach().float(), 0.03)
    assert c32.dtype == torch.float32 and torch.allclose(c32.double(), cost[cost > 0][:4], atol=1e-5)


def test_sphere_distances_to_obstacles_are_coal_s(robot, model):
    """Each kind's signed distance is coal's, sphere against shape, separated or penetrating;
    but a cylinder's when the sphere's centre is inside it is checked against its closed form
    (the nearest of the side and the caps): coal's sphere–cylinder penetration depth is up to
    ~5 cm too deep there."""
    coal = pytest.importorskip("coal")
    R = torch.tensor([[0.0, -1.0, 0.0], [0.36, 0.0, 0.933], [-0.933, 0.0, 0.36]], dtype=torch.float64)
    U, _, Vt = torch.linalg.svd(R)
    pose = tr(0.3, 0.1, 0.4)
    pose[:3, :3] = U @ Vt
    obstacles = [Obstacle.box([0.2, 0.1, 0.3], pose), Obstacle.sphere(0.1, pose),
                 Obstacle.capsule(0.05, 0.3, pose), Obstacle.cylinder(0.08, 0.2, pose)]
    model = SphereModel(robot, CollisionChecker.for_robot(robot, Scene(obstacles)), spheres=model.spheres)
    q = random_q(robot, 60, seed=5)
    C = model.centres(q).reshape(-1, 3).numpy()
    d = model.distances(q)[1].reshape(-1, 4)
    r = model.radii.repeat(60).tolist()
    request = coal.DistanceRequest()
    request.gjk_tolerance = request.epa_tolerance = 1e-10
    P = pose.numpy()
    for m, o in enumerate(obstacles):
        T = coal.Transform3s()
        T.setRotation(P[:3, :3])
        T.setTranslation(P[:3, 3])
        shape, worst, inside = obstacle_shape(o), 0.0, 0
        for k, c in enumerate(C):
            x = P[:3, :3].T @ (c - P[:3, 3])
            if o.type == "cylinder" and np.hypot(x[0], x[1]) < o.radius and abs(x[2]) < o.length / 2:
                want = -min(o.radius - np.hypot(x[0], x[1]), o.length / 2 - abs(x[2])) - r[k]
            else:
                ball = coal.Transform3s()
                ball.setTranslation(c)
                want = coal.distance(coal.Sphere(r[k]), ball, shape, T, request, coal.DistanceResult())
            worst = max(worst, abs(float(d[k, m]) - want))
            inside += want < 0
        assert worst < 1e-9 and inside > 20, o.type


def test_a_pose_rigid_to_the_tolerance_is_one_obstacle_for_coal_and_the_spheres(robot, model):
    """A pose whose rotation is orthonormal only to ~1e-5 (accepted: POSE_TOLERANCE): coal's
    placement and the sphere model's obstacle are the same rigid pose, to rounding."""
    c, s_ = math.cos(0.5), math.sin(0.5)
    pose = tr(0.5, -0.1, 0.4)
    pose[:3, :3] = torch.tensor([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    pose[0, :3] *= 1.0 + 3e-5  # within the tolerance, not rigid
    checker = CollisionChecker.for_robot(robot, Scene([Obstacle.box([0.2, 0.3, 0.02], pose)]))
    spheres = SphereModel(robot, checker, spheres=model.spheres)
    placement = checker.geometry_model.geometryObjects[-1].placement
    R, t = np.array(placement.rotation), np.array(placement.translation)
    arrays = spheres.kernel_arrays()
    assert np.abs(arrays[6][0] - R).max() < 1e-12 and np.abs(arrays[7][0] - t).max() < 1e-12
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12
    assert np.abs(pose[:3, :3].numpy() - R).max() > 1e-6  # (the given pose was not rigid)


# -- agreement with the exact checker ---------------------------------------------------------

def test_sphere_free_is_exact_free_and_sphere_distance_is_no_larger(model, checker, robot):
    q = random_q(robot, 300, seed=6)
    table = agreement(model, checker, q, margins=(0.0,))[0.0]
    assert table["n"] == 300 and table["sphere_free_exact_colliding"] == 0
    assert table["both_colliding"] > 20 and table["both_free"] > 200
    assert sum(table[k] for k in ("both_free", "sphere_free_exact_colliding",
                                  "sphere_colliding_exact_free", "both_colliding")) == 300
    # where the exact distance is positive, the spheres' is no larger
    exact = checker.check(q).min_distance
    spheres = model.min_distance(q)
    clear = exact > 0
    assert bool((spheres[clear] <= exact[clear] + 1e-9).all())
    # the check can fail: spheres 20 % too small call colliding configurations free
    small = shrunk(model, checker, 0.8)
    assert agreement(small, checker, q, margins=(0.0,))[0.0]["sphere_free_exact_colliding"] > 0
    # near the shelf, at every margin
    near = near_obstacles(robot, checker, 60, band=(-0.01, 0.03), batch=1024)
    d = checker.check(near, all_pairs=True).distances[:, checker.n_self_pairs:].min(1).values
    assert len(near) == 60 and bool(((d >= -0.01) & (d <= 0.03)).all())
    tables = agreement(model, checker, near)
    assert list(tables) == [0.0, 0.01, 0.02]
    assert all(t["sphere_free_exact_colliding"] == 0 for t in tables.values())
    rejected = [t["sphere_colliding_exact_free"] for t in tables.values()]
    assert rejected == sorted(rejected) and rejected[-1] > rejected[0]


def test_cost_is_zero_at_home_away_from_obstacles_and_positive_at_a_box_on_the_hand(robot, model):
    far = Scene([Obstacle.box([0.2, 0.2, 0.2], tr(2, 2, 2)), Obstacle.sphere(0.1, tr(-1.5, 0, 0.5))])
    model = SphereModel(robot, CollisionChecker.for_robot(robot, far), spheres=model.spheres)
    assert model.collision_cost(HOME, 0.0).tolist() == [0.0]
    assert model.collision_cost(HOME, 0.01).tolist() == [0.0]
    hand = robot.forward(HOME)[0]
    centre = (hand @ torch.tensor([0.0, 0.0, 0.05, 1.0], dtype=torch.float64))[:3].tolist()
    box = Scene([Obstacle.box([0.06] * 3, tr(*centre))])
    boxed = SphereModel(robot, CollisionChecker.for_robot(robot, box), spheres=model.spheres)
    q = HOME.clone().requires_grad_(True)
    cost = boxed.collision_cost(q, 0.0)
    cost.sum().backward()
    assert float(cost.detach()[0]) > 0.05 and float(q.grad.abs().max()) > 0
    # the folded arm collides with itself
    assert float(model.collision_cost(FOLDED)[0]) > 0
    assert not bool(model.free(FOLDED)[0]) and bool(model.free(HOME, 0.01)[0])


def test_bad_input(model, checker, robot):
    with pytest.raises(InvalidInputError, match=r"q: expected shape \(\.\.\., 7\)"):
        model.collision_cost(torch.zeros(2, 6))
    with pytest.raises(InvalidInputError, match=r"q: expected shape \(n, 7\)"):
        model.centres(torch.zeros(7))
    with pytest.raises(InvalidInputError, match="NaN"):
        model.collision_cost(torch.full((1, 7), math.nan))
    with pytest.raises(InvalidInputError, match="margin"):
        model.collision_cost(HOME, torch.zeros(3))
    perm = list(reversed(robot.joint_names))
    with pytest.raises(InvalidInputError, match="not the robot's"):
        SphereModel(robot, CollisionChecker(PANDA, joint_names=perm))
    with pytest.raises(InvalidInputError, match="no spheres for link"):
        SphereModel(robot, checker, spheres={"panda_link0": model.spheres["panda_link0"]})
    with pytest.raises(InvalidInputError, match="scene is not"):
        agreement(model, CollisionChecker.for_robot(robot), HOME)
