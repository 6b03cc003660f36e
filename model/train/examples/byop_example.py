import sys
import numpy as np
from corridor_sdk import Policy, serve

class Reach(Policy):
    def act(self, obs):                          # numpy views: obs.goal, obs.ee_cmd_pos, obs.q, obs.qd, ...
        p, rows = obs.ee_cmd_pos.copy(), []      # chunks are integrated from the commanded pose
        for _ in range(20):                      # T = 20 steps of 50 ms
            d = 0.3 * (obs.goal - p)             # 30 % of the way per step, at most 7.5 mm (0.15 m/s)
            d *= min(1.0, 0.0075 / max(np.linalg.norm(d), 1e-9))
            p += d
            rows.append([*d, 0.0, 0.0, 0.0, -1.0])   # Δpos, Δrot (none), gripper open
        return np.array(rows)                    # (T, 7): the SDK derives the plan and the anchors

if __name__ == "__main__":                       # python byop_example.py PREFIX
    print(serve(Reach(), prefix=sys.argv[1] if len(sys.argv) > 1 else "demo", mode="lockstep").to_dict())
