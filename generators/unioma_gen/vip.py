"""`vip`: a 6-DoF arm (the UR5e model shipped in the robosuite wheel, loaded standalone) in
smooth random joint motions, with RGB from a fixed camera, joint angles, and an IMU
(MuJoCo accelerometer + gyro) on the end effector.

The model's torque motors are replaced by position actuators, every body is gravity
compensated and joints get damping (raw PD torques were not stable; docs/dataset.md).
Control at 20 Hz over 500 Hz physics. Sample at step t: image (3, 64, 64), joints (6) =
joint angles, imu (32, 6) = the last 32 accelerometer + gyro readings (physics rate); target
ee_pos (3) = the end-effector position at t (regression), trajectory (group).
"""
import importlib.util
import os
import tempfile
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from .common import window

JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
          "wrist_3_joint"]
KP = [600, 600, 400, 120, 120, 60]
HOME = np.array([0.0, -1.4, 1.6, -1.8, -1.57, 0.0])
SUBSTEPS = 25
STEPS = 100


def robot_xml():
    """robosuite's UR5e `robot.xml` from the installed wheel (found without importing robosuite,
    whose own dependencies are not installed)."""
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("vip needs the robosuite wheel's arm models: run generators/setup.sh")
    path = os.path.join(list(spec.submodule_search_locations)[0], "models", "assets", "robots", "ur5e", "robot.xml")
    if not os.path.exists(path):
        raise SystemExit(f"robosuite wheel without the UR5e model: {path} is missing")
    return path


def build_xml():
    path = robot_xml()
    root = ET.parse(path).getroot()
    compiler = root.find("compiler")
    compiler.set("meshdir", os.path.dirname(path))
    compiler.set("texturedir", os.path.dirname(path))
    root.append(ET.fromstring('<option timestep="0.002" integrator="implicitfast"/>'))
    root.append(ET.fromstring('<visual><quality shadowsize="0" offsamples="0"/>'
                              '<global offwidth="64" offheight="64"/></visual>'))
    act = root.find("actuator")
    for child in list(act):
        act.remove(child)
    for j, kp in zip(JOINTS, KP):
        act.append(ET.fromstring(f'<position joint="{j}" kp="{kp}" ctrlrange="-6.28 6.28" name="pos_{j}"/>'))
    for body in root.iter("body"):
        body.set("gravcomp", "1")
    for joint in root.iter("joint"):
        joint.set("damping", "8")
    hand = next(b for b in root.iter("body") if b.get("name") == "right_hand")
    hand.append(ET.fromstring('<site name="imu" pos="0 0 0" size="0.01"/>'))
    world = root.find("worldbody")
    world.insert(0, ET.fromstring('<geom name="floor" type="plane" size="2 2 0.05" rgba="0.5 0.5 0.55 1"/>'))
    world.insert(0, ET.fromstring('<light pos="1 -1 3" dir="-0.3 0.3 -1" directional="true"/>'))
    world.append(ET.fromstring('<body name="look" pos="0 0 0.45"/>'))
    world.append(ET.fromstring('<camera name="side" pos="1.0 -1.0 0.95" mode="targetbody" target="look" fovy="55"/>'))
    root.append(ET.fromstring('<sensor><accelerometer name="acc" site="imu"/><gyro name="gyro" site="imu"/>'
                              '<framepos name="ee" objtype="site" objname="imu"/></sensor>'))
    return ET.tostring(root, encoding="unicode")


def generate(samples, seed, progress=None):
    xml = build_xml()
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "vip.xml")
        with open(path, "w") as f:
            f.write(xml)
        model = mujoco.MjModel.from_xml_path(path)
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, 64, 64)
    qadr = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in JOINTS]
    rng = np.random.default_rng(seed)
    n_traj = max(3, -(-samples // STEPS))
    out = {k: [] for k in ["image", "joints", "imu", "ee_pos", "trajectory"]}
    dt = SUBSTEPS * model.opt.timestep
    for traj in range(n_traj):
        mujoco.mj_resetData(model, data)
        centre = HOME + rng.uniform(-0.4, 0.4, 6)
        amp = rng.uniform(0.1, 0.6, 6)
        freq = rng.uniform(0.1, 0.5, 6)
        phase = rng.uniform(0, 2 * np.pi, 6)
        data.qpos[qadr] = centre + amp * np.sin(phase)
        data.ctrl[:] = data.qpos[qadr]
        mujoco.mj_forward(model, data)
        imu_hist = []
        for t in range(STEPS):
            time = (t + 1) * dt
            data.ctrl[:] = centre + amp * np.sin(2 * np.pi * freq * time + phase)
            for _ in range(SUBSTEPS):
                mujoco.mj_step(model, data)
                imu_hist.append(np.concatenate([data.sensor("acc").data, data.sensor("gyro").data]).copy())
            renderer.update_scene(data, camera="side")
            out["image"].append(np.transpose(renderer.render(), (2, 0, 1)).astype(np.float32) / 255.0)
            out["joints"].append(data.qpos[qadr].copy())
            out["imu"].append(window(imu_hist, 32))
            out["ee_pos"].append(data.sensor("ee").data.copy())
            out["trajectory"].append(traj)
        if progress:
            progress(STEPS)
    renderer.close()
    arrays = {k: np.asarray(v) for k, v in out.items()}
    modalities = [("image", "image", (3, 64, 64)), ("joints", "vector", (6,)), ("imu", "series", (32, 6))]
    targets = [("ee_pos", "regression", (3,), None), ("trajectory", "group", (), None)]
    return modalities, targets, arrays, {"samples": samples, "steps_per_trajectory": STEPS, "substeps": SUBSTEPS,
                                         "robot": "robosuite 1.5.1 UR5e"}
