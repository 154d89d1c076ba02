"""Robot models: FK of the keypoint links, features, joint sampling.

A :class:`RobotModel` wraps a :class:`~xcontrol.robots.profile.RobotProfile`. Its FK covers only
the serial chains from the body frame's origin link to the keypoint links (a pruned URDF, see
:func:`~xcontrol.robots.urdf.pruned_urdf_xml`), in two implementations that agree to 1e-9 m:

* batched and differentiable through pytorch-kinematics (:meth:`RobotModel.keypoints`), for
  training, evaluation and IK;
* a single-pose numpy path (:meth:`RobotModel.keypoints_single`) for the real-time loop (tens of
  microseconds per pose).

All keypoints are returned in the **body frame** (x forward, y left, z up) in [m]. Joint vectors
are in the order of :attr:`RobotModel.joint_names` (the segment joints, ``LA, RA, TK, LL, RL``).
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np
import pytorch_kinematics as pk
import torch

from xcontrol.errors import RobotModelError
from xcontrol.representation.features import SegmentFeatures, body_features
from xcontrol.representation.skeleton import ARM_KEYPOINTS, KEYPOINTS
from xcontrol.robots.limits import JointLimits
from xcontrol.robots.profile import RobotProfile, load_profile
from xcontrol.robots.urdf import UrdfJoint, joint_origin, parse_urdf, pruned_joints, rpy_matrix


class RobotModel:
    """Kinematics of one robot for xcontrol.

    Args:
        profile: A loaded profile, or a robot name / profile path.
        dtype: Torch dtype of the batched FK (float32 for training, float64 for checks).
    """

    def __init__(self, profile: RobotProfile | str, dtype: torch.dtype = torch.float32) -> None:
        self.profile = profile if isinstance(profile, RobotProfile) else load_profile(profile)
        p = self.profile
        self.name = p.name
        self.joint_names: tuple[str, ...] = p.joint_names
        self.segments: dict[str, tuple[str, ...]] = dict(p.segments)
        self.segment_names: tuple[str, ...] = p.segment_names
        self.limits: JointLimits = p.limits
        self.keypoint_names: tuple[str, ...] = tuple(k for k in KEYPOINTS if k in p.keypoints)
        home = np.array([p.home[j] for j in self.joint_names], dtype=np.float64)
        home.setflags(write=False)
        self.home = home
        self.dtype = dtype

        urdf = parse_urdf(p.urdf_path)
        links = [p.keypoints[k] for k in self.keypoint_names]
        kept = pruned_joints(urdf, p.origin_link, links, set(self.joint_names), p.fixed_joints)
        # Body frame: p_body = R_b^T p_link.
        self._R_body = rpy_matrix(p.body_rpy)
        self._build_fast_fk(kept, links)
        self._chain = _pk_chain(p.origin_link, kept).to(dtype=dtype)
        chain_joints = self._chain.get_joint_parameter_names()
        self._chain_from_cmd = torch.tensor([self.joint_names.index(j) for j in chain_joints],
                                            dtype=torch.long)
        self._frame_idx = self._chain.get_frame_indices(*links)
        self._R_body_t = torch.as_tensor(self._R_body, dtype=dtype)

    # ------------------------------------------------------------------ properties
    @property
    def dof(self) -> int:
        """Number of commanded joints."""
        return len(self.joint_names)

    def segment_slice(self, segment: str) -> slice:
        """Where ``segment``'s joints sit in the joint vector."""
        start = 0
        for s in self.segment_names:
            n = len(self.segments[s])
            if s == segment:
                return slice(start, start + n)
            start += n
        raise RobotModelError(f"robot {self.name!r} has no segment {segment!r}; it has "
                              f"{', '.join(self.segment_names)}")

    @cached_property
    def arm_lengths(self) -> dict[str, tuple[float, float]]:
        """Per arm segment: (upper arm, forearm) length [m], the largest keypoint distance over
        home and 512 seeded uniform samples (where the wrist keypoint sits beyond a wrist joint,
        the distance depends on the pose; the largest is the straight limb)."""
        q = np.vstack([self.home[None],
                       self.sample(512, torch.Generator().manual_seed(0)).double().numpy()])
        idx = {n: i for i, n in enumerate(self.keypoint_names)}
        kp = np.stack([self.keypoints_single(qq) for qq in q])
        out = {}
        for seg in self.segment_names:
            if seg in ARM_KEYPOINTS:
                s, e, w = (kp[:, idx[k]] for k in ARM_KEYPOINTS[seg])
                out[seg] = (float(np.linalg.norm(e - s, axis=-1).max()),
                            float(np.linalg.norm(w - e, axis=-1).max()))
        return out

    @cached_property
    def arm_ratio(self) -> dict[str, float]:
        """Per arm segment: forearm / upper-arm length (the paper's appendix table)."""
        return {s: f / u for s, (u, f) in self.arm_lengths.items()}

    # ------------------------------------------------------------------ batched FK
    def keypoints(self, q: torch.Tensor) -> torch.Tensor:
        """Batched, differentiable keypoint positions.

        Args:
            q: (B, dof) joint positions [rad]/[m] in :attr:`joint_names` order.

        Returns:
            (B, K_r, 3) keypoints [m] in the body frame, :attr:`keypoint_names` order.
        """
        if q.ndim != 2 or q.shape[1] != self.dof:
            raise RobotModelError(f"{self.name}: expected joint batch (B, {self.dof}), "
                                  f"got {tuple(q.shape)}")
        th = q.to(self.dtype).index_select(1, self._chain_from_cmd)
        frames = self._chain.forward_kinematics_tensor(th)  # (F, B, 4, 4)
        pos = frames[self._frame_idx][..., :3, 3].permute(1, 0, 2)  # (B, K, 3)
        return pos @ self._R_body_t  # R^T p for row vectors

    def features(self, q: torch.Tensor) -> dict[str, SegmentFeatures]:
        """Segment features (see :mod:`xcontrol.representation.features`) of (B, dof) joints,
        for the segments this robot has."""
        return body_features(self.keypoints(q), self.segment_names, self.keypoint_names)

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n, dof) joint positions drawn uniformly within the limits (after the margin)."""
        lo = torch.tensor(self.limits.lower, dtype=self.dtype)
        hi = torch.tensor(self.limits.upper, dtype=self.dtype)
        u = torch.rand(n, self.dof, generator=generator, dtype=self.dtype)
        return lo + u * (hi - lo)

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """Clamp (B, dof) joints into the limits (after the margin)."""
        lo = torch.tensor(self.limits.lower, dtype=q.dtype)
        hi = torch.tensor(self.limits.upper, dtype=q.dtype)
        return torch.maximum(torch.minimum(q, hi), lo)

    # ------------------------------------------------------------------ single-pose FK
    def _build_fast_fk(self, kept: list, links: list[str]) -> None:
        """Precompute the single-pose FK. Only movable joints are nodes: fixed joints are folded
        into the transforms of their children. A node's local transform is
        ``A + u B + w C`` where for a revolute joint u = sin q, w = 1 - cos q (Rodrigues) and for
        a prismatic one u = q, w = 0; links hang off a node with a fixed offset."""
        anchor: dict[str, tuple[int, np.ndarray]] = {self.profile.origin_link: (-1, np.eye(4))}
        A, B, C, parent, qidx, revolute, axes = [], [], [], [], [], [], []
        for j in kept:
            pn, P = anchor[j.parent]
            Tj = P @ joint_origin(j)
            if j.type == "fixed":
                anchor[j.child] = (pn, Tj)
                continue
            axis = np.asarray(j.axis, dtype=np.float64)
            axis = axis / np.linalg.norm(axis)
            if j.type in ("revolute", "continuous"):
                K = np.zeros((4, 4))
                K[:3, :3] = [[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]],
                             [-axis[1], axis[0], 0]]
                Bi, Ci = Tj @ K, Tj @ (K @ K)
            else:
                D = np.zeros((4, 4))
                D[:3, 3] = axis
                Bi, Ci = Tj @ D, np.zeros((4, 4))
            anchor[j.child] = (len(A), np.eye(4))
            A.append(Tj)
            B.append(Bi)
            C.append(Ci)
            parent.append(pn)
            qidx.append(self.joint_names.index(j.name))
            revolute.append(j.type in ("revolute", "continuous"))
            axes.append(axis)
        n = len(A)
        # Node n is a constant identity: the origin link, for links anchored there.
        self._fk_A = np.concatenate([np.array(A).reshape(n, 4, 4), np.eye(4)[None]])
        self._fk_B = np.array(B).reshape(n, 4, 4)
        self._fk_C = np.array(C).reshape(n, 4, 4)
        self._fk_qidx = np.array(qidx, dtype=np.int64)
        self._fk_rev = np.array(revolute, dtype=bool)
        self._fk_steps = [(i, p) for i, p in enumerate(parent) if p >= 0]
        self._fk_axis = np.array(axes, dtype=np.float64).reshape(n, 3)

        def at(link: str) -> tuple[int, np.ndarray]:
            node, P = anchor[link]
            return (n if node < 0 else node), P[:, 3].copy()

        kp = [at(link) for link in links]
        self._fk_kp_nodes = np.array([k[0] for k in kp], dtype=np.int64)
        offsets = np.array([k[1][:3] for k in kp]).reshape(len(kp), 3)
        # Most keypoint links sit exactly at a joint frame; only the others need a rotation.
        moved = np.flatnonzero(np.abs(offsets).max(axis=1) > 0)
        self._fk_kp_moved = moved
        self._fk_kp_moved_nodes = self._fk_kp_nodes[moved]
        self._fk_kp_moved_offsets = offsets[moved]
        # Which joint nodes move each keypoint (the node it hangs off and that node's ancestors).
        movers = np.zeros((len(kp), n), dtype=bool)
        for k, (node, _) in enumerate(kp):
            while 0 <= node < n:
                movers[k, node] = True
                node = parent[node]
        self._fk_kp_movers = movers
        # Chain products by depth level (one batched matmul per level) when the tree is bushy
        # enough for that to beat one product per joint (humanoids; not single arms).
        depth = [0] * n
        for i, p in enumerate(parent):
            depth[i] = 0 if p < 0 else depth[p] + 1
        levels = []
        for d in range(1, max(depth, default=0) + 1):
            idx = np.array([i for i in range(n) if depth[i] == d], dtype=np.int64)
            levels.append((idx, np.array([parent[i] for i in idx], dtype=np.int64)))
        self._fk_levels = levels if len(levels) * 2 < len(self._fk_steps) else None
        # Every link of the pruned tree, for drawing: its anchor and its parent link.
        names = [self.profile.origin_link] + [j.child for j in kept]
        self._draw = [at(name) for name in names]
        self._draw_parents = [-1] + [names.index(j.parent) for j in kept]

    def _world_single(self, q: np.ndarray) -> np.ndarray:
        """(n + 1, 4, 4) pose of every node (and the origin, last) in the origin link's frame."""
        qm = np.asarray(q, dtype=np.float64)[self._fk_qidx]
        u = np.where(self._fk_rev, np.sin(qm), qm)
        w = np.where(self._fk_rev, 1.0 - np.cos(qm), 0.0)
        world = self._fk_A.copy()
        world[:-1] += u[:, None, None] * self._fk_B + w[:, None, None] * self._fk_C
        if self._fk_levels is not None:
            for idx, par in self._fk_levels:
                world[idx] = world[par] @ world[idx]
        else:
            for i, p in self._fk_steps:
                np.matmul(world[p], world[i], out=world[i])
        return world

    def keypoints_single(self, q: np.ndarray) -> np.ndarray:
        """Keypoints of one pose, numpy float64, for the real-time path.

        Args:
            q: (dof,) joint positions [rad]/[m].

        Returns:
            (K_r, 3) keypoints [m] in the body frame, :attr:`keypoint_names` order.
        """
        world = self._world_single(q)
        pos = world[self._fk_kp_nodes, :3, 3]
        if self._fk_kp_moved.size:
            R = world[self._fk_kp_moved_nodes, :3, :3]
            pos[self._fk_kp_moved] += np.einsum("kij,kj->ki", R, self._fk_kp_moved_offsets)
        return pos @ self._R_body

    def keypoint_jacobian_single(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints of one pose and their analytic Jacobian, for the real-time path.

        Args:
            q: (dof,) joint positions [rad]/[m].

        Returns:
            ``(keypoints, jacobian)``: (K_r, 3) [m] in the body frame, as
            :meth:`keypoints_single`; (K_r, 3, dof) d keypoint / d q [m/rad] or [m/m] in the
            body frame (revolute joints: ``axis x (p - origin)``; prismatic: ``axis``).
        """
        world = self._world_single(q)
        n = self._fk_axis.shape[0]
        pos = world[self._fk_kp_nodes, :3, 3]
        if self._fk_kp_moved.size:
            R = world[self._fk_kp_moved_nodes, :3, :3]
            pos[self._fk_kp_moved] += np.einsum("kij,kj->ki", R, self._fk_kp_moved_offsets)
        axis_w = np.einsum("nij,nj->ni", world[:n, :3, :3], self._fk_axis)      # (n, 3)
        origin = world[:n, :3, 3]                                               # (n, 3)
        lever = pos[:, None, :] - origin[None]                                  # (K, n, 3)
        col = np.where(self._fk_rev[None, :, None], np.cross(axis_w[None], lever),
                       np.broadcast_to(axis_w[None], lever.shape))
        col = col * self._fk_kp_movers[..., None]
        jac = np.zeros((pos.shape[0], 3, self.dof))
        # A joint appears once in the pruned tree; its column is the sum over its nodes.
        np.add.at(jac, (slice(None), slice(None), self._fk_qidx),
                  np.transpose(col, (0, 2, 1)))
        jac = np.einsum("kdn,de->ken", jac, self._R_body)
        return pos @ self._R_body, jac

    def skeleton_single(self, q: np.ndarray) -> tuple[np.ndarray, list[int]]:
        """All links of the pruned tree for drawing: ``(positions (N+1, 3) [m] body frame,
        parents)``; index 0 is the origin link, ``parents[i]`` is the index of link i's parent
        (-1 for the origin)."""
        world = self._world_single(q)
        pos = np.array([(world[node] @ off)[:3] for node, off in self._draw]) @ self._R_body
        return pos, list(self._draw_parents)

    def ee_single(self, q: np.ndarray, segment: str) -> np.ndarray:
        """(3,) end-effector (wrist keypoint) of arm ``segment`` [m] in the body frame."""
        if segment not in ARM_KEYPOINTS or segment not in self.segment_names:
            raise RobotModelError(f"robot {self.name!r} has no arm segment {segment!r}")
        kp = self.keypoints_single(q)
        return kp[self.keypoint_names.index(ARM_KEYPOINTS[segment][2])]

    def __repr__(self) -> str:
        segs = ", ".join(f"{s}:{len(self.segments[s])}" for s in self.segment_names)
        return f"RobotModel({self.name!r}, dof={self.dof}, segments=[{segs}])"


def _pk_chain(root_link: str, joints: list[UrdfJoint]) -> pk.Chain:
    """A pytorch-kinematics chain of the pruned tree, built in float64 from our own URDF
    parse (pk's URDF reader rounds joint origins through float32)."""
    from pytorch_kinematics.frame import Frame, Joint, Link
    from pytorch_kinematics.transforms import Transform3d

    frames = {root_link: Frame(root_link, link=Link(root_link), joint=Joint(dtype=torch.float64))}
    for j in joints:
        offset = Transform3d(matrix=torch.tensor(joint_origin(j)[None], dtype=torch.float64),
                             dtype=torch.float64)
        jtype = {"continuous": "revolute"}.get(j.type, j.type)
        frame = Frame(j.child, link=Link(j.child),
                      joint=Joint(j.name, offset=offset, joint_type=jtype, axis=j.axis,
                                  dtype=torch.float64))
        frames[j.parent].children.append(frame)
        frames[j.child] = frame
    return pk.Chain(frames[root_link], dtype=torch.float64)


def wrap_angle(x: float) -> float:
    """Wrap an angle to (-pi, pi] [rad]."""
    return math.atan2(math.sin(x), math.cos(x))
