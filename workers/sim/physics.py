"""The physics side of a task (dm_control's split): a ``dm_control.mujoco.Physics`` with the
state accessors the tasks and pickers need.

It knows bodies, joints, the cloth's particles and the pickers, nothing of any task's goal.
Particle positions are read after ``mj_forward`` (``flexvert_xpos`` right after ``mj_step`` lags
one step); every accessor here assumes the caller ran ``forward()`` after changing the state,
which ``step_and_forward``/``set_*`` do.
"""

from __future__ import annotations

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco

from workers.sim import scene


class SimPhysics(dm_mujoco.Physics):
    """Physics of one task world with k mocap pickers and their grasp equalities."""

    _num_pickers: int

    @classmethod
    def build(cls, xml: str, num_pickers: int) -> SimPhysics:
        physics = cls.from_xml_string(xml)
        physics._num_pickers = num_pickers
        physics._index()
        return physics

    def _index(self) -> None:
        m = self.model.ptr
        name = lambda obj, n: mujoco.mj_name2id(m, obj, n)  # noqa: E731
        body = mujoco.mjtObj.mjOBJ_BODY
        self.picker_body_ids = np.array([name(body, scene.picker_body_name(i)) for i in range(self._num_pickers)])
        self.picker_mocap_ids = m.body_mocapid[self.picker_body_ids].copy()
        eq = mujoco.mjtObj.mjOBJ_EQUALITY
        self.grasp_eq_ids = np.array([name(eq, scene.grasp_equality_name(i)) for i in range(self._num_pickers)])
        patch_size = 1
        while name(eq, scene.grasp_equality_name(0, patch_size)) >= 0:
            patch_size += 1
        #: (k, patch_size - 1): each picker's equalities for the rest of a grasped patch
        self.patch_eq_ids = np.array(
            [[name(eq, scene.grasp_equality_name(i, j)) for j in range(1, patch_size)] for i in range(self._num_pickers)],
            dtype=int,
        ).reshape(self._num_pickers, patch_size - 1)
        cloth = name(mujoco.mjtObj.mjOBJ_FLEX, scene.CLOTH_NAME)
        if cloth >= 0:
            adr, num = m.flex_vertadr[cloth], m.flex_vertnum[cloth]
            self.cloth_vertex_bodies = m.flex_vertbodyid[adr : adr + num].copy()
            self._cloth_vert_slice = slice(int(adr), int(adr + num))
            self.cloth_rest = m.body_pos[self.cloth_vertex_bodies].copy()
            jnt = m.body_jntadr[self.cloth_vertex_bodies]
            # Each vertex body carries slide joints along x, y, z (in that order).
            self._cloth_qpos = m.jnt_qposadr[jnt][:, None] + np.arange(3)[None, :]
            self._cloth_dof = m.jnt_dofadr[jnt][:, None] + np.arange(3)[None, :]
            assert np.allclose(m.jnt_axis[jnt], [1, 0, 0]) and np.all(m.body_jntnum[self.cloth_vertex_bodies] == 3)
        else:
            self.cloth_vertex_bodies = np.zeros(0, dtype=int)

    # ----------------------------------------------------------------- raw model / data
    @property
    def m(self) -> mujoco.MjModel:
        return self.model.ptr

    @property
    def d(self) -> mujoco.MjData:
        return self.data.ptr

    @property
    def num_pickers(self) -> int:
        return self._num_pickers

    @property
    def dt(self) -> float:
        return float(self.m.opt.timestep)

    def step_and_forward(self, nstep: int = 1) -> None:
        mujoco.mj_step(self.m, self.d, nstep)
        mujoco.mj_forward(self.m, self.d)

    def reset_state(self) -> None:
        """Back to the model's initial state with every grasp released."""
        mujoco.mj_resetData(self.m, self.d)
        self.d.eq_active[self.grasp_eq_ids] = 0
        mujoco.mj_forward(self.m, self.d)

    # ----------------------------------------------------------------- cloth
    @property
    def has_cloth(self) -> bool:
        return self.cloth_vertex_bodies.size > 0

    def particles(self) -> np.ndarray:
        """Cloth particle positions (N, 3), a copy."""
        return self.d.flexvert_xpos[self._cloth_vert_slice].copy()

    def set_particles(self, positions: np.ndarray) -> None:
        """Place every particle (N, 3) at rest; velocities zero."""
        q = np.asarray(positions, dtype=float) - self.cloth_rest
        self.d.qpos[self._cloth_qpos] = q
        self.d.qvel[self._cloth_dof] = 0.0
        mujoco.mj_forward(self.m, self.d)

    def cloth_speeds(self) -> np.ndarray:
        """Per-particle speed (N,)."""
        return np.linalg.norm(self.d.qvel[self._cloth_dof], axis=1)

    # ----------------------------------------------------------------- free bodies
    def free_body_qpos_slice(self, body_id: int) -> slice:
        adr = self.m.jnt_qposadr[self.m.body_jntadr[body_id]]
        return slice(int(adr), int(adr) + 7)

    def free_body_dof_slice(self, body_id: int) -> slice:
        adr = self.m.jnt_dofadr[self.m.body_jntadr[body_id]]
        return slice(int(adr), int(adr) + 6)

    def set_free_body(self, body_id: int, position: np.ndarray, quat=(1.0, 0.0, 0.0, 0.0)) -> None:
        self.d.qpos[self.free_body_qpos_slice(body_id)] = np.concatenate([np.asarray(position, float), quat])
        self.d.qvel[self.free_body_dof_slice(body_id)] = 0.0

    def body_positions(self, body_ids: np.ndarray) -> np.ndarray:
        return self.d.xpos[body_ids].copy()

    def bodies_in_contact(self) -> set[int]:
        """The bodies that touch something in the contacts of the last step."""
        return set(self.m.geom_bodyid[self.d.contact.geom[: self.d.ncon]].ravel().tolist())

    def body_speeds(self, body_ids: np.ndarray) -> np.ndarray:
        return np.array([np.linalg.norm(self.d.qvel[self.free_body_dof_slice(b)][:3]) for b in body_ids])

    # ----------------------------------------------------------------- pickers
    def picker_positions(self) -> np.ndarray:
        return self.d.mocap_pos[self.picker_mocap_ids].copy()

    def set_picker_positions(self, positions: np.ndarray) -> None:
        self.d.mocap_pos[self.picker_mocap_ids] = positions

    def attach(self, picker: int, body_id: int, patch_bodies: np.ndarray | tuple = (),
               patch_offsets: np.ndarray | tuple = ()) -> None:
        """Activate picker's connect equality onto ``body_id`` (picker origin to body origin),
        and one onto each of ``patch_bodies``, held at its offset (m, world axes: the pickers do
        not turn) from the picker."""
        eqs = self.patch_eq_ids[picker]
        if len(patch_bodies) > len(eqs):
            raise ValueError(f"a patch of {len(patch_bodies) + 1} bodies, but picker {picker} holds at most {len(eqs) + 1}")
        self._connect(self.grasp_eq_ids[picker], body_id, np.zeros(3))
        for eq, body, offset in zip(eqs, patch_bodies, patch_offsets):
            self._connect(eq, int(body), offset)

    def _connect(self, eq: int, body_id: int, offset: np.ndarray) -> None:
        self.m.eq_obj2id[eq] = body_id
        self.m.eq_data[eq, :3] = offset  # on the picker
        self.m.eq_data[eq, 3:6] = 0.0  # on the body: its origin
        self.d.eq_active[eq] = 1

    def release(self, picker: int) -> None:
        self.d.eq_active[self.grasp_eq_ids[picker]] = 0
        self.d.eq_active[self.patch_eq_ids[picker]] = 0

    def release_all(self) -> None:
        self.d.eq_active[self.grasp_eq_ids] = 0
        self.d.eq_active[self.patch_eq_ids.ravel()] = 0


def edge_strain(physics: SimPhysics) -> np.ndarray:
    """Per flex edge (length − rest length) / rest length, of the current state."""
    m, d = physics.m, physics.d
    rest = m.flexedge_length0
    return (d.flexedge_length - rest) / np.maximum(rest, 1e-12)
