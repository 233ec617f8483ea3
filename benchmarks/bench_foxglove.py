"""The Foxglove bridge's cost to the control loop, side by side in one run.

The default scenario runs through the node graph on sim time in lockstep (as ``auv-servo run
--no-record``), stepped here so that the wall time of every control period (5 plant steps) is
measured: without the bridge, with the bridge and no client, one client subscribed to the
topics the shipped layout plots (as the Foxglove app subscribes to what its panels use), the
same forwarding every message, one subscribed to every channel, the no-client and layout
cases also on the path before issue 13's changes (``old path``: the bridge subscribes to what
it forwards, every node to /clock), ten layout clients, one slow client (reads one frame every
20 ms) and one that disconnects after 300 frames. The bridge forwards at most its default
``max_rate_hz`` (100 messages a channel per wall second on average); ``every message`` and the
old path forward all of them (``max_rate_hz`` 0), as before the limit. The clients run in
another process (as the Foxglove app would), on the same 2 cores. Configurations are
interleaved over 3 rounds (2 with --quick); each figure is the round with the smallest wall
time. Usage: ``.venv/bin/python benchmarks/bench_foxglove.py [--quick]``; ``--pairs N
[--duration S]`` measures the <= 10 % target alone as N paired runs of S s of sim time
(default 60; longer runs average the machine's jitter out, see :func:`paired`).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time


os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import numpy as np
import rclpy
from rclpy.context import Context

from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.graph import graph as graph_module
from auv_plant_sim.graph.graph import Graph

from auv_msgs_util.foxglove_channels import DEFAULT_MAX_RATE_HZ
from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only

COMMAND = '.venv/bin/python benchmarks/bench_foxglove.py'
TARGET_OVERHEAD = 0.10

CLIENTS = textwrap.dedent('''
    import json, sys, threading, time
    from websockets.sync.client import connect
    port, count, mode = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    wanted = None if sys.argv[4] == 'all' else set(sys.argv[4].split(','))
    ready = threading.Barrier(count + 1)
    frames = [0] * count

    def client(k):
        with connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1'],
                     max_size=None) as ws:
            channels = []
            while not channels:
                op = json.loads(ws.recv(timeout=10))
                if op['op'] == 'advertise':
                    channels = [c['id'] for c in op['channels']
                                if wanted is None or c['topic'] in wanted]
            ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                {'id': c, 'channelId': c} for c in channels]}))
            ready.wait()
            while True:
                try:
                    frame = ws.recv(timeout=5)
                except Exception:
                    return
                frames[k] += isinstance(frame, bytes)
                if mode == 'slow':
                    time.sleep(0.02)
                if mode == 'disconnect' and frames[k] >= 300:
                    return   # leaves mid-stream

    for k in range(count):
        threading.Thread(target=client, args=(k,), daemon=True).start()
    ready.wait()
    print('ready', flush=True)
    sys.stdin.readline()
    print(sum(frames), flush=True)
''')

# what docs/foxglove_layout.json plots (the Foxglove app subscribes to what its panels use)
LAYOUT = '/range_estimate,/controller/state,/truth/odom,/diagnostics,/thruster/command'
CONFIGS = [('no bridge', None, 0, '', ''), ('bridge, no client', 'bridge', 0, '', ''),
           ('old path: no bridge', 'old-none', 0, '', ''),
           ('old path: bridge, no client', 'old', 0, '', ''),
           ('1 client, layout topics', 'bridge', 1, 'fast', LAYOUT),
           ('1 client, layout, every message', 'bridge-all', 1, 'fast', LAYOUT),
           ('old path: 1 client, layout topics', 'old', 1, 'fast', LAYOUT),
           ('1 client, every topic', 'bridge', 1, 'fast', 'all'),
           ('10 clients, layout topics', 'bridge', 10, 'fast', LAYOUT),
           ('1 slow client, layout topics', 'bridge', 1, 'slow', LAYOUT),
           ('1 client leaving mid-stream', 'bridge', 1, 'disconnect', LAYOUT)]


def _one(duration_s: float, bridge: str | None, clients: int, mode: str, topics: str) -> dict:
    ctx = Context()
    rclpy.init(context=ctx)
    proc = None
    try:
        # 'old': the path before (a subscription per watched topic and per node's /clock)
        graph_module.BRIDGE_TAP = graph_module.DIRECT_TIME = bridge not in ('old', 'old-none')
        try:
            # 'bridge-all': max_rate 0, every message forwarded (before the rate limit)
            rate = 0.0 if bridge in ('old', 'bridge-all') else DEFAULT_MAX_RATE_HZ
            graph = Graph(load_scenario('paper_step'), context=ctx,
                          foxglove=('127.0.0.1', 0, rate)
                          if bridge in ('bridge', 'old', 'bridge-all') else None)
        finally:
            graph_module.BRIDGE_TAP = graph_module.DIRECT_TIME = True
        if clients:
            graph.spin_until(lambda: len(graph.bridge.served_topics()) >= 8
                             or graph.bridge.discover_now(), 'the bridge')
            proc = subprocess.Popen([sys.executable, '-c', CLIENTS, str(graph.bridge.port),
                                     str(clients), mode, topics], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, text=True)
            assert proc.stdout.readline().strip() == 'ready'
        plant = graph.plant
        div = graph.control_div
        steps = int(round(duration_s * graph.scenario.plant_rate_hz))
        periods = []
        plant.publish_clock_now()
        t0 = time.perf_counter()
        start = t0
        for k in range(steps):
            graph.step_sim()
            if (k + 1) % div == 0:
                now = time.perf_counter()
                periods.append(now - start)
                start = now
        wall = time.perf_counter() - t0
        x_end = plant.position
        frames = 0
        if proc is not None:
            frames = int(proc.communicate('\n', timeout=60)[0].split()[-1])
        graph.close()
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        rclpy.try_shutdown(context=ctx)
    p = np.asarray(periods) * 1e3
    return {'wall_s': wall, 'period_p50_ms': float(np.median(p)),
            'period_p99_ms': float(np.percentile(p, 99)), 'period_max_ms': float(p.max()),
            'frames_received': frames, 'x_end': x_end}


def run(quick: bool = False) -> dict:
    """Every configuration, interleaved, ``ROUNDS`` times; keep each one's fastest round."""
    duration = 20.0 if quick else 60.0
    rounds = 2 if quick else 3
    best: dict[str, dict] = {}
    for _ in range(rounds):
        for name, bridge, clients, mode, topics in CONFIGS:
            r = _one(duration, bridge, clients, mode, topics)
            if name not in best or r['wall_s'] < best[name]['wall_s']:
                best[name] = r
    base = best['no bridge']['wall_s']
    base_p50 = best['no bridge']['period_p50_ms']
    lines = [f'command: {COMMAND}' + (' --quick' if quick else ''),
             f'{"configuration":<34} {"wall s":>7} {"vs none":>8} {"period p50":>11} '
             f'{"vs none":>8} {"p99":>7} {"max":>7} {"frames":>8}']
    for name, *_ in CONFIGS:
        r = best[name]
        lines.append(f'{name:<34} {r["wall_s"]:7.3f} {r["wall_s"] / base - 1:+7.1%} '
                     f'{r["period_p50_ms"]:9.3f}ms {r["period_p50_ms"] / base_p50 - 1:+7.1%} '
                 f'{r["period_p99_ms"]:5.2f}ms '
                     f'{r["period_max_ms"]:5.1f}ms {r["frames_received"]:>8}')
    same = len({round(r['x_end'], 12) for r in best.values()}) == 1
    one = best['1 client, layout topics']['wall_s'] / base - 1
    old_one = (best['old path: 1 client, layout topics']['wall_s']
               / best['old path: no bridge']['wall_s'] - 1)
    lines.append(f'same trajectory in every configuration: {same}; one client (layout topics) '
                 f'adds {one:+.1%} wall time (old path {old_one:+.1%} over its own '
                 f'no-bridge run; target <= {TARGET_OVERHEAD:.0%}): {one <= TARGET_OVERHEAD}')
    pairs = paired(4 if quick else 12, duration)
    lines.append(pairs['table'].splitlines()[1])
    return {'configs': best, 'one_client_overhead': one, 'identical': same,
            'paired_overheads': pairs['overheads'], 'paired_median': pairs['median'],
            'meets_target': pairs['meets_target'], 'table': '\n'.join(lines)}


def paired(pairs: int, duration_s: float = 60.0) -> dict:
    """The target alone, as paired runs: ``pairs`` times the graph without the bridge and with
    one layout client, back to back (order alternating, so drift and warm-up cancel); each
    pair's wall-time ratio, summarised over the pairs. One run's wall time varies by +-10 %
    on this machine (0.57-0.70 s for the 60 s scenario), so a single best-of-3 cannot show a
    10 % bound; the median of paired ratios can."""
    cases = {'none': (None, 0, '', ''), 'client': ('bridge', 1, 'fast', LAYOUT)}
    ratios = []
    for i in range(pairs):
        order = ('none', 'client') if i % 2 == 0 else ('client', 'none')
        wall = {c: _one(duration_s, *cases[c])['wall_s'] for c in order}
        ratios.append(wall['client'] / wall['none'])
    r = np.asarray(ratios) - 1.0
    q1, med, q3 = np.percentile(r, [25, 50, 75])
    line = (f'command: {COMMAND} --pairs {pairs}'
            + (f' --duration {duration_s:g}' if duration_s != 60.0 else '') + '\n'
            f'one layout client vs no bridge, {pairs} paired runs of {duration_s:.0f} s: '
            f'median {med:+.1%} (quartiles {q1:+.1%} .. {q3:+.1%}), mean {r.mean():+.1%} '
            f'+- {r.std(ddof=1):.1%} sd; pairs within {TARGET_OVERHEAD:.0%}: '
            f'{int((r <= TARGET_OVERHEAD).sum())}/{pairs}; target (median <= '
            f'{TARGET_OVERHEAD:.0%}): {med <= TARGET_OVERHEAD}')
    return {'overheads': r.tolist(), 'median': float(med), 'meets_target':
            bool(med <= TARGET_OVERHEAD), 'table': line}


if __name__ == '__main__':
    if '--pairs' in sys.argv:
        duration = (float(sys.argv[sys.argv.index('--duration') + 1])
                    if '--duration' in sys.argv else 60.0)
        print(paired(int(sys.argv[sys.argv.index('--pairs') + 1]), duration)['table'])
    else:
        print(run(quick='--quick' in sys.argv)['table'])
