"""The framing raidstore's simulator workers speak over stdin/stdout.

A message is `u32 LE length` followed by that many bytes: `u32 LE header length`, the
header (UTF-8 JSON, small: no pixel lists), then the blobs it lists under "blobs",
back to back, as raw little-endian bytes. Stdlib only, so the point-mass worker
runs on any Python.
"""

import json
import os
import struct
import sys

PROTOCOL = 1
MAX_MESSAGE = 256 << 20


class Blob:
    """Raw bytes with a dtype and a shape, sent after the header."""

    def __init__(self, name, dtype, shape, data):
        self.name, self.dtype, self.shape, self.data = name, dtype, list(shape), bytes(data)


def take_stdio():
    """Keeps the protocol on private duplicates of fd 0 and fd 1, then points fd 1 at
    stderr and fd 0 at /dev/null, so no library print or prompt touches it."""
    proto_in = os.fdopen(os.dup(0), "rb", buffering=0)
    proto_out = os.fdopen(os.dup(1), "wb", buffering=0)
    os.dup2(2, 1)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    sys.stdout = sys.stderr
    return proto_in, proto_out


def _read_exact(f, n):
    buf = bytearray()
    while len(buf) < n:
        chunk = f.read(n - len(buf))
        if not chunk:
            return None
        buf.extend(chunk)
    return bytes(buf)


def read_message(f):
    """One request: (header dict, {name: bytes}); None at end of input."""
    head = _read_exact(f, 4)
    if head is None:
        return None
    (n,) = struct.unpack("<I", head)
    if n < 4 or n > MAX_MESSAGE:
        raise ValueError(f"message length {n} out of range")
    body = _read_exact(f, n)
    if body is None:
        return None
    (h,) = struct.unpack("<I", body[:4])
    header = json.loads(body[4 : 4 + h].decode("utf-8"))
    blobs, at = {}, 4 + h
    for b in header.get("blobs", []):
        blobs[b["name"]] = body[at : at + b["len"]]
        at += b["len"]
    return header, blobs


def write_message(f, header, blobs=()):
    """Writes one reply: the header with its blob list, then the blobs."""
    header = dict(header)
    header["blobs"] = [
        {"name": b.name, "dtype": b.dtype, "shape": b.shape, "len": len(b.data)} for b in blobs
    ]
    h = json.dumps(header, separators=(",", ":")).encode("utf-8")
    body = struct.pack("<I", len(h)) + h + b"".join(b.data for b in blobs)
    f.write(struct.pack("<I", len(body)) + body)
    f.flush()


def error(kind, message):
    """A refusal the Rust side turns into a typed error."""
    return {"ok": False, "kind": kind, "error": message}
