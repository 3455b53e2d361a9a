"""NumPy forward kinematics and point Jacobians of a pytorch-kinematics chain, for small batches.

The retargeter solves a 16-joint least-squares problem every frame at batch 1. One Levenberg-Marquardt
iteration is ~80 array operations on 4x4 and 16x16 matrices; torch spends ~5-10 us dispatching each op,
numpy ~1 us, so at this size the dispatch, not the arithmetic, is the cost. This module takes the chain's
static geometry (link and joint offsets, axes, parents) from ``pytorch_kinematics`` once and evaluates it with
numpy, level by level (all frames at one tree depth in one batched matmul), as pytorch-kinematics does.
:class:`TreeFK` checks itself against ``chain.forward_kinematics_tensor`` on construction.

Frames: everything is expressed in the chain's root ("world") frame; for the LEAP hand chain built with
``body="palm"`` that is the palm body frame. Units: m, rad.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TreeFK"]


def _skew(a: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    k = np.zeros(a.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -a[..., 2], a[..., 1], -a[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = a[..., 2], -a[..., 1], a[..., 0]
    return k


class TreeFK:
    """Frame poses and point Jacobians of a revolute/fixed-joint tree, batched over joint vectors.

    ``joint_order`` names the columns of ``q`` (e.g. ``keys.FINGER_JOINTS``); they are mapped to the
    chain's joints by name. All arrays are float64.
    """

    def __init__(self, chain, joint_order: tuple[str, ...]):
        names = list(chain.get_joint_parameter_names())
        types = [int(t) for t in chain.joint_type_indices.tolist()]
        if any(t == 2 for t in types):
            raise ValueError("TreeFK handles revolute and fixed joints only (the chain has a prismatic joint)")
        F = len(types)
        eye = np.eye(4)
        static = np.empty((F, 4, 4))
        for i in range(F):
            lo = chain.link_offsets[i]
            jo = chain.joint_offsets[i]
            lo = eye if lo is None else lo.detach().double().numpy().reshape(4, 4)
            jo = eye if jo is None else jo.detach().double().numpy().reshape(4, 4)
            static[i] = lo @ jo                                            # as pytorch-kinematics composes them
        self._R0, self._t0 = static[:, :3, :3].copy(), static[:, :3, 3].copy()   # (F, 3, 3), (F, 3)
        parents = [int(p[-2]) if len(p) > 1 else -1 for p in chain.parents_indices]
        depth = [len(p) - 1 for p in chain.parents_indices]
        self.n_frames, self.n_dof = F, len(joint_order)
        self.levels = [np.array([f for f in range(F) if depth[f] == d]) for d in range(max(depth) + 1)]
        self.parent = np.array(parents)
        jidx = chain.joint_indices.tolist()
        # frame f turns about axis[f] by q[:, frame_dof[f]]; fixed frames read the padded zero column n_dof
        self.frame_dof = np.array([joint_order.index(names[j]) if types[f] == 1 else self.n_dof
                                   for f, j in enumerate(jidx)])
        axes = chain.axes.detach().double().numpy()
        ax = np.array([axes[j] if types[f] == 1 else np.zeros(3) for f, j in enumerate(jidx)])
        self._axis = ax                                                    # (F, 3), zero for fixed frames
        self._K, self._K2 = _skew(ax), _skew(ax) @ _skew(ax)               # Rodrigues: I + s K + (1 - c) K^2
        self.dof_frame = np.array([list(self.frame_dof).index(k) for k in range(self.n_dof)])
        self.dof_axis = ax[self.dof_frame]                                 # (n, 3) in the joint's own frame
        self.ancestors = [set(int(a) for a in p) for p in chain.parents_indices]
        self.frame_mask = self.point_mask(range(F))                        # (F, n)
        self._check(chain, names, joint_order)

    def kernel_geometry(self) -> tuple:
        """The chain for :mod:`admitdiff.teleop.retarget_kernels`: (R0 (F, 3, 3), t0 (F, 3), parent (F,),
        frame_dof (F,) with -1 for fixed frames, axis (F, 3), dof_frame (n,), dof_axis (n, 3))."""
        fd = np.where(self.frame_dof == self.n_dof, -1, self.frame_dof).astype(np.int64)
        return (np.ascontiguousarray(self._R0), np.ascontiguousarray(self._t0), self.parent.astype(np.int64), fd,
                np.ascontiguousarray(self._axis), self.dof_frame.astype(np.int64), np.ascontiguousarray(self.dof_axis))

    # ---- poses ------------------------------------------------------------------------------------------
    def poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, n) rad -> rotations (B, F, 3, 3) and positions (B, F, 3) m of every frame, root frame."""
        B = q.shape[0]
        th = np.concatenate((q, np.zeros((B, 1))), axis=1)[:, self.frame_dof]          # (B, F)
        c, s = np.cos(th)[..., None, None], np.sin(th)[..., None, None]
        Rj = np.eye(3) + s * self._K + (1.0 - c) * self._K2                            # (B, F, 3, 3)
        Rl = self._R0 @ Rj                                                              # local rotation
        R = np.empty_like(Rl)
        t = np.empty((B, self.n_frames, 3))
        root = self.levels[0]
        R[:, root], t[:, root] = Rl[:, root], self._t0[root]
        for lvl in self.levels[1:]:
            p = self.parent[lvl]
            Rp = R[:, p]
            R[:, lvl] = Rp @ Rl[:, lvl]
            t[:, lvl] = (Rp @ self._t0[lvl][None, :, :, None])[..., 0] + t[:, p]
        return R, t

    def point_mask(self, point_frames) -> np.ndarray:
        """(P, n) float: 1 where joint k moves frame ``point_frames[p]`` (is one of its ancestors)."""
        return np.array([[float(self.dof_frame[k] in self.ancestors[f]) for k in range(self.n_dof)]
                         for f in point_frames])

    def points_and_jacobian(self, q: np.ndarray, point_frames: np.ndarray, mask: np.ndarray,
                            jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Origins of ``point_frames`` (B, P, 3) m and their Jacobian (B, P, 3, n) m/rad (revolute:
        z_k x (p - o_k), z_k the joint axis and o_k its origin, both in the root frame); ``mask`` from
        :meth:`point_mask`."""
        R, t = self.poses(q)
        p = t[:, point_frames]                                                          # (B, P, 3)
        if not jacobian:
            return p, None
        z = (R[:, self.dof_frame] @ self.dof_axis[None, :, :, None])[..., 0]            # (B, n, 3)
        d = p[:, :, None, :] - t[:, None, self.dof_frame]                               # (B, P, n, 3)
        z = np.broadcast_to(z[:, None], d.shape)
        J = np.stack((z[..., 1] * d[..., 2] - z[..., 2] * d[..., 1], z[..., 2] * d[..., 0] - z[..., 0] * d[..., 2],
                      z[..., 0] * d[..., 1] - z[..., 1] * d[..., 0]), axis=-1) * mask[None, :, :, None]
        return p, J.transpose(0, 1, 3, 2)

    def _check(self, chain, names, joint_order) -> None:
        """Compare with pytorch-kinematics on a few poses: a pk version that composes offsets differently
        must fail here, loudly, rather than silently move the fingertips."""
        import torch
        rng = np.random.default_rng(0)
        q = rng.uniform(-1.0, 1.0, size=(3, self.n_dof))
        to_chain = [joint_order.index(n) for n in names]
        ref = chain.forward_kinematics_tensor(torch.as_tensor(q[:, to_chain], dtype=chain.dtype))
        ref = ref.detach().double().numpy()                                             # (F, B, 4, 4)
        R, t = self.poses(q)
        err = max(np.abs(R - ref[..., :3, :3].transpose(1, 0, 2, 3)).max(),
                  np.abs(t - ref[..., :3, 3].transpose(1, 0, 2)).max())
        if not err < 1e-9:
            raise RuntimeError(f"TreeFK disagrees with pytorch-kinematics by {err:.2e}: unsupported pk version?")
