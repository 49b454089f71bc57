"""Live-view benchmark: the 100 Hz loop's wake-up lateness with the view off and on, with no
client, a client that reads, a client that never reads and a client that floods the server.

Prints figures, asserts nothing (a shared VM: compare the modes within one run). Each mode runs
the loop on the simulated seat in real time (wall clock, telemetry on, as ``regenctl run``), with
the live view fed by the loop's ``after_row`` hand-off; the clients are separate processes (as
the Foxglove app on a laptop is), speaking the Foxglove SDK's WebSocket protocol on loopback:

* ``reading``: subscribes to the rows and the status, reads everything until the server closes;
* ``stalled``: subscribes, then never reads again (its socket buffers fill; the server drops the
  oldest messages of its backlog);
* ``flooding``: subscribes and unsubscribes as fast as it can (bounded in time: the run's
  length), reading nothing;
* ``churning``: connects, subscribes and drops the connection (no close frame), in a loop;
* ``garbage``: sends frames that are not the protocol (text that is no JSON) as fast as it can,
  reading nothing: each is an error in the SDK, answered to the client; ``client_errors`` (in
  the ``client got`` column) counts those that reached Python (none unless
  ``FOXGLOVE_LOG_LEVEL`` is set: each that does takes the GIL).

The load average is printed beside each mode (at its start): on a shared machine compare the
modes within one run, and rerun on a quiet one.

The loop runs at normal priority unless ``--fifo PRIO`` (the daemon's
``loop.realtime_priority``): then the loop thread alone is SCHED_FIFO, the view's threads and
the clients are not.

Usage: .venv/bin/python benchmarks/bench_view.py [--seconds S] [--rounds N] [--decimation N]
[--fifo PRIO] [--modes a,b,...]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SUBPROTOCOL = "foxglove.sdk.v1"
#: The client processes' kinds.
CLIENTS = ("reading", "stalled", "flooding", "churning", "garbage")
#: The modes, by the short name --modes takes.
MODES = {
    "off": "no view",
    "none": "view, no client",
    "reading": "view, reading client",
    "stalled": "view, stalled client (never reads)",
    "flooding": "view, flooding client",
    "churning": "view, churning client",
    "garbage": "view, garbage client",
}


# --- the client processes -------------------------------------------------------------------
async def _subscribed(port: int) -> tuple:
    """A connection subscribed to both channels, once its first message arrived."""
    import websockets

    url = f"ws://127.0.0.1:{port}"
    ws = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_queue=None)
    channels: dict[str, int] = {}
    while len(channels) < 2:
        msg = json.loads(await ws.recv())
        if msg["op"] == "advertise":
            channels.update({c["topic"]: c["id"] for c in msg["channels"]})
    subs = [{"id": i + 1, "channelId": cid} for i, cid in enumerate(channels.values())]
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    while not isinstance(await ws.recv(), bytes):  # the first message: the subscription is live
        pass
    return ws, subs


async def _client(mode: str, port: int, seconds: float) -> dict:
    import websockets

    ws, subs = await _subscribed(port)
    print("subscribed", flush=True)  # the benchmark's handshake: the loop starts now
    end = time.monotonic() + seconds
    received = sent = 0
    if mode == "reading":
        while time.monotonic() < end:
            try:
                data = await asyncio.wait_for(ws.recv(), max(0.05, end - time.monotonic()))
            except TimeoutError:
                break
            except websockets.ConnectionClosed:
                break
            received += isinstance(data, bytes)
    elif mode == "stalled":
        ws.transport.pause_reading()  # never reads again
        await asyncio.sleep(seconds)
    elif mode == "flooding":
        ws.transport.pause_reading()
        ids = [s["id"] for s in subs]
        while time.monotonic() < end:
            try:
                await ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": ids}))
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            except websockets.ConnectionClosed:
                break
            sent += 2
            if sent % 200 == 0:
                await asyncio.sleep(0)
    elif mode == "churning":
        ws.transport.abort()
        while time.monotonic() < end:
            try:
                ws, _ = await asyncio.wait_for(_subscribed(port), max(0.05, end - time.monotonic()))
            except (TimeoutError, OSError, websockets.ConnectionClosed):
                continue
            ws.transport.abort()  # a crashed app: no close frame
            sent += 1
    elif mode == "garbage":
        ws.transport.pause_reading()
        while time.monotonic() < end:
            try:
                await ws.send("not json")
            except websockets.ConnectionClosed:
                break
            sent += 1
            if sent % 200 == 0:
                await asyncio.sleep(0)
    ws.transport.abort()
    return {"received": received, "sent": sent}


def client_main(mode: str, port: int, seconds: float) -> None:
    print(json.dumps(asyncio.run(_client(mode, port, seconds))), flush=True)


# --- the daemon side ------------------------------------------------------------------------
def run_mode(seconds: float, mode: str, decimation: int, tmp: str, fifo: int = 0) -> dict:
    import dataclasses

    from hal.base import WallClock
    from regenctl.runtime import app
    from regenctl.runtime.config import load_config
    from regenctl.runtime.service.realtime import SWITCH_INTERVAL_S
    from regenctl.runtime.telemetry.writer import TelemetryConfig, TelemetryWriter
    from regenctl.runtime.view import LiveView

    cfg = load_config(os.path.join(ROOT, "config", "sim.yaml"))
    clock = WallClock(spin_s=cfg.loop.spin_s)
    sensors, drive = app.build_hal(cfg, clock)
    controller = app.build_controller(cfg, app.build_law(cfg))
    telemetry = TelemetryWriter(TelemetryConfig(path=os.path.join(tmp, f"{mode}.csv")))
    loop = app.build_loop(cfg, sensors, drive, controller, clock, telemetry, None, realtime=True)
    view = None
    client = None
    if mode != "no view":
        vcfg = dataclasses.replace(cfg.view, enabled=True, port=0, decimation=decimation)
        view = LiveView(vcfg, status=lambda: {"mode": "bench"})  # status once a second
        view.start()
        loop.after_row = view.offer
        kind = mode.removeprefix("view, ").split()[0]
        if kind in CLIENTS:
            client = subprocess.Popen(
                [
                    sys.executable,
                    __file__,
                    "--client",
                    kind,
                    "--port",
                    str(view.port),
                    "--seconds",
                    str(seconds + (30.0 if kind == "reading" else 2.0)),
                ],
                stdout=subprocess.PIPE,
                text=True,
            )
            line = client.stdout.readline()  # connected and subscribed before the loop starts
            if line.strip() != "subscribed":
                raise RuntimeError(f"the {kind} client did not subscribe: {line!r}")
    sensors.open()
    drive.open()
    telemetry.open()
    if fifo:  # the loop thread only, as the daemon does (the view's threads started before)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
    switch = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # as the daemon runs
    try:
        res = loop.run(seconds)
    finally:
        sys.setswitchinterval(switch)
        if fifo:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        telemetry.close()
        drive.close()
        sensors.close()
        if view is not None:
            view.stop()
    out = {
        "mode": mode,
        "cycles": res.cycles,
        "missed": res.missed_deadlines,
        "rows": telemetry.rows_written,
        **res.timing["lateness"],
    }
    if view is not None:
        out.update(view.counters())
    if client is not None:
        text, _ = client.communicate(timeout=60)
        out.update(json.loads(text.strip().splitlines()[-1]) if text.strip() else {})
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0, help="wall-clock run per mode")
    ap.add_argument("--decimation", type=int, default=1, help="view.decimation")
    ap.add_argument(
        "--fifo", type=int, default=0, metavar="PRIO", help="SCHED_FIFO priority of the loop"
    )
    ap.add_argument("--rounds", type=int, default=1, help="times each mode runs (in turn)")
    ap.add_argument(
        "--modes",
        default=",".join(MODES),
        help="comma-separated modes to run (default: all): " + ", ".join(MODES),
    )
    ap.add_argument("--client", choices=CLIENTS, help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client:
        client_main(args.client, args.port, args.seconds)
        return
    from regenctl.runtime import app
    from regenctl.runtime.config import load_config

    app.simulate(load_config(os.path.join(ROOT, "config", "sim.yaml")), duration_s=1.0)  # warm up
    load = os.getloadavg()[0]
    print(
        f"Live view: 100 Hz loop on the simulated seat, {args.seconds:g} s per mode, telemetry "
        f"on, view.decimation {args.decimation}, SCHED_FIFO {args.fifo or 'off'}; load average "
        f"{load:.2f} on {os.cpu_count()} CPUs at the start"
    )
    unknown = [k for k in args.modes.split(",") if k.strip() not in MODES]
    if unknown:
        ap.error(f"--modes: unknown {', '.join(unknown)} (known: {', '.join(MODES)})")
    modes = [MODES[k.strip()] for k in args.modes.split(",")]
    print(
        f"  {'mode':<36}{'load':>6}{'lateness p50':>13}{'p99':>11}{'max':>10}{'missed':>8}"
        f"{'rows/cycles':>13}{'published':>11}{'unwatched':>11}{'dropped':>9}{'client got':>12}"
    )
    results: dict[str, list[dict]] = {m: [] for m in modes}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.rounds):  # the modes in turn, so slow drifts of load hit them alike
            for mode in modes:
                load = os.getloadavg()[0]
                r = run_mode(args.seconds, mode, args.decimation, tmp, args.fifo)
                results[mode].append(r)
                got = r.get("received", "")
                if mode.endswith("flooding client"):
                    got = f"sent {r.get('sent', 0)}"
                elif mode.endswith("garbage client"):
                    got = f"sent {r.get('sent', 0)}, {r.get('client_errors', 0)} err"
                elif mode.endswith("churning client"):
                    got = f"{r.get('sent', 0)} conn."
                rows = f"{r['rows']}/{r['cycles']}"
                print(
                    f"  {mode:<36}{load:>6.2f}{r['p50_us']:>10.1f} us{r['p99_us']:>8.1f} us"
                    f"{r['max_us']:>7.0f} us{r['missed']:>8}{rows:>13}"
                    f"{r.get('rows_published', ''):>11}{r.get('rows_unwatched', ''):>11}"
                    f"{r.get('rows_dropped', ''):>9}{got!s:>12}"
                )
    if args.rounds > 1:
        print(f"  median over {args.rounds} rounds:")
        for mode, rs in results.items():
            p50 = statistics.median(r["p50_us"] for r in rs)
            p99 = statistics.median(r["p99_us"] for r in rs)
            print(f"  {mode:<36}{'':>6}{p50:>10.1f} us{p99:>8.1f} us")
    print("  (load: the 1-minute load average at the mode's start;")
    print("   p50/p99/max: the loop's wake-up lateness against its deadline; rows: telemetry rows")
    print("   written; published, unwatched, dropped: the view's rows handed to the server, taken")
    print("   while no client was subscribed, lost in the hand-off)")


if __name__ == "__main__":
    main()
