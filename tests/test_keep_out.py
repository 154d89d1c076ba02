"""Keep-out volumes: penetration tables, profile parsing, the TIAGo volumes against the URDF's
collision geometry, natural poses on both sides of the boundary, and the Jacobians."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml

from xcontrol.control.timing import FakeClock
from xcontrol.errors import RobotModelError
from xcontrol.nodes.driver import DriverNodeConfig, build_host
from xcontrol.robots.catalog import load_robot
from xcontrol.robots.keepout import (
    POINT_NAMES,
    arm_point_jacobian,
    arm_points,
    arm_rows,
    load_keep_out,
    penetration,
)
from xcontrol.robots.profile import load_profile
from xcontrol.robots.urdf import rpy_matrix

INF = math.inf
UNIT = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))


def boxes(*pairs) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([p[0] for p in pairs], dtype=np.float64).reshape(-1, 3)
    hi = np.array([p[1] for p in pairs], dtype=np.float64).reshape(-1, 3)
    return lo, hi


def feasible_set(robot: str):
    """The host's feasible set, built exactly as the driver node builds it."""
    host, _ = build_host(DriverNodeConfig(robot=robot, driver={"type": "mock"}),
                         clock=FakeClock())
    assert host.feasible is not None
    return host.feasible


# ---------------------------------------------------------------------------------- penetration
@pytest.mark.parametrize("point, depth, normal, box", [
    # Outside every box: no depth, no way out, no box.
    ((2.0, 0.5, 0.5), 0.0, (0, 0, 0), -1),
    ((0.5, 0.5, -1e-9), 0.0, (0, 0, 0), -1),
    # Exactly on a face is not inside (the volumes are open).
    ((1.0, 0.5, 0.5), 0.0, (0, 0, 0), -1),
    # Inside, near one face: the depth is the distance to that face, the normal its outward axis.
    ((0.9, 0.5, 0.5), 0.1, (1, 0, 0), 0),
    ((0.5, 0.05, 0.5), 0.05, (0, -1, 0), 0),
    ((0.4, 0.5, 0.75), 0.25, (0, 0, 1), 0),
    ((0.02, 0.5, 0.5), 0.02, (-1, 0, 0), 0),
])
def test_penetration_one_box(point, depth, normal, box) -> None:
    lo, hi = boxes(UNIT)
    d, n, b = penetration(np.array([point]), lo, hi)
    assert d.shape == (1,) and n.shape == (1, 3) and b.shape == (1,)
    assert d[0] == pytest.approx(depth, abs=1e-12)
    np.testing.assert_array_equal(n[0], normal)
    assert b[0] == box


def test_penetration_deepest_of_two_overlapping_boxes_wins() -> None:
    # (0.8, 0.5, 0.5) is 0.2 deep in the unit box (out through +x) and 0.3 deep in the box
    # x in [0.5, 2] (out through -x): the second is the one to get out of.
    a = UNIT
    c = ((0.5, 0.0, 0.0), (2.0, 1.0, 1.0))
    p = np.array([[0.8, 0.5, 0.5]])
    for order, expect_box in (((a, c), 1), ((c, a), 0)):
        d, n, b = penetration(p, *boxes(*order))
        assert d[0] == pytest.approx(0.3)
        np.testing.assert_array_equal(n[0], (-1, 0, 0))
        assert b[0] == expect_box


def test_penetration_never_exits_through_an_unbounded_side() -> None:
    # The table of a Gen3: everything below x = 0, unbounded on every other side.
    table = ((-INF, -INF, -INF), (0.0, INF, INF))
    # A slab unbounded towards -x: however far a point is along -x, the way out is through
    # one of its five finite faces.
    slab = ((-INF, -10.0, -10.0), (1.0, 10.0, 10.0))
    lo, hi = boxes(table, slab)
    pts = np.array([[-3.0, 1e6, -1e6],       # deep under the table, far out sideways
                    [0.5, 0.0, 0.0],         # above the table, in the slab: 0.5 below its top
                    [-1e9, 0.0, 0.0]])       # very deep in both: the table's 1e9 wins
    d, n, b = penetration(pts, lo, hi)
    np.testing.assert_allclose(d, [3.0, 0.5, 1e9])
    np.testing.assert_array_equal(n, [[1, 0, 0]] * 3)
    np.testing.assert_array_equal(b, [0, 1, 0])
    assert np.isfinite(d).all() and np.isfinite(n).all()


@pytest.mark.parametrize("point", [(math.nan, 0.5, 0.5), (0.5, INF, 0.5), (-INF, 0.0, 0.0)])
def test_penetration_non_finite_point_is_infinitely_deep(point) -> None:
    table = ((-INF, -INF, -INF), (0.0, INF, INF))
    lo, hi = boxes(UNIT, table)
    d, n, b = penetration(np.array([point, (0.5, 0.5, 0.5)]), lo, hi)
    assert d[0] == INF and b[0] == -1
    np.testing.assert_array_equal(n[0], 0.0)
    assert d[1] == pytest.approx(0.5) and b[1] == 0        # the finite point next to it is fine


def test_penetration_without_boxes() -> None:
    lo, hi = boxes()
    assert lo.shape == (0, 3)
    d, n, b = penetration(np.array([[0.0, 0.0, 0.0], [math.nan, 0.0, 0.0]]), lo, hi)
    np.testing.assert_array_equal(d, [0.0, INF])
    np.testing.assert_array_equal(n, 0.0)
    np.testing.assert_array_equal(b, [-1, -1])


def test_arm_points_and_rows() -> None:
    kp = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.3], [0.2, 0.0, -0.3],     # a bent arm
                   [0.0, -0.3, 0.0], [0.0, -0.3, -0.3], [0.0, -0.3, -0.3]])  # zero forearm
    pts = arm_points(kp, ((0, 1, 2), (3, 4, 5)), 0.1)
    np.testing.assert_allclose(pts, [[0, 0, -0.3], [0.1, 0, -0.3], [0.2, 0, -0.3],
                                     [0.3, 0, -0.3],                # hand along the forearm
                                     [0, -0.3, -0.3], [0, -0.3, -0.3], [0, -0.3, -0.3],
                                     [0, -0.3, -0.3]])              # no direction: the wrist
    names = ("l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist")
    rows, labels = arm_rows(names, ("RA", "TK"))
    assert rows == ((3, 4, 5),)
    assert labels == tuple(f"RA {p}" for p in POINT_NAMES)


# -------------------------------------------------------------------------------- load_keep_out
VOL = {"name": "base", "min": [-0.2, -0.25, -1.0], "max": [0.3, 0.25, -0.74]}


def test_load_keep_out_inflates_and_keeps_infinite_sides() -> None:
    spec = yaml.safe_load("""
      margin: 0.03
      hand: 0.13
      volumes:
        - {name: base, min: [-0.2, -0.25, -1.0], max: [0.3, 0.25, -0.74]}
        - {name: floor, min: [-.inf, -.inf, -.inf], max: [.inf, .inf, -1.0],
           source: "the ground"}
    """)
    ko = load_keep_out(spec, "p: keep_out")
    assert ko and ko.names == ("base", "floor") and ko.hand_m == 0.13
    np.testing.assert_allclose(ko.lower, [[-0.23, -0.28, -1.03], [-INF, -INF, -INF]])
    np.testing.assert_allclose(ko.upper, [[0.33, 0.28, -0.71], [INF, INF, -0.97]])
    assert ko.boxes[1].source == "the ground" and ko.boxes[0].lower == (-0.2, -0.25, -1.0)
    with pytest.raises(ValueError):
        ko.lower[0, 0] = 0.0                                   # read-only: shared by the host
    empty = load_keep_out(None, "p: keep_out")
    assert not empty and empty.lower.shape == (0, 3)


@pytest.mark.parametrize("spec, message", [
    ([VOL], r"p: keep_out: expected a mapping"),
    ({"margin": 0.03, "colour": "red"}, r"p: keep_out: unknown key\(s\) \['colour'\]"),
    ({"volumes": VOL}, r"p: keep_out\.volumes: expected a list"),
    ({"volumes": [{"min": VOL["min"], "max": VOL["max"]}]},
     r"p: keep_out\.volumes\[0\]: needs name, min, max"),
    ({"volumes": [VOL, {"name": "x", "max": VOL["max"]}]},
     r"p: keep_out\.volumes\[1\]: needs name, min, max"),
    ({"volumes": [{"name": "x", "min": VOL["min"]}]}, r"volumes\[0\]: needs name, min, max"),
    ({"volumes": ["base"]}, r"volumes\[0\]: needs name, min, max"),
    ({"volumes": [{**VOL, "colour": 1}]}, r"volumes\[0\]: unknown key\(s\) \['colour'\]"),
    ({"volumes": [{**VOL, "max": [0.3, -0.25, -0.74]}]},
     r"volumes\[0\]: min \[.*\] must be below max"),
    ({"volumes": [{**VOL, "min": VOL["max"]}]}, r"volumes\[0\]: min .* must be below max"),
    ({"volumes": [{**VOL, "min": ["a", 0, 0]}]}, r"volumes\[0\]\.min: expected three numbers"),
    ({"volumes": [{**VOL, "max": [1, 2]}]}, r"volumes\[0\]\.max: expected three numbers"),
    ({"volumes": [{**VOL, "max": 0.5}]}, r"volumes\[0\]\.max: expected three numbers"),
    ({"volumes": [{**VOL, "min": [math.nan, 0, 0]}]}, r"volumes\[0\]\.min: expected three"),
    ({"volumes": [{**VOL, "min": None}]}, r"volumes\[0\]\.min: expected three numbers"),
    ({"margin": -0.01}, r"p: keep_out\.margin: must be in \[0, 0\.5\]"),
    ({"margin": 30.0}, r"p: keep_out\.margin: must be in \[0, 0\.5\]"),   # cm, not m
    ({"margin": math.inf}, r"keep_out\.margin: must be in"),
    ({"margin": math.nan}, r"keep_out\.margin: must be in"),
    ({"margin": "3 cm"}, r"keep_out\.margin: expected a length"),
    ({"hand": -0.1}, r"p: keep_out\.hand: must be in \[0, 0\.5\]"),
    ({"hand": 130}, r"keep_out\.hand: must be in"),
    ({"hand": [0.1]}, r"keep_out\.hand: expected a length"),
])
def test_load_keep_out_refusals_name_the_key(spec, message) -> None:
    with pytest.raises(RobotModelError, match=message):
        load_keep_out(spec, "p: keep_out")


# ----------------------------------------------------------------------- TIAGo against the URDF
#: Which URDF collision geometry each TIAGo volume bounds: (link, geometry file or kind, side of
#: the collision origin in y for the two shoulder meshes the link carries).
TIAGO_GEOMETRY = {
    "base": [("base_link", "base_collision.stl", 0)],
    "torso_column": [("torso_fixed_column_link", "box", 0)],
    "torso_lift": [("torso_lift_link", "torso_lift_collision_core.dae", 0)],
    "shoulder_left": [("torso_lift_link", "torso_lift_collision_shoulder.dae", +1)],
    "shoulder_right": [("torso_lift_link", "torso_lift_collision_shoulder.dae", -1)],
    "neck": [("torso_lift_link", "torso_lift_collision_neck.dae", 0)],
    "head": [("head_1_link", "head_1_collision.dae", 0),
             ("head_2_link", "head_2_collision.dae", 0)],
}


def _floats(text: str | None, default: str) -> np.ndarray:
    return np.array([float(x) for x in (text or default).split()], dtype=np.float64)


def _geometry_vertices(geom: ET.Element, share: Path, trimesh) -> tuple[str, np.ndarray]:
    """(kind, vertices in the collision element's frame) of one URDF <geometry>."""
    (shape,) = list(geom)
    if shape.tag == "box":
        half = _floats(shape.get("size"), "") / 2.0
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return "box", corners * half
    if shape.tag == "cylinder":
        r, length = float(shape.get("radius")), float(shape.get("length"))
        t = np.linspace(0.0, 2 * math.pi, 360, endpoint=False)
        rim = np.stack([r * np.cos(t), r * np.sin(t)], axis=1)
        return "cylinder", np.concatenate([np.c_[rim, np.full(len(t), z)]
                                           for z in (-length / 2, length / 2)])
    if shape.tag == "sphere":
        r = float(shape.get("radius"))
        return "sphere", np.concatenate([np.eye(3) * r, -np.eye(3) * r])
    assert shape.tag == "mesh", shape.tag
    url = shape.get("filename")
    prefix = "package://example-robot-data/"
    assert url.startswith(prefix), url
    path = share / url[len(prefix):]
    mesh = trimesh.load(str(path), force="mesh")
    verts = np.asarray(mesh.vertices, dtype=np.float64) * _floats(shape.get("scale"), "1 1 1")
    assert len(verts) > 10, path
    return path.name, verts


@pytest.fixture(scope="module")
def tiago_collision_geometry():
    """Every collision element of the TIAGo URDF that a volume cites, as vertices in the body
    frame: ``{(link, kind, side): (P, 3)}``."""
    trimesh = pytest.importorskip("trimesh")
    pytest.importorskip("collada")           # trimesh reads the .dae meshes with pycollada
    import pytorch_kinematics as pk
    import torch

    profile = load_profile("tiago_dual")
    urdf = Path(profile.urdf_path)
    text = urdf.read_text()
    share = Path(str(urdf).split("/robots/")[0])         # .../share/example-robot-data
    chain = pk.build_chain_from_urdf(text.encode()).to(dtype=torch.float64)
    names = chain.get_joint_parameter_names()
    th = torch.zeros(1, len(names), dtype=torch.float64)
    for joint, value in profile.fixed_joints.items():   # torso 0.15 m, head 0/0
        th[0, names.index(joint)] = value
    fk = chain.forward_kinematics(th)
    origin_inv = np.linalg.inv(fk[profile.origin_link].get_matrix()[0].numpy())
    R_body = rpy_matrix(profile.body_rpy)

    wanted = {(link, kind) for entries in TIAGO_GEOMETRY.values() for link, kind, _ in entries}
    out: dict[tuple[str, str, int], np.ndarray] = {}
    for link in ET.fromstring(text).findall("link"):
        for coll in link.findall("collision"):
            kind, verts = _geometry_vertices(coll.find("geometry"), share, trimesh)
            if (link.get("name"), kind) not in wanted:
                continue
            o = coll.find("origin")
            xyz = _floats(o.get("xyz") if o is not None else None, "0 0 0")
            rpy = _floats(o.get("rpy") if o is not None else None, "0 0 0")
            in_link = verts @ rpy_matrix(tuple(rpy)).T + xyz
            T = origin_inv @ fk[link.get("name")].get_matrix()[0].numpy()
            in_origin = in_link @ T[:3, :3].T + T[:3, 3]
            side = int(np.sign(xyz[1])) if kind == "torso_lift_collision_shoulder.dae" else 0
            key = (link.get("name"), kind, side)
            assert key not in out, f"two collision elements match {key}"
            out[key] = in_origin @ R_body                   # p_body = R_b^T p_origin
    return profile, out


def test_tiago_volumes_are_the_bounding_boxes_of_their_urdf_geometry(
        tiago_collision_geometry) -> None:
    profile, geometry = tiago_collision_geometry
    ko = profile.keep_out
    assert ko.margin_m == 0.03 and ko.hand_m == 0.13
    covered = set(TIAGO_GEOMETRY) | {"floor"}
    assert set(ko.names) == covered, "every volume must be checked against its geometry"
    for box in ko.boxes:
        if box.name == "floor":
            continue
        entries = TIAGO_GEOMETRY[box.name]
        for link, _, _ in entries:
            assert link in box.source, (box.name, box.source)
        verts = np.concatenate([geometry[e] for e in entries])
        lo, hi = np.array(box.lower), np.array(box.upper)
        bb_lo, bb_hi = verts.min(axis=0), verts.max(axis=0)
        # Every vertex of the geometry inside the (un-inflated) box, within 1 mm ...
        assert (verts >= lo - 1e-3).all() and (verts <= hi + 1e-3).all(), (
            f"{box.name}: geometry {bb_lo.round(4)}..{bb_hi.round(4)} sticks out of "
            f"{lo}..{hi}")
        # ... and the box no bigger than the geometry's bounding box by over 1 cm a side.
        assert (lo >= bb_lo - 0.01).all() and (hi <= bb_hi + 0.01).all(), (
            f"{box.name}: box {lo}..{hi} is larger than the geometry "
            f"{bb_lo.round(4)}..{bb_hi.round(4)}")


def test_tiago_floor_is_the_lowest_point_of_the_base(tiago_collision_geometry) -> None:
    profile, geometry = tiago_collision_geometry
    floor = profile.keep_out.boxes[profile.keep_out.names.index("floor")]
    assert floor.lower == (-INF, -INF, -INF) and floor.upper[:2] == (INF, INF)
    base = geometry[("base_link", "base_collision.stl", 0)]
    assert floor.upper[2] == pytest.approx(base[:, 2].min(), abs=1e-3)


# --------------------------------------------------------------------- natural poses, geometry
def test_home_poses_are_outside_every_inflated_volume() -> None:
    for robot in ("tiago_dual", "kinova_gen3"):
        model = load_robot(robot)
        dist, what = feasible_set(robot).check(model.home)
        assert (dist, what) == (0.0, ""), f"{robot} home: {what}"


def test_gen3_wrist_below_the_mounting_surface_is_inside_the_table() -> None:
    # Body x is the height above the mounting surface (base_link z). From home, leaning the
    # shoulder (joint 2) out to 1.4 rad with the elbow (joint 4) at 1.6 rad puts the flange
    # 3 cm below the table top, out over the table edge.
    model = load_robot("kinova_gen3")
    q = model.home.copy()
    q[1], q[3] = 1.4, 1.6
    wrist = model.ee_single(q, "RA")
    assert wrist[0] < 0.0
    dist, what = feasible_set("kinova_gen3").check(q)
    assert dist > 0.1 and "'table'" in what and what.startswith("RA hand tip")
    # The same arm a little higher (joint 2 at 0.9 rad) keeps flange and hand clear.
    q[1] = 0.9
    assert model.ee_single(q, "RA")[0] > 0.15
    assert feasible_set("kinova_gen3").check(q) == (0.0, "")


def _tiago_right_arm(j2: float, j3: float, j4: float) -> np.ndarray:
    """TIAGo with the left arm at home and the right arm at zero but for joints 2-4."""
    model = load_robot("tiago_dual")
    q = model.home.copy()
    s = model.segment_slice("RA")
    q[s] = 0.0
    q[s.start + 1], q[s.start + 2], q[s.start + 3] = j2, j3, j4
    return q


def test_tiago_arm_hanging_down_beside_the_base_is_allowed() -> None:
    # The base is 0.50 m wide (|y| <= 0.25 plus the 0.03 margin) and its top is at z = -0.74.
    # The right arm at zero points sideways from the shoulder (y = -0.23); lowering it with the
    # shoulder pitch (joint 2) and keeping the elbow (joint 4) nearly straight hangs the
    # forearm straight down beside the base. Such a pose must not be caught by the base, the
    # torso column or the shoulder volumes. The arm is long enough for a hanging hand to reach
    # into the floor margin (fingertips 1 cm above the ground): those, touching the floor, are
    # not "hanging beside the base" and are left out of the search.
    model = load_robot("tiago_dual")
    feasible = feasible_set("tiago_dual")
    ko = model.profile.keep_out
    floor_top = ko.upper[ko.names.index("floor"), 2]
    rows, _ = arm_rows(model.keypoint_names, ("RA",))
    s = model.segment_slice("RA")
    lo, hi = model.limits.lower, model.limits.upper
    found = []
    for j2 in np.linspace(lo[s.start + 1], hi[s.start + 1], 25):
        for j4 in np.linspace(lo[s.start + 3], hi[s.start + 3], 25):
            q = _tiago_right_arm(j2, 0.0, j4)
            elbow, _, wrist, tip = arm_points(model.keypoints_single(q), rows, ko.hand_m)
            fore = (wrist - elbow) / np.linalg.norm(wrist - elbow)
            hanging = fore[2] < -math.cos(math.radians(20))       # within 20 deg of down
            if hanging and abs(wrist[1]) > 0.31 and wrist[2] < -0.7 and tip[2] > floor_top:
                found.append((q, wrist))
    assert len(found) >= 5
    for q, wrist in found:
        assert wrist[2] < -0.74                                   # below the base top
        dist, what = feasible.check(q)
        assert dist == 0.0, f"arm hanging beside the base at wrist {wrist.round(3)}: {what}"


@pytest.mark.parametrize("j2, j3, j4, volume, label", [
    # From the hanging arm, rolling the upper arm by ~pi (joint 3) and bending the elbow
    # 0.5 rad swings the forearm inwards under the shoulder: the hand goes into the base top.
    (1.5, 3.09, 0.5, "base", "RA hand tip"),
    (1.5, 2.71, 0.5, "base", "RA wrist"),
    # With the upper arm less low (1.2 rad) and the elbow bent 1.5 rad the hand points at the
    # torso column below the lift.
    (1.2, 3.09, 1.5, "torso_column", "RA wrist"),
])
def test_tiago_hand_pushed_into_the_base_or_the_column_is_not_allowed(j2, j3, j4, volume,
                                                                      label) -> None:
    model = load_robot("tiago_dual")
    ko = model.profile.keep_out
    q = _tiago_right_arm(j2, j3, j4)
    rows, labels = arm_rows(model.keypoint_names, model.segment_names)
    pts = arm_points(model.keypoints_single(q), rows, ko.hand_m)
    box = ko.boxes[ko.names.index(volume)]
    point = pts[labels.index(label)]
    # The geometry first: that point is inside the volume's un-inflated box.
    assert (np.array(box.lower) < point).all() and (point < np.array(box.upper)).all()
    depth, _, which = penetration(pts, ko.lower, ko.upper)
    assert ko.names[which[labels.index(label)]] == volume
    dist, what = feasible_set("tiago_dual").check(q)
    assert dist == pytest.approx(depth.max()) and dist > 0.03
    assert "inside the keep-out volume" in what and what.startswith("RA ")


# ------------------------------------------------------------------------------------ Jacobians
def _numeric(fn, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    cols = [(fn(q + h * e) - fn(q - h * e)) / (2 * h) for e in np.eye(q.size)]
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("robot", ["tiago_dual", "kinova_gen3", "g1"])
def test_keypoint_jacobian_matches_finite_differences(robot) -> None:
    model = load_robot(robot)
    rng = np.random.default_rng(11)
    for q in [model.home, *rng.uniform(model.limits.lower, model.limits.upper, (4, model.dof))]:
        kp, jac = model.keypoint_jacobian_single(q)
        np.testing.assert_array_equal(kp, model.keypoints_single(q))
        assert jac.shape == (len(model.keypoint_names), 3, model.dof)
        np.testing.assert_allclose(jac, _numeric(model.keypoints_single, q), atol=1e-6, rtol=0)


@pytest.mark.parametrize("robot", ["tiago_dual", "kinova_gen3"])
def test_arm_point_jacobian_matches_finite_differences(robot) -> None:
    model = load_robot(robot)
    hand = model.profile.keep_out.hand_m
    assert hand > 0.0
    rows, _ = arm_rows(model.keypoint_names, model.segment_names)
    rng = np.random.default_rng(12)

    def points(q: np.ndarray) -> np.ndarray:
        return arm_points(model.keypoints_single(q), rows, hand)

    for q in [model.home, *rng.uniform(model.limits.lower, model.limits.upper, (4, model.dof))]:
        kp, jac = model.keypoint_jacobian_single(q)
        pj = arm_point_jacobian(kp, jac, rows, hand)
        assert pj.shape == (4 * len(rows), 3, model.dof)
        np.testing.assert_allclose(pj, _numeric(points, q), atol=1e-6, rtol=0)
