"""Official LCM (python) on the other side of our UDP multicast transport."""
import sys
import time

import lcm

sys.path.insert(0, sys.argv[1])
from embodirsi import joint_command_t, robot_state_t  # noqa: E402

url = "udpm://239.255.76.67:7667?ttl=0"
lc = lcm.LCM(url)
got = {}
lc.subscribe("EMBODIRSI_STATE", lambda ch, data: got.setdefault(ch, robot_state_t.decode(data)))
lc.subscribe("BIG", lambda ch, data: got.setdefault(ch, data))
print("ready", flush=True)
deadline = time.time() + 10
while len(got) < 2 and time.time() < deadline:
    lc.handle_timeout(100)
assert got["EMBODIRSI_STATE"].tick == 7 and got["EMBODIRSI_STATE"].source == 1, got
big = got["BIG"]
assert len(big) == 200_000 and big == bytes(i % 251 for i in range(200_000)), len(big)
time.sleep(0.2)
c = joint_command_t()
c.utime = 5
c.position = [0.5] * 14
c.sender, c.mac = "peer", bytes(32)
lc.publish("EMBODIRSI_COMMAND", c.encode())
lc.publish("BIG_BACK", bytes(i % 13 for i in range(150_000)))
print("ok", flush=True)
