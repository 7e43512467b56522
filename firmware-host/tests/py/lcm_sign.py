"""Signing operator messages as firmware-host's LCM gate wants them (firmware_host::lcm::auth):
mac = HMAC-SHA256(key, channel, NUL, the message encoded with mac all zeros)."""
import hashlib
import hmac


def read_key(path):
    with open(path, "rb") as f:
        return f.read().rstrip(b"\r\n")


def sign(msg, channel, key, session, sequence, sender):
    msg.session, msg.sequence, msg.sender = session, sequence, sender
    msg.mac = bytes(32)
    msg.mac = hmac.new(key, channel.encode() + b"\0" + msg.encode(), hashlib.sha256).digest()
    return msg.encode()
