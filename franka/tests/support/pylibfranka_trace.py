"""The cross-check's reference run: libfranka's official client (pylibfranka) drives joint 0
through the same minimum-jerk trajectory as franka/tests/cross_check.rs, and prints the measured
q of every state as JSON lines `[t_ms, q0..q6]`, t counted from the first state of the motion
(libfranka's active-control interface sends the commands raw: no low-pass filter, no rate
limiter, as our client).

Usage: pylibfranka_trace.py HOST DELTA_RAD MOVE_MS HOLD_MS
"""
import json
import sys

import pylibfranka as pf


def min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def main() -> None:
    host, delta, move_ms, hold_ms = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    robot = pf.Robot(host, pf.RealtimeConfig.kIgnore)
    ctrl = robot.start_joint_position_control(pf.ControllerMode.JointImpedance)
    state, _ = ctrl.readOnce()
    q0 = list(state.q_d)
    t = 0
    rows = []
    while True:
        s = t / move_ms
        q = list(q0)
        q[0] += delta * min_jerk(s)
        rows.append([t] + list(state.q))
        cmd = pf.JointPositions(q)
        done = t >= move_ms + hold_ms
        if done:
            cmd.motion_finished = True
        ctrl.writeOnce(cmd)
        if done:
            break
        state, dt = ctrl.readOnce()
        t += round(dt.to_sec() * 1000)
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
