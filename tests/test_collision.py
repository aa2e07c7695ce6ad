"""robkinet.collision: obstacle scenes (JSON round trip, every bad input) and the exact
Pinocchio/coal checker on the Panda (self-collision pairs, obstacles, signed distances, the shape
conventions, joint-order mapping)."""

import itertools
import json
import math
import xml.etree.ElementTree as ET

import pytest
import torch

import robkinet as rk
from robkinet.collision import CollisionChecker, Obstacle, Scene, default_srdf, obstacle_shape
from robkinet.errors import InvalidInputError, UnknownNameError

pytest.importorskip("pytorch_kinematics")
pin = pytest.importorskip("pinocchio")

PANDA = "example-robot-data:panda_description/urdf/panda.urdf"
HOME = torch.tensor([[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]], dtype=torch.float64)
#: the arm folded back so that the hand is driven into link 2 (found by a seeded random search)
FOLDED = torch.tensor([[2.471, 0.748, 1.424, -2.926, 0.024, 0.678, -0.307]], dtype=torch.float64)
#: the Panda's links with collision geometry, base to fingers
LINKS = [f"panda_link{i}" for i in range(8)] + ["panda_hand", "panda_leftfinger", "panda_rightfinger"]


def tr(x, y, z, R=None) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = torch.tensor([x, y, z], dtype=torch.float64)
    return T


def rot_y(a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float64)


@pytest.fixture(scope="module")
def robot():
    return rk.robot_from_urdf(PANDA, "panda_hand")


@pytest.fixture(scope="module")
def checker(robot):
    return CollisionChecker.for_robot(robot)


def random_q(robot, n, seed):
    lo, hi = robot.joint_limits
    g = torch.Generator().manual_seed(seed)
    return lo + (hi - lo) * torch.rand(n, robot.dof, generator=g, dtype=torch.float64)


def column(result, name):
    return result.distances[:, result.pair_names.index(name)]


# -- self-collision -------------------------------------------------------------------------

def test_self_pairs_are_all_link_pairs_less_adjacent_rigid_and_srdf_disabled(checker):
    srdf = default_srdf(PANDA)
    assert checker.srdf == srdf and srdf.name == "panda.srdf"
    adjacent = {frozenset((LINKS[i], LINKS[i + 1])) for i in range(7)}
    adjacent |= {frozenset(("panda_hand", f)) for f in ("panda_leftfinger", "panda_rightfinger")}
    rigid = {frozenset(("panda_link7", "panda_hand"))}  # through panda_link8, two fixed joints
    disabled = {frozenset((e.get("link1"), e.get("link2")))
                for e in ET.parse(srdf).getroot().iter("disable_collisions")}
    want = {frozenset(p) for p in itertools.combinations(LINKS, 2)} - adjacent - rigid - disabled
    self_names = checker.pair_names[:checker.n_self_pairs]
    assert {frozenset(n.split(" / ")) for n in self_names} == want
    # one pair per two geometries (each finger has four boxes), no pair twice
    count = {link: len(gs) for link, gs in checker.link_geometries.items()}
    assert list(count) == LINKS
    assert checker.n_self_pairs == sum(count[a] * count[b] for a, b in map(tuple, want))
    assert len(checker.geometry_model.collisionPairs) == checker.n_self_pairs == len(checker.pair_names)


def test_home_is_self_collision_free(checker):
    r = checker.check(HOME)
    assert r.collision_free.tolist() == [True]
    assert float(r.min_distance[0]) > 0.05 and float(r.depth[0]) == 0.0
    assert r.pair[0] in checker.pair_names and r.reasons()[0].startswith("free")


def test_without_the_srdf_the_closed_fingers_touch_and_held_values_open_them(robot):
    closed = CollisionChecker.for_robot(robot, srdf=None)
    assert closed.srdf is None and closed.n_self_pairs > 44
    r = closed.check(HOME)
    assert not bool(r.collision_free[0]) and r.pair[0] == "panda_leftfinger / panda_rightfinger"
    opened = CollisionChecker.for_robot(robot, srdf=None,
                                        held={"panda_finger_joint1": 0.01, "panda_finger_joint2": 0.01})
    r = opened.check(HOME, all_pairs=True)
    assert bool(r.collision_free[0])
    fingers = [j for j, n in enumerate(r.pair_names) if n == "panda_leftfinger / panda_rightfinger"]
    assert float(r.distances[0, fingers].min()) == pytest.approx(0.02, abs=1e-3)  # 2 x 0.01 apart


def test_a_folded_arm_collides_with_itself(checker):
    r = checker.check(FOLDED)
    assert r.collision_free.tolist() == [False]
    assert r.pair[0] == "panda_link2 / panda_hand"
    assert float(r.depth[0]) > 0.03 and float(r.min_distance[0]) == -float(r.depth[0])
    assert r.reasons()[0].startswith("collision: panda_link2 / panda_hand (depth")


def test_random_configurations_collide_in_allowed_pairs_and_distance_signs_agree(robot, checker):
    q = random_q(robot, 400, seed=1)
    r = checker.check(q, all_pairs=True)
    hit = ~r.collision_free
    assert 0.005 < float(hit.float().mean()) < 0.3
    allowed = set(checker.pair_names)
    assert all(r.pair[i] in allowed for i in hit.nonzero()[:, 0].tolist())
    # the distances' sign is the collision test's, up to GJK's tolerance at contact
    d = r.min_distance
    assert bool(((d > 0) == r.collision_free)[d.abs() > 1e-6].all())
    assert torch.equal(r.depth, (-d).clamp(min=0))
    assert torch.allclose(r.distances.min(1).values, d) and r.distances.shape == (400, len(r.pair_names))
    fast = checker.check(q, distances=False)
    assert torch.equal(fast.collision_free, r.collision_free) and bool(fast.min_distance.isnan().all())
    assert all((p in allowed) == (not f) for p, f in zip(fast.pair, fast.collision_free.tolist(),
                                                        strict=True))


# -- obstacles ------------------------------------------------------------------------------

def test_a_box_around_the_hand_collides_and_distant_obstacles_do_not(robot):
    hand = robot.forward(HOME)[0]
    centre = (hand @ torch.tensor([0.0, 0.0, 0.05, 1.0], dtype=torch.float64))[:3].tolist()
    near = CollisionChecker.for_robot(robot, Scene([Obstacle.box([0.06, 0.06, 0.06], tr(*centre))]))
    r = near.check(HOME)
    assert not bool(r.collision_free[0]) and float(r.min_distance[0]) < -0.01
    link, obstacle = r.pair[0].split(" / ")
    assert link in ("panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_link7")
    assert obstacle == "obstacle 0 (box)"
    far = Scene([Obstacle.box([0.2, 0.2, 0.2], tr(2, 2, 2)), Obstacle.sphere(0.1, tr(-1.5, 0, 0.5)),
                 Obstacle.capsule(0.05, 0.5, tr(0, 1.5, 0.5))])
    free = CollisionChecker.for_robot(robot, far)
    assert len(free.pair_names) == free.n_self_pairs + 3 * 17  # 17 robot geometries
    r = free.check(HOME, all_pairs=True)
    assert bool(r.collision_free[0]) and float(r.min_distance[0]) > 0.05
    assert float(column(r, "panda_hand / obstacle 0 (box)")[0]) > 1.5


def test_shape_conventions_and_signed_distance_under_the_base_link(robot):
    """panda_link0's collision mesh has a flat bottom at z = 0 (to 3.3e-5 m) under (-0.07, 0): each
    obstacle's top is put ``gap`` below it (or 1 cm into it), which needs full side lengths for
    boxes (also through a rotated pose), full lengths along z for capsules and cylinders."""
    gap = 0.02
    obstacles = [
        Obstacle.box([0.3, 0.3, 0.1], tr(-0.07, 0, -0.05 - gap)),
        Obstacle.box([0.1, 0.3, 0.3], tr(-0.07, 0, -0.05 - gap, rot_y(math.pi / 2))),  # x up
        Obstacle.sphere(0.05, tr(-0.07, 0, -0.05 - gap)),
        Obstacle.capsule(0.03, 0.1, tr(-0.07, 0, -gap - 0.03 - 0.05)),
        Obstacle.cylinder(0.05, 0.1, tr(-0.07, 0, -0.05 - gap)),
        Obstacle.box([0.3, 0.3, 0.1], tr(-0.07, 0, -0.05 + 0.01)),  # 1 cm into the base
        Obstacle.sphere(0.05, tr(-0.07, 0, -0.05 + 0.01)),
    ]
    gaps = [gap] * 5 + [-0.01, -0.01]
    c = CollisionChecker.for_robot(robot, Scene(obstacles))
    r = c.check(HOME, all_pairs=True)
    for i, (o, want) in enumerate(zip(obstacles, gaps, strict=True)):
        d = float(column(r, f"panda_link0 / {o.label(i)}")[0])
        assert d == pytest.approx(want, abs=1e-4), o
    assert not bool(r.collision_free[0]) and float(r.depth[0]) == pytest.approx(0.01, abs=1e-4)
    assert r.pair[0].startswith("panda_link0 / obstacle")
    # the coal shapes themselves
    box, cap = obstacle_shape(Obstacle.box([0.1, 0.2, 0.3])), obstacle_shape(Obstacle.capsule(0.1, 0.4))
    assert box.halfSide.tolist() == pytest.approx([0.05, 0.1, 0.15])
    assert (cap.radius, cap.halfLength) == pytest.approx((0.1, 0.2))


# -- joint order ----------------------------------------------------------------------------

def test_joint_order_maps_by_name(robot, checker):
    q = random_q(robot, 20, seed=2)
    poses = checker.link_poses(q)
    assert list(poses) == LINKS
    # the hand's pose is robkinet's own FK: every joint in its column
    assert float((poses["panda_hand"] - robot.forward(q)).abs().max()) < 1e-9
    # a change in one joint moves the links after it, and only those
    for k in range(7):
        q2 = q.clone()
        q2[:, k] += 0.3
        moved = {link for link, T in checker.link_poses(q2).items()
                 if float((T - poses[link]).abs().max()) > 1e-9}
        assert moved == set(LINKS[k + 1:]), k
    # a checker in another joint order answers the same for the same joints' values
    perm = [6, 0, 5, 1, 4, 2, 3]
    other = CollisionChecker(PANDA, joint_names=[robot.joint_names[i] for i in perm])
    assert torch.equal(other.link_poses(q[:, perm])["panda_hand"], poses["panda_hand"])
    # (to GJK's tolerance: coal warm-starts from the previous call, so the history shows there)
    assert torch.allclose(other.check(q[:, perm]).min_distance, checker.check(q).min_distance,
                          rtol=0.0, atol=1e-10)
    assert CollisionChecker(PANDA, end_link="panda_hand").joint_names == checker.joint_names
    assert len(CollisionChecker(PANDA).joint_names) == 9  # the fingers too, in Pinocchio's order


def test_check_sees_the_joint_that_moved(robot):
    hand = robot.forward(HOME)[0]
    centre = (hand @ torch.tensor([0.0, 0.0, 0.05, 1.0], dtype=torch.float64))[:3].tolist()
    c = CollisionChecker.for_robot(robot, Scene([Obstacle.box([0.06, 0.06, 0.06], tr(*centre))]))
    q = HOME.repeat(3, 1)
    q[1, 0] += 1.0  # the base joint swings the hand out of the box
    q[2, 6] += 1.0  # the last joint spins it about its axis, inside the box
    assert c.check(q).collision_free.tolist() == [False, True, False]


def test_link_geometries_and_their_placements(checker):
    geoms = checker.link_geometries
    assert all(g.kind == "convex" and g.vertices.shape[1] == 3 and 0 <= g.hull_excess < 1e-3
               for link in LINKS[:9] for g in geoms[link])
    finger = geoms["panda_leftfinger"][0]
    assert finger.kind == "box" and finger.size.tolist() == pytest.approx([0.022, 0.015, 0.02])
    assert finger.placement[:3, 3].tolist() == pytest.approx([0.0, 0.0185, 0.011])
    # link pose x placement is where Pinocchio puts the geometry
    Q = checker.full_configuration(FOLDED)
    gdata = checker.geometry_model.createData()
    pin.updateGeometryPlacements(checker.model, checker.model.createData(), checker.geometry_model,
                                 gdata, Q[0])
    poses = checker.link_poses(FOLDED)
    names = [go.name for go in checker.geometry_model.geometryObjects]
    for link, gs in geoms.items():
        for g in gs:
            want = torch.from_numpy(gdata.oMg[names.index(g.name)].homogeneous)
            assert torch.allclose(poses[link][0] @ g.placement, want, atol=1e-12)


# -- checker errors -------------------------------------------------------------------------

def test_checker_rejects_bad_input(robot, checker, tmp_path):
    with pytest.raises(InvalidInputError, match=r"q: expected shape \(\.\.\., 7\)"):
        checker.check(torch.zeros(2, 6))
    with pytest.raises(InvalidInputError, match=r"q: expected shape \(n, 7\)"):
        checker.check(torch.zeros(7))
    with pytest.raises(InvalidInputError, match="NaN"):
        checker.check(torch.full((1, 7), math.nan))
    with pytest.raises(UnknownNameError, match="panda_joint9"):
        CollisionChecker(PANDA, joint_names=["panda_joint1", "panda_joint9"])
    with pytest.raises(InvalidInputError, match="twice"):
        CollisionChecker(PANDA, joint_names=["panda_joint1", "panda_joint1"])
    with pytest.raises(InvalidInputError, match="not both"):
        CollisionChecker(PANDA, joint_names=["panda_joint1"], end_link="panda_hand")
    with pytest.raises(InvalidInputError, match="one of q's joints"):
        CollisionChecker.for_robot(robot, held={"panda_joint1": 0.0})
    with pytest.raises(InvalidInputError, match="finite"):
        CollisionChecker.for_robot(robot, held={"panda_finger_joint1": math.nan})
    with pytest.raises(InvalidInputError, match="does not exist"):
        CollisionChecker(tmp_path / "none.urdf")
    with pytest.raises(InvalidInputError, match="SRDF file .* does not exist"):
        CollisionChecker.for_robot(robot, srdf=tmp_path / "none.srdf")
    (tmp_path / "bad.srdf").write_text("<robot><disable_collisions")
    with pytest.raises(InvalidInputError, match="not a readable SRDF"):
        CollisionChecker.for_robot(robot, srdf=tmp_path / "bad.srdf")
    (tmp_path / "bad.urdf").write_text("<robot name='x'><link")
    with pytest.raises(InvalidInputError, match="Pinocchio cannot load it"):
        CollisionChecker(tmp_path / "bad.urdf")
    with pytest.raises(InvalidInputError, match="expected a Scene"):
        CollisionChecker.for_robot(robot, scene=[Obstacle.sphere(0.1)])
    with pytest.raises(InvalidInputError, match="expected a URDF chain"):
        CollisionChecker.for_robot(rk.robot("ur10e"))


# -- scenes ---------------------------------------------------------------------------------

def sample_scene() -> Scene:
    return Scene([
        Obstacle.box([0.4, 0.3, 0.02], tr(0.5, 0.0, 0.2)),
        Obstacle.sphere(0.1, tr(0.3, 0.3, 0.5, rot_y(0.3))),
        Obstacle.capsule(0.05, 0.4, [[1, 0, 0, 0], [0, 0, -1, 0.2], [0, 1, 0, 0.3], [0, 0, 0, 1]]),
        Obstacle.cylinder(0.08, 0.25),
    ])


def test_scene_dict_and_json_round_trip(tmp_path):
    scene = sample_scene()
    d = scene.to_dict()
    assert list(d) == ["obstacles"] and len(d["obstacles"]) == 4
    assert d["obstacles"][0] == {"type": "box", "size": [0.4, 0.3, 0.02],
                                 "pose": [[1.0, 0.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.0],
                                          [0.0, 0.0, 1.0, 0.2], [0.0, 0.0, 0.0, 1.0]]}
    assert set(d["obstacles"][1]) == {"type", "radius", "pose"}
    assert set(d["obstacles"][2]) == set(d["obstacles"][3]) == {"type", "radius", "length", "pose"}
    assert d["obstacles"][3]["pose"] == torch.eye(4).tolist()
    assert Scene.from_dict(d) == scene and Scene.from_dict(json.loads(json.dumps(d))) == scene
    path = tmp_path / "sub" / "scene.json"
    scene.to_json(path)
    assert json.loads(path.read_text()) == d and Scene.from_json(path) == scene
    assert sorted(p.name for p in path.parent.iterdir()) == ["scene.json"]  # no temporary left
    assert scene.labels() == ["obstacle 0 (box)", "obstacle 1 (sphere)", "obstacle 2 (capsule)",
                              "obstacle 3 (cylinder)"]
    assert len(scene) == 4 and scene[1].radius == 0.1 and list(scene) == list(scene.obstacles)
    assert torch.equal(scene[1].matrix(), tr(0.3, 0.3, 0.5, rot_y(0.3)))
    assert Scene.from_dict({"obstacles": []}) == Scene() and len(Scene()) == 0


def _bad(field, value, kind="sphere"):
    d = sample_scene().to_dict()
    o = dict(d["obstacles"][{"box": 0, "sphere": 1, "capsule": 2}[kind]])
    d["obstacles"][1] = o
    if value is KeyError:
        del o[field]
    else:
        o[field] = value
    return d


SHEAR = [[1, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
MIRROR = [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
BAD_SCENES = {
    "unknown type": (_bad("type", "cone"), "obstacle 1: field 'type': unknown obstacle type 'cone'"),
    "negative size": (_bad("size", [0.1, -0.2, 0.3], "box"),
                      "obstacle 1: field 'size': expected a number > 0"),
    "zero size": (_bad("size", [0.1, 0.0, 0.3], "box"), "obstacle 1: field 'size'"),
    "size of two": (_bad("size", [0.1, 0.2], "box"), r"obstacle 1: field 'size': expected \[sx, sy, sz\]"),
    "negative radius": (_bad("radius", -0.1), "obstacle 1: field 'radius': expected a number > 0"),
    "negative length": (_bad("length", -1.0, "capsule"),
                        "obstacle 1: field 'length': expected a number >= 0"),
    "NaN radius": (_bad("radius", math.nan), "obstacle 1: field 'radius': expected a finite number"),
    "inf in pose": (_bad("pose", [[1, 0, 0, math.inf], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
                    "obstacle 1: field 'pose': expected a finite number"),
    "text radius": (_bad("radius", "0.1"), "obstacle 1: field 'radius': expected a number"),
    "bool radius": (_bad("radius", True), "obstacle 1: field 'radius': expected a number"),
    "missing radius": (_bad("radius", KeyError), "obstacle 1: a sphere needs field 'radius'"),
    "missing pose": (_bad("pose", KeyError), "obstacle 1: a sphere needs field 'pose'"),
    "extra field": (_bad("size", [1, 1, 1]), "obstacle 1: unexpected field 'size' for a sphere"),
    "pose 3x4": (_bad("pose", [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]),
                 "obstacle 1: field 'pose': expected a 4x4 nested list"),
    "sheared pose": (_bad("pose", SHEAR), "obstacle 1: field 'pose': not a rigid transform.*orthonormal"),
    "mirrored pose": (_bad("pose", MIRROR), "obstacle 1: field 'pose': not a rigid transform.*reflection"),
    "bad last row": (_bad("pose", [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]),
                     r"obstacle 1: field 'pose': not a rigid transform: the last row"),
    "obstacle not an object": ({"obstacles": [Obstacle.sphere(1.0).to_dict(), [1, 2]]},
                               "obstacle 1: expected an object"),
    "obstacles not a list": ({"obstacles": {"type": "sphere"}}, "field 'obstacles': expected a list"),
    "no obstacles field": ({}, "needs field 'obstacles'"),
    "extra top-level field": ({"obstacles": [], "units": "mm"}, "unexpected field 'units'"),
    "not an object": ([], r"expected an object \{'obstacles'"),
}


@pytest.mark.parametrize("d, message", BAD_SCENES.values(), ids=BAD_SCENES.keys())
def test_scene_rejects_bad_input(d, message, tmp_path):
    with pytest.raises(InvalidInputError, match=message):
        Scene.from_dict(d)
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(d))  # NaN and inf as JSON's NaN / Infinity extensions
    with pytest.raises(InvalidInputError, match=f"scene file {path}: {message}"):
        Scene.from_json(path)


def test_scene_file_errors_and_direct_constructors(tmp_path):
    with pytest.raises(InvalidInputError, match="cannot be read"):
        Scene.from_json(tmp_path / "missing.json")
    (tmp_path / "cut.json").write_text('{"obstacles": [{"type": "box", ')
    with pytest.raises(InvalidInputError, match="not valid JSON .* line 1"):
        Scene.from_json(tmp_path / "cut.json")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InvalidInputError, match="not UTF-8"):
        Scene.from_json(tmp_path / "bin.json")
    with pytest.raises(InvalidInputError, match="obstacle: field 'size'"):
        Obstacle.box([0.1, 0.1, -0.1])
    with pytest.raises(InvalidInputError, match="obstacle: field 'length': expected a number > 0"):
        Obstacle.cylinder(0.1, 0.0)
    with pytest.raises(InvalidInputError, match="unexpected field 'size' for a sphere"):
        Obstacle("sphere", radius=0.1, size=(1.0, 1.0, 1.0))
    with pytest.raises(InvalidInputError, match="obstacle 1: expected an Obstacle"):
        Scene([Obstacle.sphere(0.1), {"type": "sphere"}])
    o = Obstacle("box", size=[1, 2, 3])  # normalised: floats in tuples, comparable and hashable
    assert o.size == (1.0, 2.0, 3.0) and o == Obstacle.box(torch.tensor([1.0, 2.0, 3.0])) and hash(o)
    assert Obstacle.capsule(0.1, 0.0).length == 0.0  # a capsule of length 0 is a sphere
