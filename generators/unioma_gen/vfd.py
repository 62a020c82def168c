"""`vfd`: peg-in-hole insertion with a wrist force/torque sensor (stand-in for Vision&Touch,
Lee et al. 2019). A square peg on a Cartesian arm (x, y, z slides and a yaw hinge, position
actuators, gravity compensated) approaches a square hole with a noisy estimate of its
position, descends, searches on contact (spiral and yaw wiggle) and inserts.

Control at 10 Hz over 500 Hz physics (50 substeps per step, as Vision&Touch's 50 readings per
step). Seven modalities for the scalability study (V, F, P, D, A, C, O):
image (3, 64, 64) RGB, force (32, 6) = tanh of the last 32 wrist F/T readings, proprio (8) =
end-effector position, velocity and (cos, sin) of yaw, depth (1, 64, 64) clipped to (1e-7, 2),
action (4) = the command of step t + 1 (dx, dy, dz, dyaw; MultiBench's action[t+1]),
contact (50) = peg-block contact flags of the step's 50 substeps, flow (1, 64, 64) = the
grayscale frame difference to the previous step (a stand-in for optical flow).
Targets: ee_ori_next (4) = end-effector orientation quaternion at t + 1 (regression),
contact_next = any contact during step t + 1 (class), trajectory (group).

With `--vision-touch DIR` the same trajectories are also written in the Vision&Touch HDF5 chunk
layout (50-step chunks `vfd_<trajectory>_<k>_1000.h5`, images 128 x 128), so that the reader
of that layout is tested on real bytes.
"""
import os

import mujoco
import numpy as np

from .common import window

HOLE = 0.026  # half width of the hole
PEG = 0.02    # half width of the peg

XML = f"""
<mujoco model="vfd">
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81"/>
  <visual><quality shadowsize="0" offsamples="0"/><global offwidth="128" offheight="128"/>
          <map znear="0.01" zfar="3"/></visual>
  <worldbody>
    <light pos="0.3 -0.3 1.5" dir="-0.2 0.2 -1" directional="true"/>
    <geom name="floor" type="plane" size="1 1 0.05" rgba="0.45 0.45 0.5 1"/>
    <body name="block" pos="0 0 0">
      <geom name="b0" type="box" pos="{HOLE + 0.05} 0 0.04" size="0.05 {HOLE + 0.1} 0.04" rgba="0.7 0.5 0.3 1"/>
      <geom name="b1" type="box" pos="{-HOLE - 0.05} 0 0.04" size="0.05 {HOLE + 0.1} 0.04" rgba="0.7 0.5 0.3 1"/>
      <geom name="b2" type="box" pos="0 {HOLE + 0.05} 0.04" size="{HOLE} 0.05 0.04" rgba="0.7 0.5 0.3 1"/>
      <geom name="b3" type="box" pos="0 {-HOLE - 0.05} 0.04" size="{HOLE} 0.05 0.04" rgba="0.7 0.5 0.3 1"/>
      <geom name="bottom" type="box" pos="0 0 0.005" size="{HOLE} {HOLE} 0.005" rgba="0.3 0.3 0.3 1"/>
    </body>
    <body name="carriage" pos="0 0 0.25" gravcomp="1">
      <joint name="x" type="slide" axis="1 0 0" range="-0.3 0.3" damping="20"/>
      <joint name="y" type="slide" axis="0 1 0" range="-0.3 0.3" damping="20"/>
      <joint name="z" type="slide" axis="0 0 1" range="-0.24 0.2" damping="20"/>
      <geom type="cylinder" size="0.015 0.04" pos="0 0 0.06" mass="0.5" rgba="0.2 0.2 0.25 1" contype="0" conaffinity="0"/>
      <body name="ee" pos="0 0 0" gravcomp="1">
        <joint name="yaw" type="hinge" axis="0 0 1" range="-1 1" damping="0.5"/>
        <site name="wrist" pos="0 0 0.02" size="0.005"/>
        <geom name="peg" type="box" size="{PEG} {PEG} 0.04" pos="0 0 -0.02" mass="0.2" rgba="0.2 0.6 0.9 1" friction="0.3 0.005 0.0001"/>
      </body>
    </body>
    <camera name="front" pos="0.32 -0.32 0.42" xyaxes="0.707 0.707 0 -0.45 0.45 0.77" fovy="45"/>
  </worldbody>
  <actuator>
    <position name="ax" joint="x" kp="800" ctrlrange="-0.3 0.3"/>
    <position name="ay" joint="y" kp="800" ctrlrange="-0.3 0.3"/>
    <position name="az" joint="z" kp="800" ctrlrange="-0.24 0.2"/>
    <position name="ayaw" joint="yaw" kp="20" ctrlrange="-1 1"/>
  </actuator>
  <sensor>
    <force name="f" site="wrist"/>
    <torque name="t" site="wrist"/>
  </sensor>
</mujoco>
"""

SUBSTEPS = 50
STEPS = 100  # control steps per trajectory (10 s)


def _peg_contact(model, data, peg, block):
    for i in range(data.ncon):
        c = data.contact[i]
        if (c.geom1 == peg and c.geom2 in block) or (c.geom2 == peg and c.geom1 in block):
            return True
    return False


def _gray(rgb):
    return rgb.astype(np.float32).mean(axis=2) / 255.0


class _Scene:
    def __init__(self, size, vision_touch):
        self.model = mujoco.MjModel.from_xml_string(XML)
        self.data = mujoco.MjData(self.model)
        self.rgb = mujoco.Renderer(self.model, size, size)
        self.depth = mujoco.Renderer(self.model, size, size)
        self.depth.enable_depth_rendering()
        self.big = None
        if vision_touch:
            self.big = (mujoco.Renderer(self.model, 128, 128), mujoco.Renderer(self.model, 128, 128))
            self.big[1].enable_depth_rendering()
        m = self.model
        self.peg = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "peg")
        self.block = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ["b0", "b1", "b2", "b3", "bottom"]}
        self.ee = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "ee")

    def render(self, renderers):
        rgb, depth = renderers
        rgb.update_scene(self.data, camera="front")
        depth.update_scene(self.data, camera="front")
        return rgb.render().copy(), np.clip(depth.render().copy(), 1e-7, 2.0)

    def close(self):
        for r in [self.rgb, self.depth] + list(self.big or []):
            r.close()


def _trajectory(scene, rng):
    """One insertion attempt: per control step, the command and everything sensed."""
    model, data = scene.model, scene.data
    mujoco.mj_resetData(model, data)
    start = np.array([rng.uniform(-0.12, 0.12), rng.uniform(-0.12, 0.12), rng.uniform(-0.02, 0.08)])
    yaw0 = rng.uniform(-0.5, 0.5)
    data.qpos[:4] = [*start, yaw0]
    data.ctrl[:] = data.qpos[:4]
    mujoco.mj_forward(model, data)
    tare = np.concatenate([data.sensor("f").data, data.sensor("t").data]).copy()
    estimate = rng.normal(0.0, 0.008, 2)  # noisy belief of the hole centre
    spiral_rate, wiggle = rng.uniform(0.6, 1.2), rng.uniform(0.05, 0.2)
    rows = []
    contact_seen = False
    cmd = data.ctrl.copy()
    for t in range(STEPS + 1):
        pos, yaw = data.qpos[:3].copy(), data.qpos[3]
        # Scripted insertion: align above the estimate, descend, search on contact.
        goal = np.array([estimate[0], estimate[1], pos[2]])
        if np.linalg.norm(pos[:2] - estimate) > 0.01 and not contact_seen:
            goal[2] = max(pos[2], 0.02)
        else:
            goal[2] = pos[2] - (0.004 if contact_seen else 0.03)
        if contact_seen:
            r = 0.004 * (1 + 0.1 * t)
            goal[:2] = estimate + r * np.array([np.cos(spiral_rate * t), np.sin(spiral_rate * t)])
        yaw_goal = 0.3 * yaw0 * max(0.0, 1 - t / 40) + wiggle * contact_seen * np.sin(0.7 * t)
        delta = np.clip(goal - pos, -0.02, 0.02)
        new = np.array([*(cmd[:3] + delta), yaw_goal])
        new[:3] = np.clip(new[:3], [-0.3, -0.3, -0.24], [0.3, 0.3, 0.2])
        action = np.array([*(new[:3] - cmd[:3]), new[3] - cmd[3]])
        cmd = new
        data.ctrl[:] = cmd
        ft, flags = [], []
        for _ in range(SUBSTEPS):
            mujoco.mj_step(model, data)
            ft.append(np.concatenate([data.sensor("f").data, data.sensor("t").data]) - tare)
            flags.append(float(_peg_contact(model, data, scene.peg, scene.block)))
        contact_seen = contact_seen or any(flags)
        rgb, depth = scene.render((scene.rgb, scene.depth))
        big = scene.render(scene.big) if scene.big else None
        rows.append({
            "action": action, "ft": np.stack(ft), "contact": np.array(flags),
            "pos": data.qpos[:3].copy(), "vel": data.qvel[:3].copy(), "yaw": data.qpos[3],
            "yaw_vel": data.qvel[3], "quat": data.xquat[scene.ee].copy(), "rgb": rgb, "depth": depth, "big": big,
        })
    return rows


def generate(samples, seed, progress=None, vision_touch=None):
    rng = np.random.default_rng(seed)
    scene = _Scene(64, vision_touch)
    n_traj = max(3, -(-samples // STEPS))
    keys = ["image", "force", "proprio", "depth", "action", "contact", "flow", "ee_ori_next", "contact_next",
            "trajectory"]
    out = {k: [] for k in keys}
    ft_hist = []
    for traj in range(n_traj):
        rows = _trajectory(scene, rng)
        ft_hist = []
        for t in range(STEPS):
            r, nxt = rows[t], rows[t + 1]
            ft_hist.extend(r["ft"])
            prev = rows[t - 1] if t > 0 else r
            out["image"].append(np.transpose(r["rgb"], (2, 0, 1)).astype(np.float32) / 255.0)
            out["force"].append(np.tanh(window(ft_hist, 32)))
            out["proprio"].append(np.concatenate([r["pos"], r["vel"], [np.cos(r["yaw"]), np.sin(r["yaw"])]]))
            out["depth"].append(r["depth"][None])
            out["action"].append(nxt["action"])
            out["contact"].append(r["contact"])
            out["flow"].append((_gray(r["rgb"]) - _gray(prev["rgb"]))[None])
            out["ee_ori_next"].append(nxt["quat"])
            out["contact_next"].append(int(nxt["contact"].any()))
            out["trajectory"].append(traj)
        if vision_touch:
            _write_vision_touch(vision_touch, traj, rows)
        if progress:
            progress(STEPS)
    scene.close()
    arrays = {k: np.asarray(v) for k, v in out.items()}
    modalities = [("image", "image", (3, 64, 64)), ("force", "series", (32, 6)), ("proprio", "vector", (8,)),
                  ("depth", "image", (1, 64, 64)), ("action", "vector", (4,)), ("contact", "vector", (50,)),
                  ("flow", "image", (1, 64, 64))]
    targets = [("ee_ori_next", "regression", (4,), None), ("contact_next", "class", (), 2),
               ("trajectory", "group", (), None)]
    params = {"samples": samples, "steps_per_trajectory": STEPS, "substeps": SUBSTEPS, "hole_half_width": HOLE,
              "peg_half_width": PEG, "vision_touch": bool(vision_touch)}
    return modalities, targets, arrays, params


def _yaw_quat(yaw):
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _write_vision_touch(folder, traj, rows):
    """50-step chunks with the keys and shapes of the Vision&Touch (MultiBench) files."""
    import h5py

    os.makedirs(folder, exist_ok=True)
    n = (len(rows) // 50) * 50
    for k in range(n // 50):
        chunk = rows[k * 50:(k + 1) * 50]
        prev = [rows[max(0, k * 50 + i - 1)] for i in range(50)]
        g = lambda key: np.stack([r[key] for r in chunk])  # noqa: E731
        rgb = np.stack([r["big"][0] for r in chunk])
        depth = np.stack([r["big"][1] for r in chunk])[..., None]
        gray = rgb.astype(np.float32).mean(axis=3) / 255.0
        gray_prev = np.stack([p["big"][0] for p in prev]).astype(np.float32).mean(axis=3) / 255.0
        diff = gray - gray_prev
        flow = np.stack([diff, diff], axis=-1)
        yaw = g("yaw")
        quat = g("quat")
        pos, vel = g("pos"), g("vel")
        proprio = np.concatenate([quat, pos, yaw[:, None]], axis=1)  # proprio[:4] = orientation
        joint_pos = np.concatenate([pos, yaw[:, None], np.zeros((50, 3))], axis=1)
        joint_vel = np.concatenate([vel, g("yaw_vel")[:, None], np.zeros((50, 3))], axis=1)
        path = os.path.join(folder, f"vfd_{traj}_{k}_1000.h5")
        tmp = path + ".tmp"
        with h5py.File(tmp, "w") as f:
            f["action"] = g("action").astype(np.float32)
            f["contact"] = g("contact").astype(np.float32)
            f["depth_data"] = depth.astype(np.float32)
            f["ee_forces_continuous"] = g("ft").astype(np.float32)
            f["ee_ori"] = quat.astype(np.float32)
            f["ee_pos"] = pos.astype(np.float32)
            f["ee_vel"] = vel.astype(np.float32)
            f["ee_vel_ori"] = np.stack([np.zeros(50), np.zeros(50), g("yaw_vel")], axis=1).astype(np.float32)
            f["ee_yaw"] = np.stack([_yaw_quat(y) for y in yaw]).astype(np.float32)
            f["ee_yaw_delta"] = np.stack([_yaw_quat(r["action"][3]) for r in chunk]).astype(np.float32)
            f["image"] = rgb.astype(np.uint8)
            f["joint_pos"] = joint_pos.astype(np.float32)
            f["joint_vel"] = joint_vel.astype(np.float32)
            f["optical_flow"] = flow.astype(np.float32)
            f["proprio"] = proprio.astype(np.float32)
        os.replace(tmp, path)
