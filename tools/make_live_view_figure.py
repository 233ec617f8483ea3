"""Make docs/figures/live_view.png from a real run, as a Foxglove client receives it.

The Foxglove app cannot be installed here, so this is NOT a Foxglove screenshot: the graph runs
``paper_step`` on sim time with the bridge in-process (as ``auv-servo run --foxglove``), a
Python WebSocket client (``websockets``, subprotocol ``foxglove.sdk.v1``) subscribes to the
topics the shipped layout (docs/foxglove_layout.json) plots, decodes the CDR it receives, and
matplotlib draws the layout's panels from those messages only (the layout script's derived
series computed the same way).

    .venv/bin/python tools/make_live_view_figure.py [--out docs/figures/live_view.png]
"""

from __future__ import annotations

import argparse
import json
import struct
import threading
import time
from pathlib import Path

import matplotlib
import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from websockets.sync.client import connect

from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.graph.graph import Graph

matplotlib.use('Agg')
import matplotlib.pyplot as plt

TOPICS = {'/range_estimate': Odometry, '/truth/odom': Odometry,
          '/controller/state': JointState, '/thruster/command': JointState,
          '/diagnostics': DiagnosticArray}
TARGET = 5.048   # the layout script's TARGET: plant_sim target_position [m]


def capture(duration_s: float) -> dict[str, list[tuple[float, object]]]:
    """Run the graph with the bridge; return topic -> [(log time [s], message)] received."""
    ctx = Context()
    rclpy.init(context=ctx)
    graph = Graph(load_scenario('paper_step'), context=ctx, foxglove=('127.0.0.1', 0))
    got: dict[str, list] = {t: [] for t in TOPICS}
    try:
        graph.spin_until(lambda: set(TOPICS) <= set(graph.bridge.served_topics())
                         or graph.bridge.discover_now(), 'the bridge')
        with connect(f'ws://127.0.0.1:{graph.bridge.port}', subprotocols=['foxglove.sdk.v1'],
                     max_size=None) as ws:
            channels: dict[int, str] = {}
            while not set(TOPICS) <= set(channels.values()):
                op = json.loads(ws.recv(timeout=10))
                if op['op'] == 'advertise':
                    channels.update({c['id']: c['topic'] for c in op['channels']})
            subs = [{'id': cid, 'channelId': cid} for cid, t in channels.items() if t in TOPICS]
            ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
            time.sleep(0.5)
            done = threading.Event()

            def step() -> None:
                graph.plant.publish_clock_now()
                while graph.plant.sim_time_s < duration_s:
                    graph.step_sim()
                    time.sleep(0.0005)
                time.sleep(1.0)
                done.set()

            stepper = threading.Thread(target=step)
            stepper.start()
            while not done.is_set():
                try:
                    frame = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(frame, bytes) and frame[0] == 1:
                    sub_id, log_ns = struct.unpack_from('<IQ', frame, 1)
                    topic = channels[sub_id]
                    got[topic].append((log_ns * 1e-9,
                                       deserialize_message(frame[13:], TOPICS[topic])))
            stepper.join()
    finally:
        graph.close()
        rclpy.try_shutdown(context=ctx)
    return got


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def draw(got: dict[str, list], out: Path) -> None:
    est = np.array([(t, m.pose.pose.position.x, m.pose.covariance[0])
                    for t, m in got['/range_estimate']])
    truth = np.array([(t, m.pose.pose.position.x - TARGET) for t, m in got['/truth/odom']])
    state = got['/controller/state']
    st_t = np.array([t for t, _ in state])
    st = np.array([list(m.position) for _, m in state])
    names = list(state[0][1].name)
    # each state is stamped with the estimate it used: commanded position = x_hat - x_err
    by_stamp = {_ns(m.header.stamp): m.pose.pose.position.x for _, m in got['/range_estimate']}
    x_used = np.array([by_stamp.get(_ns(m.header.stamp), np.nan) for _, m in state])
    setpoint = x_used - st[:, names.index('x_err')]
    cmd = np.array([(t, m.velocity[0]) for t, m in got['/thruster/command']])
    nis = np.array([(t, float(kv.value)) for t, m in got['/diagnostics'] for s in m.status
                    if s.name == 'range_estimator' for kv in s.values if kv.key == 'nis'])
    fig, ax = plt.subplots(3, 2, figsize=(12, 9), constrained_layout=True)
    a = ax[0, 0]
    a.plot(est[:, 0], est[:, 1], label='estimate')
    a.plot(st_t, setpoint, '--', label='setpoint')
    a.plot(truth[:, 0], truth[:, 1], label='truth')
    a.set(title='Position vs setpoint, target frame [m]', xlabel='sim time [s]')
    a.legend()
    a = ax[0, 1]
    a.plot(cmd[:, 0], cmd[:, 1], label='n')
    a.plot(st_t, st[:, names.index('n_unlimited')], alpha=0.6, label='n unlimited')
    a.set(title='Propeller speed command [rad/s]', xlabel='sim time [s]')
    a.legend()
    a = ax[1, 0]
    for key in ('sigma', 'lambda1_x_err', 'lambda2_z', 'xdot_err'):
        a.plot(st_t, st[:, names.index(key)], label=key)
    a.set(title='Sliding surface terms [m/s]', xlabel='sim time [s]')
    a.legend()
    a = ax[1, 1]
    sd = np.sqrt(est[:, 2])
    a.fill_between(est[:, 0], est[:, 1] - 2 * sd, est[:, 1] + 2 * sd, alpha=0.3,
                   label='+-2 sigma')
    a.plot(est[:, 0], est[:, 1], label='estimate')
    a.plot(truth[:, 0], truth[:, 1], label='truth')
    a.set(title='Estimate vs truth [m]', xlabel='sim time [s]', xlim=(0, 10))
    a.legend()
    a = ax[2, 0]
    a.plot(nis[:, 0], nis[:, 1], '.-', label='NIS')
    a.axhline(10.83, color='r', ls=':', label='gate 10.83')
    a.set(title='NIS', xlabel='sim time [s]', yscale='log')
    a.legend()
    ax[2, 1].axis('off')
    counts = ', '.join(f'{t} {len(v)}' for t, v in got.items())
    ax[2, 1].text(0, 0.5, 'Messages received over the Foxglove WebSocket\nprotocol '
                  f'(foxglove.sdk.v1) by a Python client:\n{counts}'.replace(', ', '\n'),
                  va='center', family='monospace')
    fig.suptitle('Live view data of `auv-servo run --foxglove` (paper_step), drawn with '
                 'matplotlib from the messages a\nWebSocket client received - the panels of '
                 'docs/foxglove_layout.json, NOT a Foxglove app screenshot')
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    print(f'{out}: {counts}')


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--out', type=Path, default=Path('docs/figures/live_view.png'))
    p.add_argument('--duration', type=float, default=30.0, help='simulated seconds [s]')
    args = p.parse_args()
    draw(capture(args.duration), args.out)


if __name__ == '__main__':
    main()
