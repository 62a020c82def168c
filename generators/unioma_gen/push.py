"""`push`: a planar pusher (end effector on x/y slide joints, position actuators) pushing a free
cylinder on a table. Wrist force/torque at the physics rate, a touch sensor, the end-effector
pose, and a 32x32 grayscale top camera at 20 Hz (after Lee et al. 2020, "gentle push").

Sample at control step t: image (1, 32, 32), force (32, 6) = the last 32 force/torque readings
(physics steps), proprio (4) = end-effector x, y and their velocities; targets object_next =
object (x, y) at t + 1 (regression), contact_next = touch at t + 1 (class), trajectory (group).
"""
import numpy as np
import mujoco

from .common import window

XML = """
<mujoco model="push">
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81"/>
  <visual><quality shadowsize="0" offsamples="0"/><global offwidth="64" offheight="64"/></visual>
  <asset><texture name="grid" type="2d" builtin="checker" width="8" height="8" rgb1=".55 .55 .55" rgb2=".6 .6 .6"/>
         <material name="floor" texture="grid" texrepeat="2 2"/></asset>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="table" type="plane" size="0.6 0.6 0.05" material="floor" friction="0.4 0.005 0.0001"/>
    <body name="pusher" pos="0 0 0.03">
      <joint name="px" type="slide" axis="1 0 0" range="-0.5 0.5" damping="5"/>
      <joint name="py" type="slide" axis="0 1 0" range="-0.5 0.5" damping="5"/>
      <geom name="tip" type="sphere" size="0.025" mass="0.5" rgba="0.05 0.05 0.05 1"/>
      <site name="wrist" pos="0 0 0" size="0.01"/>
      <site name="touch" type="sphere" size="0.024"/>
    </body>
    <body name="object" pos="0.1 0 0.03">
      <freejoint name="obj"/>
      <geom name="obj" type="cylinder" size="0.05 0.03" mass="0.3" rgba="0.95 0.95 0.95 1" friction="0.4 0.005 0.0001"/>
    </body>
    <camera name="top" pos="0 0 0.75" xyaxes="1 0 0 0 1 0" fovy="60"/>
  </worldbody>
  <actuator>
    <position name="ax" joint="px" kp="400" ctrlrange="-0.5 0.5"/>
    <position name="ay" joint="py" kp="400" ctrlrange="-0.5 0.5"/>
  </actuator>
  <sensor>
    <force name="f" site="wrist"/>
    <torque name="t" site="wrist"/>
    <touch name="touch" site="touch"/>
  </sensor>
</mujoco>
"""

CONTROL_HZ = 20


def generate(samples, seed, steps=50, progress=None):
    model = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, 32, 32)
    substeps = int(round(1.0 / (CONTROL_HZ * model.opt.timestep)))
    rng = np.random.default_rng(seed)
    n_traj = max(3, -(-samples // steps))
    out = {k: [] for k in ["image", "force", "proprio", "object_next", "contact_next", "trajectory"]}
    for traj in range(n_traj):
        mujoco.mj_resetData(model, data)
        # Object somewhere central, pusher behind it, a target direction through the object.
        obj = rng.uniform(-0.15, 0.15, 2)
        ang = rng.uniform(0, 2 * np.pi)
        start = obj - 0.18 * np.array([np.cos(ang), np.sin(ang)])
        data.qpos[0:2] = start
        data.qpos[2:4] = obj
        data.qpos[4] = 0.03
        data.ctrl[:] = start
        mujoco.mj_forward(model, data)
        # Tare the wrist sensor at rest, as one does a real F/T sensor (weight of the tip).
        tare = np.concatenate([data.sensor("f").data, data.sensor("t").data]).copy()
        # Smooth motion: towards and through the object with a slow sinusoidal sweep.
        goal = obj + rng.uniform(0.1, 0.25) * np.array([np.cos(ang), np.sin(ang)])
        sweep, freq, phase = rng.uniform(0.0, 0.06), rng.uniform(0.2, 0.8), rng.uniform(0, 2 * np.pi)
        normal = np.array([-np.sin(ang), np.cos(ang)])
        ft_hist, ft, frames, prop, obj_xy, touch = [], [], [], [], [], []
        for t in range(steps + 1):
            s = min(1.0, t / (0.8 * steps))
            target = start + (goal - start) * (3 * s * s - 2 * s ** 3) + sweep * np.sin(freq * t + phase) * normal
            data.ctrl[:] = np.clip(target, -0.45, 0.45)
            for _ in range(substeps):
                mujoco.mj_step(model, data)
                ft_hist.append(np.concatenate([data.sensor("f").data, data.sensor("t").data]) - tare)
            renderer.update_scene(data, camera="top")
            gray = renderer.render().astype(np.float32).mean(axis=2) / 255.0
            frames.append(gray[None])
            prop.append(np.concatenate([data.qpos[0:2], data.qvel[0:2]]).copy())
            obj_xy.append(data.qpos[2:4].copy())
            touch.append(float(data.sensor("touch").data[0] > 1e-6))
            ft.append(window(ft_hist, 32))
        for t in range(steps):
            out["image"].append(frames[t])
            out["force"].append(ft[t])
            out["proprio"].append(prop[t])
            out["object_next"].append(obj_xy[t + 1])
            out["contact_next"].append(int(touch[t + 1]))
            out["trajectory"].append(traj)
        if progress:
            progress(steps)
    renderer.close()
    arrays = {k: np.asarray(v) for k, v in out.items()}
    keep = min(samples, len(arrays["trajectory"]))
    # Whole trajectories only: round the sample count up to full trajectories.
    keep = -(-keep // steps) * steps
    arrays = {k: v[:keep] for k, v in arrays.items()}
    modalities = [("image", "image", (1, 32, 32)), ("force", "series", (32, 6)), ("proprio", "vector", (4,))]
    targets = [("object_next", "regression", (2,), None), ("contact_next", "class", (), 2),
               ("trajectory", "group", (), None)]
    return modalities, targets, arrays, {"samples": samples, "steps": steps, "control_hz": CONTROL_HZ,
                                         "substeps": substeps}
