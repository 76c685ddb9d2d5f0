# HMAC-SHA256 (RFC 2104) over hashlib.sha256, which the ESP32 port has; it has no hmac
# module. Update manifests are signed with it under the site's key (common/update.py).
from hashlib import sha256

BLOCK = 64  # SHA-256's block size in bytes (RFC 2104: B)


def _pad(key, byte):
    out = bytearray(BLOCK)
    for k in range(len(key)):
        out[k] = key[k] ^ byte
    for k in range(len(key), BLOCK):
        out[k] = byte
    return bytes(out)


def hmac_sha256(key, msg):
    """The 32-byte HMAC-SHA256 of bytes `msg` under bytes `key`."""
    if len(key) > BLOCK:
        key = sha256(key).digest()
    inner = sha256(_pad(key, 0x36))
    inner.update(msg)
    outer = sha256(_pad(key, 0x5C))
    outer.update(inner.digest())
    return outer.digest()


def equal(a, b):
    """a == b for two byte strings, in a time that does not tell where they differ."""
    if len(a) != len(b):
        return False
    d = 0
    for k in range(len(a)):
        d |= a[k] ^ b[k]
    return d == 0
