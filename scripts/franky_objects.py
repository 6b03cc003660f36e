"""franky-sim with the task library's objects: a cube and a bin on the floor (the table).

    .venv-franka/bin/python scripts/franky_objects.py --hostname 127.0.42.1 [--object-port 47011]

Runs franky-sim's MuJoCo FR3 behind the libfranka protocol (as `franky-sim --simulator mujoco
--hostname H`) with a free 5 cm cube and a bin (a mocap body, so it can be moved), and speaks a
small UDP side channel on H:PORT that a real robot does not have (on a robot, a camera or motion
capture tells where the cube is):

* to it, 8 little-endian f64: ``[1, cube x, cube y, cube z, cube yaw, bin x, bin y, 0]`` places
  the cube at rest and moves the bin (between episodes);
* from it, every simulation step to whoever placed last, 8 f64:
  ``[2, x, y, z, qw, qx, qy, qz]``, the cube's pose in the robot's base frame.

The geometry is the task library's (tasks/src/geometry.rs): cube half edge 25 mm, bin inner half
width 72 mm, walls 50 mm high, an 8 mm floor plate. ``corridor-executor --robot franka
--franka-objects H:PORT`` is the other side.
"""

from __future__ import annotations

import argparse
import math
import socket
import struct
import xml.etree.ElementTree as ET

import franky_sim
import mujoco
from franky_sim.mujoco_simulator import MujocoSimulator

CUBE_HALF = 0.025
BIN_INNER_HALF = 0.072
BIN_WALL_HEIGHT = 0.05
BIN_FLOOR = 0.008
WALL = 0.005  # wall half thickness
MSG = struct.Struct("<8d")


def add_objects(sim: MujocoSimulator) -> None:
    wb = sim.worldbody
    cube = ET.SubElement(wb, "body", name="cube", pos=f"0.5 0.3 {CUBE_HALF}")
    ET.SubElement(cube, "freejoint", name="cube_joint")
    ET.SubElement(cube, "geom", name="cube_geom", type="box", size=f"{CUBE_HALF} {CUBE_HALF} {CUBE_HALF}",
                  mass="0.05", rgba="0.8 0.1 0.1 1", friction="1.5 0.01 0.001", condim="4")
    b = ET.SubElement(wb, "body", name="bin", mocap="true", pos="0.5 -0.3 0")
    ET.SubElement(b, "geom", type="box", size=f"{BIN_INNER_HALF + 2 * WALL} {BIN_INNER_HALF + 2 * WALL} {BIN_FLOOR / 2}",
                  pos=f"0 0 {BIN_FLOOR / 2}", rgba="0.2 0.3 0.9 1")
    h = BIN_WALL_HEIGHT / 2
    off = BIN_INNER_HALF + WALL
    for name, (x, y, sx, sy) in {
        "n": (0, off, BIN_INNER_HALF + 2 * WALL, WALL),
        "s": (0, -off, BIN_INNER_HALF + 2 * WALL, WALL),
        "e": (off, 0, WALL, BIN_INNER_HALF),
        "w": (-off, 0, WALL, BIN_INNER_HALF),
    }.items():
        ET.SubElement(b, "geom", name=f"bin_{name}", type="box", size=f"{sx} {sy} {h}", pos=f"{x} {y} {h}", rgba="0.2 0.3 0.9 1")


class SideChannel:
    def __init__(self, host: str, port: int, verbose: bool) -> None:
        self.verbose = verbose
        self.steps = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.peer = None
        self.ids = None

    def __call__(self, sim: MujocoSimulator) -> None:
        model, data = sim.model, sim.data
        if self.ids is None:
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "cube_joint")
            b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "bin")
            self.ids = (int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j]), int(model.body_mocapid[b]))
        qa, da, mocap = self.ids
        while True:
            try:
                msg, addr = self.sock.recvfrom(MSG.size)
            except BlockingIOError:
                break
            if len(msg) != MSG.size:
                continue
            tag, x, y, z, yaw, bx, by, _ = MSG.unpack(msg)
            if tag != 1.0:
                continue
            data.qpos[qa:qa + 7] = [x, y, z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
            data.qvel[da:da + 6] = 0.0
            data.mocap_pos[mocap] = [bx, by, 0.0]
            mujoco.mj_forward(model, data)
            self.peer = addr
            if self.verbose:
                print(f"placed the cube at ({x:.3f}, {y:.3f}, {z:.3f}) yaw {yaw:.2f}, the bin at ({bx:.3f}, {by:.3f})", flush=True)
        if self.peer is not None:
            p = data.qpos[qa:qa + 7]
            self.sock.sendto(MSG.pack(2.0, *p), self.peer)
        self.steps += 1
        if self.verbose and self.steps % 1000 == 0:
            p = data.qpos[qa:qa + 3]
            print(f"t {self.steps / 1000:.0f} s: cube at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f})", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hostname", required=True, help="address for the robot's ports and the side channel")
    ap.add_argument("--object-port", type=int, default=47011, help="UDP port of the side channel")
    ap.add_argument("--verbose", action="store_true", help="print each placement and the cube's position once a second")
    args = ap.parse_args()
    with MujocoSimulator(enable_visualization=False) as sim:
        robot = sim.add_robot()
        add_objects(sim)
        channel = SideChannel(args.hostname, args.object_port, args.verbose)
        sim.register_post_step_callback(channel)
        with franky_sim.SimulationServer(sim, hostname_candidates=[args.hostname]) as server:
            print(f"Connect to the server using '{robot.hostname}' as the robot IP address; objects on udp {args.hostname}:{args.object_port}", flush=True)
            try:
                server.run_forever()
            except KeyboardInterrupt:
                pass


if __name__ == "__main__":
    main()
