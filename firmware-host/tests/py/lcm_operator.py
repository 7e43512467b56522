"""An operator on LCM: watches the robot, takes over, commands a pose, hands back, marks
success; every message signed with the key file's key for the run's session."""
import json
import sys
import time

import lcm

sys.path.insert(0, sys.argv[1])
sys.path.insert(0, __import__("os").path.dirname(__file__))
from embodirsi import joint_command_t, operator_event_t, robot_state_t  # noqa: E402
from lcm_sign import read_key, sign  # noqa: E402

key = read_key(sys.argv[2])
lc = lcm.LCM("udpm://239.255.76.67:7667?ttl=0")
seen = {"states": 0, "intervention": 0, "operator_source": 0, "session": 0}


def on_state(ch, data):
    s = robot_state_t.decode(data)
    seen["states"] += 1
    seen["intervention"] += int(s.intervention)
    seen["operator_source"] += int(s.source == 3)
    seen["session"] = s.session


lc.subscribe("EMBODIRSI_STATE", on_state)


def spin(seconds):
    end = time.time() + seconds
    while time.time() < end:
        lc.handle_timeout(5)


sequence = 0


def event(kind, detail=""):
    global sequence
    sequence += 1
    e = operator_event_t()
    e.utime, e.kind, e.detail = int(time.time() * 1e6), kind, detail
    lc.publish("EMBODIRSI_OPERATOR", sign(e, "EMBODIRSI_OPERATOR", key, seen["session"], sequence, "console"))


target = [0.2, 0.4, -0.4, 0.0, 0.2, 0.0, 0.3] * 2
spin(1.0)
assert seen["session"] != 0, "no state message with a session"
event(0, "pedal down")
end = time.time() + 1.5
while time.time() < end:
    sequence += 1
    c = joint_command_t()
    c.utime, c.position = int(time.time() * 1e6), target
    lc.publish("EMBODIRSI_COMMAND", sign(c, "EMBODIRSI_COMMAND", key, seen["session"], sequence, "console"))
    spin(0.01)
event(1, "pedal up")
event(2, "grasp fixed")
spin(0.5)
print(json.dumps(seen), flush=True)
