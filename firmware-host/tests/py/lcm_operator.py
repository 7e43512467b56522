"""An operator on LCM: watches the robot, takes over, commands a pose, hands back, marks success."""
import json
import sys
import time

import lcm

sys.path.insert(0, sys.argv[1])
from embodirsi import joint_command_t, operator_event_t, robot_state_t  # noqa: E402

lc = lcm.LCM("udpm://239.255.76.67:7667?ttl=0")
seen = {"states": 0, "intervention": 0, "operator_source": 0}


def on_state(ch, data):
    s = robot_state_t.decode(data)
    seen["states"] += 1
    seen["intervention"] += int(s.intervention)
    seen["operator_source"] += int(s.source == 3)


lc.subscribe("EMBODIRSI_STATE", on_state)


def spin(seconds):
    end = time.time() + seconds
    while time.time() < end:
        lc.handle_timeout(5)


def event(kind, detail=""):
    e = operator_event_t()
    e.utime, e.kind, e.detail = int(time.time() * 1e6), kind, detail
    lc.publish("EMBODIRSI_OPERATOR", e.encode())


target = [0.2, 0.4, -0.4, 0.0, 0.2, 0.0, 0.3] * 2
spin(1.0)
event(0, "pedal down")
end = time.time() + 1.5
while time.time() < end:
    c = joint_command_t()
    c.utime, c.position = int(time.time() * 1e6), target
    lc.publish("EMBODIRSI_COMMAND", c.encode())
    spin(0.01)
event(1, "pedal up")
event(2, "grasp fixed")
spin(0.5)
print(json.dumps(seen), flush=True)
