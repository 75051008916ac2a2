#!/usr/bin/env python3
"""An independent Foxglove WebSocket protocol v1 client, written from the public spec
(github.com/foxglove/ws-protocol, docs/spec.md), not from dualvd's code.

    foxglove_ws_client.py --url ws://127.0.0.1:8765 --out messages.jsonl [--seconds S]
    foxglove_ws_client.py --url ... --mode never-read     # subscribes, then never reads
    foxglove_ws_client.py --url ... --mode abrupt --seconds 1   # reads, then resets the TCP
    foxglove_ws_client.py --url ... --mode expect-refused       # expects HTTP 503

`normal` (the default, on the `websockets` package): connects with subprotocol
`foxglove.websocket.v1`, reads `serverInfo` and `advertise`, subscribes to every channel,
decodes the binary Message Data frames (opcode 0x01, u32 LE subscription id, u64 LE log
time in ns, payload) and writes one JSON line per message:
    {"topic": ..., "channel_id": ..., "subscription_id": ..., "log_time_ns": ..., "message": {...}}
The first two lines are {"serverInfo": {...}} and {"advertise": {...}}; status messages
are lines {"status": {...}}. Ends when the server closes the connection (or after
--seconds). The misbehaving modes use a raw socket (to control reading and the reset).
"""

import argparse
import base64
import json
import os
import socket
import struct
import sys
import time
from urllib.parse import urlparse

SUBPROTOCOL = "foxglove.websocket.v1"


def normal(url, out_path, seconds, extra_request):
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    counts = {}
    deadline = time.monotonic() + seconds if seconds else None
    with open(out_path, "w", encoding="utf-8") as out, connect(
        url, subprotocols=[SUBPROTOCOL], max_size=1 << 24, open_timeout=10
    ) as ws:
        local = "%s:%d" % ws.local_address[:2]
        if ws.subprotocol != SUBPROTOCOL:
            raise SystemExit(f"server selected subprotocol {ws.subprotocol!r}")
        info = json.loads(ws.recv(timeout=10))
        if info.get("op") != "serverInfo":
            raise SystemExit(f"first message is not serverInfo: {info}")
        out.write(json.dumps({"serverInfo": info}) + "\n")
        channels = {}
        # Advertise may come in several messages; the spec says at least one after serverInfo.
        adv = json.loads(ws.recv(timeout=10))
        if adv.get("op") != "advertise":
            raise SystemExit(f"second message is not advertise: {adv}")
        out.write(json.dumps({"advertise": adv}) + "\n")
        for ch in adv["channels"]:
            channels[ch["id"]] = ch
        subs = {}
        for i, cid in enumerate(sorted(channels)):
            subs[1000 + i] = cid
        ws.send(json.dumps({
            "op": "subscribe",
            "subscriptions": [{"id": sid, "channelId": cid} for sid, cid in subs.items()],
        }))
        if extra_request:
            ws.send(extra_request)
        while True:
            timeout = None
            if deadline is not None:
                timeout = deadline - time.monotonic()
                if timeout <= 0:
                    break
            try:
                data = ws.recv(timeout=timeout)
            except TimeoutError:
                break
            except ConnectionClosed as e:
                out.write(json.dumps({"closed": {"code": e.rcvd.code if e.rcvd else None,
                                                  "reason": e.rcvd.reason if e.rcvd else None}}) + "\n")
                break
            if isinstance(data, str):
                msg = json.loads(data)
                if msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                out.write(json.dumps({msg.get("op", "unknown"): msg}) + "\n")
                continue
            if len(data) < 1:
                continue
            opcode = data[0]
            if opcode != 0x01:
                out.write(json.dumps({"binary_opcode": opcode}) + "\n")
                continue
            sid, log_time = struct.unpack_from("<IQ", data, 1)
            payload = data[13:]
            cid = subs.get(sid)
            if cid is None:
                raise SystemExit(f"message for unknown subscription {sid}")
            ch = channels[cid]
            if ch["encoding"] != "json":
                raise SystemExit(f"unexpected encoding {ch['encoding']}")
            message = json.loads(payload.decode("utf-8"))
            counts[ch["topic"]] = counts.get(ch["topic"], 0) + 1
            out.write(json.dumps({
                "topic": ch["topic"], "channel_id": cid, "subscription_id": sid,
                "log_time_ns": log_time, "message": message,
            }) + "\n")
    print(json.dumps({"mode": "normal", "local": local, "counts": counts}))


def raw_handshake(url, rcvbuf=None, protocol=SUBPROTOCOL):
    u = urlparse(url)
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf:
        # Before connect: the receive window stays small, so not reading stalls the server.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.settimeout(10)
    s.connect((u.hostname, u.port or 80))
    key = base64.b64encode(os.urandom(16)).decode()
    req = (f"GET {u.path or '/'} HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\n"
           "Upgrade: websocket\r\nConnection: Upgrade\r\n"
           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n")
    if protocol:
        req += f"Sec-WebSocket-Protocol: {protocol}\r\n"
    s.sendall((req + "\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = s.recv(1)
        if not chunk:
            break
        head += chunk
    status_line = head.split(b"\r\n", 1)[0].decode(errors="replace")
    return s, status_line, head


def masked_text_frame(text):
    payload = text.encode()
    mask = os.urandom(4)
    n = len(payload)
    if n < 126:
        header = bytes([0x81, 0x80 | n])
    elif n < 65536:
        header = bytes([0x81, 0x80 | 126]) + struct.pack(">H", n)
    else:
        header = bytes([0x81, 0x80 | 127]) + struct.pack(">Q", n)
    return header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


def subscribe_all_raw(s):
    subs = [{"id": i, "channelId": c} for i, c in enumerate(range(1, 6))]
    s.sendall(masked_text_frame(json.dumps({"op": "subscribe", "subscriptions": subs})))


def never_read(url, seconds):
    s, status, _ = raw_handshake(url, rcvbuf=4096)
    if " 101 " not in status + " ":
        raise SystemExit(f"handshake refused: {status}")
    subscribe_all_raw(s)
    print(json.dumps({"mode": "never-read", "status": status,
                      "local": "%s:%d" % s.getsockname()[:2]}), flush=True)
    time.sleep(seconds)
    s.close()


def abrupt(url, seconds):
    s, status, _ = raw_handshake(url)
    if " 101 " not in status + " ":
        raise SystemExit(f"handshake refused: {status}")
    subscribe_all_raw(s)
    local = "%s:%d" % s.getsockname()[:2]
    print(json.dumps({"mode": "abrupt", "connected": local}), flush=True)
    got = 0
    s.settimeout(0.2)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            chunk = s.recv(65536)
        except socket.timeout:
            continue
        if not chunk:
            break
        got += len(chunk)
    # SO_LINGER 0: close sends a TCP reset, no close frame (a crashed client, a pulled cable).
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    s.close()
    print(json.dumps({"mode": "abrupt", "local": local, "bytes_received": got}), flush=True)


def expect_refused(url, protocol=SUBPROTOCOL, code="503"):
    s, status, head = raw_handshake(url, protocol=protocol)
    body = b""
    s.settimeout(2)
    try:
        while True:
            chunk = s.recv(4096)
            if not chunk:
                break
            body += chunk
    except socket.timeout:
        pass
    s.close()
    ok = status.split(" ")[1:2] == [code]
    print(json.dumps({"mode": "expect-refused", "status": status,
                      "body": body.decode(errors="replace")}), flush=True)
    if not ok:
        raise SystemExit(f"expected HTTP {code}, got {status}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--url", required=True)
    ap.add_argument("--out", default="/dev/null")
    ap.add_argument("--seconds", type=float, default=0.0,
                    help="normal: stop after S s (0: until the server closes)")
    ap.add_argument("--mode", default="normal",
                    choices=["normal", "never-read", "abrupt", "expect-refused", "expect-400"])
    ap.add_argument("--extra-request", default=None,
                    help="normal: a text message sent after subscribing (e.g. a publish)")
    a = ap.parse_args()
    if a.mode == "normal":
        normal(a.url, a.out, a.seconds, a.extra_request)
    elif a.mode == "never-read":
        never_read(a.url, a.seconds or 3600)
    elif a.mode == "abrupt":
        abrupt(a.url, a.seconds or 1.0)
    elif a.mode == "expect-refused":
        expect_refused(a.url)
    else:
        expect_refused(a.url, protocol=None, code="400")


if __name__ == "__main__":
    sys.exit(main())
