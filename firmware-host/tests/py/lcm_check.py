"""Our LCM bytes against lcm-gen's Python classes (generated from firmware-host/lcm), and
a message signed here that the Rust gate must verify."""
import os
import sys

sys.path.insert(0, sys.argv[1])  # the lcm-gen output
sys.path.insert(0, os.path.dirname(__file__))
from embodirsi import campaign_trial_t, joint_command_t, operator_event_t, robot_state_t  # noqa: E402
from lcm_sign import sign  # noqa: E402

ours = sys.argv[2]
s = robot_state_t.decode(open(f"{ours}/robot_state.bin", "rb").read())
assert s.utime == 1234567 and s.tick == 42 and s.source == 3 and s.faults == 5 and s.intervention, vars(s)
assert s.session == 99887766, vars(s)
assert abs(s.position[13] - 0.25) < 1e-12 and abs(s.command[0] + 1.5) < 1e-12, s.position
e = operator_event_t.decode(open(f"{ours}/operator_event.bin", "rb").read())
assert e.kind == 0 and e.detail == "pedal down", vars(e)
assert (e.session, e.sequence, e.sender) == (99887766, 3, "pedal") and len(e.mac) == 32, vars(e)
t = campaign_trial_t.decode(open(f"{ours}/campaign_trial.bin", "rb").read())
assert (t.trial, t.trials, t.attempt, t.task_trial, t.reset_seed) == (4, 6, 2, 1, -3), vars(t)
assert (t.scene, t.task, t.running, t.done) == ("s1_office", "S1-2", True, False), vars(t)
assert t.instruction == "Put the pen in the holder." and t.placement.startswith("pen at"), vars(t)
c = joint_command_t()
c.utime = 99
c.position = [0.1 * j for j in range(14)]
key = b"0123456789abcdef0123456789abcdef"
open(f"{ours}/joint_command_from_python.bin", "wb").write(sign(c, "EMBODIRSI_COMMAND", key, 99887766, 4, "bridge"))
print("ok", robot_state_t._get_packed_fingerprint().hex())
