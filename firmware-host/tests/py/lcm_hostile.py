"""A hostile peer on the robot's LCM group, then the real operator.

The peer (no key, a wrong key, old sessions, replays, unknown kinds, floods, oversized
fragment headers) tries to take over, command the arms and mark the episode; then the
operator, with the key, takes over, commands a pose, hands back and marks success.
Prints what was sent, as JSON."""
import json
import os
import socket
import struct
import sys
import time

import lcm

sys.path.insert(0, sys.argv[1])
sys.path.insert(0, os.path.dirname(__file__))
from embodirsi import joint_command_t, operator_event_t, robot_state_t  # noqa: E402
from lcm_sign import read_key, sign  # noqa: E402

URL = "udpm://239.255.76.67:7667?ttl=0"
key = read_key(sys.argv[2])
lc = lcm.LCM(URL)
state = {"session": 0, "source": None}


def on_state(ch, data):
    s = robot_state_t.decode(data)
    state["session"], state["source"] = s.session, s.source


lc.subscribe("EMBODIRSI_STATE", on_state)


def spin(seconds):
    end = time.time() + seconds
    while time.time() < end:
        lc.handle_timeout(5)


def event(kind, detail, k, session, sequence, sender="console"):
    e = operator_event_t()
    e.utime, e.kind, e.detail = int(time.time() * 1e6), kind, detail
    return sign(e, "EMBODIRSI_OPERATOR", k, session, sequence, sender)


def command(position, k, session, sequence, sender="console"):
    c = joint_command_t()
    c.utime, c.position = int(time.time() * 1e6), position
    return sign(c, "EMBODIRSI_COMMAND", k, session, sequence, sender)


spin(1.0)
session = state["session"]
assert session != 0, "no state with a session"
sent = {}
wrong_key = b"not-the-key-at-all-0123456789"
far = [0.6, 0.8, -0.8, 0.0, 0.5, 0.0, 1.0] * 2

# Unsigned (the MAC left zero), and signed with a wrong key: takeover, commands, marks.
e = operator_event_t()
e.utime, e.kind, e.detail, e.session, e.sender, e.mac = 0, 0, "attacker", session, "attacker", bytes(32)
lc.publish("EMBODIRSI_OPERATOR", e.encode())
lc.publish("EMBODIRSI_OPERATOR", event(0, "attacker", wrong_key, session, 1))
for i in range(200):
    lc.publish("EMBODIRSI_COMMAND", command(far, wrong_key, session, 2 + i))
for i in range(20):
    lc.publish("EMBODIRSI_OPERATOR", event(2, "fake success", wrong_key, session, 300 + i))
sent["unauthenticated"] = 2 + 200 + 20
# Signed with the key, for an older session.
lc.publish("EMBODIRSI_OPERATOR", event(0, "recorded last week", key, session ^ 1, 1))
sent["wrong_session"] = 1
# A harmless signed message (a release nobody asked for), then its bytes replayed.
harmless = event(1, "release", key, session, 10, sender="replayer")
lc.publish("EMBODIRSI_OPERATOR", harmless)
spin(0.05)
for _ in range(5):
    lc.publish("EMBODIRSI_OPERATOR", harmless)
sent["replayed"] = 5
# A signed event of a kind nobody knows.
lc.publish("EMBODIRSI_OPERATOR", event(42, "", key, session, 11, sender="replayer"))
sent["unknown_kind"] = 1
# A keyed sender flooding events: beyond its burst, rate-limited.
for i in range(60):
    lc.publish("EMBODIRSI_OPERATOR", event(1, "flood", key, session, 100 + i, sender="flooder"))
sent["flood"] = 60
# First fragments claiming 4 GB messages, straight onto the group (no LCM library).
raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
for seq in range(2000):
    header = struct.pack(">IIIIHH", 0x4C433033, seq, 0xFFFFFFFF, 0, 0, 2) + b"EMBODIRSI_OPERATOR\0"
    raw.sendto(header + bytes(64), ("239.255.76.67", 7667))
sent["oversized_fragments"] = 2000
spin(0.5)
sent["source_after_attacks"] = state["source"]

# The operator, with the key, for this session.
seq = 1000
lc.publish("EMBODIRSI_OPERATOR", event(0, "pedal down", key, session, seq))
target = [0.2, 0.4, -0.4, 0.0, 0.2, 0.0, 0.3] * 2
end = time.time() + 1.2
while time.time() < end:
    seq += 1
    lc.publish("EMBODIRSI_COMMAND", command(target, key, session, seq))
    spin(0.01)
seq += 1
lc.publish("EMBODIRSI_OPERATOR", event(1, "pedal up", key, session, seq))
seq += 1
lc.publish("EMBODIRSI_OPERATOR", event(2, "grasp fixed", key, session, seq))
spin(0.5)
print(json.dumps(sent), flush=True)
