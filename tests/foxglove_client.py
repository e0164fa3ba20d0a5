#!/usr/bin/env python3
"""An independent Foxglove WebSocket client for tests/foxglove.rs: the Python `websockets`
package speaking the Foxglove protocol (subprotocol foxglove.sdk.v1) by hand, none of
finforce's or Foxglove's code.

    foxglove_client.py URL TOPIC COUNT [SUBPROTOCOL]

Connects, reads serverInfo and the advertised channels, checks the channel of TOPIC (JSON
messages, a jsonschema schema), subscribes, receives COUNT message-data frames, decodes each
one and validates it against the advertised schema (jsonschema, draft 2020-12), and prints one
JSON object on stdout: the server's name, the channel, and per sample the cycle, the frame's
log time and link 3's force. SUBPROTOCOL is the one name it offers (default
foxglove.sdk.v1; foxglove.websocket.v1 is the protocol's older name). Says "subscribed" on stderr once the subscribe is sent. Any
protocol error, timeout or invalid message exits 1 with the reason."""

import asyncio
import json
import struct
import sys

import jsonschema
import websockets

SUBPROTOCOL = "foxglove.sdk.v1"
TIMEOUT_S = 60.0
OP_MESSAGE_DATA = 0x01


async def recv(ws):
    return await asyncio.wait_for(ws.recv(), TIMEOUT_S)


async def main(url, topic, count, subprotocol):
    async with websockets.connect(url, subprotocols=[subprotocol], max_size=None) as ws:
        if ws.subprotocol != subprotocol:
            raise SystemExit(f"server chose subprotocol {ws.subprotocol!r}")
        info, channel = None, None
        while channel is None:
            m = await recv(ws)
            if not isinstance(m, str):
                continue
            m = json.loads(m)
            if m["op"] == "serverInfo":
                info = m
            elif m["op"] == "advertise":
                channel = next((c for c in m["channels"] if c["topic"] == topic), None)
        if info is None:
            raise SystemExit("no serverInfo before the advertisement")
        if channel["encoding"] != "json" or channel.get("schemaEncoding") != "jsonschema":
            raise SystemExit(f"channel {channel!r} is not JSON with a jsonschema schema")
        schema = json.loads(channel["schema"])
        jsonschema.Draft202012Validator.check_schema(schema)
        validator = jsonschema.Draft202012Validator(schema)
        sub_id = 7
        await ws.send(
            json.dumps(
                {"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": channel["id"]}]}
            )
        )
        print("subscribed", file=sys.stderr, flush=True)
        samples = []
        while len(samples) < count:
            m = await recv(ws)
            if isinstance(m, str) or m[0] != OP_MESSAGE_DATA:
                continue
            sid, log_time = struct.unpack_from("<IQ", m, 1)
            if sid != sub_id:
                raise SystemExit(f"message for subscription {sid}, not {sub_id}")
            msg = json.loads(m[13:])
            errors = sorted(validator.iter_errors(msg), key=lambda e: e.path)
            if errors:
                e = errors[0]
                raise SystemExit(f"cycle {msg.get('cycle')}: {list(e.path)}: {e.message}")
            samples.append(
                {"cycle": msg["cycle"], "log_time": log_time, "force3": msg["links"][2]["force_n"]}
            )
        print(
            json.dumps(
                {
                    "server": info["name"],
                    "topic": channel["topic"],
                    "schema_name": channel["schemaName"],
                    "samples": samples,
                }
            )
        )


if __name__ == "__main__":
    try:
        offered = sys.argv[4] if len(sys.argv) > 4 else SUBPROTOCOL
        asyncio.run(main(sys.argv[1], sys.argv[2], int(sys.argv[3]), offered))
    except (OSError, asyncio.TimeoutError, websockets.WebSocketException) as e:
        raise SystemExit(f"foxglove_client: {type(e).__name__}: {e}")
