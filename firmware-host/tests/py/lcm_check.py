"""Our LCM bytes against lcm-gen's Python classes (generated from firmware-host/lcm)."""
import sys

sys.path.insert(0, sys.argv[1])  # the lcm-gen output
from embodirsi import joint_command_t, operator_event_t, robot_state_t  # noqa: E402

ours = sys.argv[2]
s = robot_state_t.decode(open(f"{ours}/robot_state.bin", "rb").read())
assert s.utime == 1234567 and s.tick == 42 and s.source == 3 and s.faults == 5 and s.intervention, vars(s)
assert abs(s.position[13] - 0.25) < 1e-12 and abs(s.command[0] + 1.5) < 1e-12, s.position
e = operator_event_t.decode(open(f"{ours}/operator_event.bin", "rb").read())
assert e.kind == 0 and e.detail == "pedal down", vars(e)
c = joint_command_t()
c.utime = 99
c.position = [0.1 * j for j in range(14)]
open(f"{ours}/joint_command_from_python.bin", "wb").write(c.encode())
print("ok", robot_state_t._get_packed_fingerprint().hex())
