# Copyright 2026 tissue_force_ros maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Benchmark the force node's mismatch watch on a live graph (issue 26 item 3).

1. **Detection delay**, per effect: the nine single-effect three-phase cases of
   ``cases.concealed`` (sheep preset, 1 N noise, 3 % / 1 % specimen spread; tool inertia
   at 500 Hz, 0.2 N, 0.25 m/s^2) on one insertion each (250 mm/min to 20 mm, 2 s hold, the
   retraction, 5 mm of air first), written as bags, read back and replayed onto a force node
   in sim time (its own process and namespace): per sample its pose, twist and measured
   wrench, then /clock at its stamp, paced at ``--pace`` times the recording's speed. Each
   recording starts from the same stamp: the clock goes back and the node resets the site.
   The delay is from the first sample where the hidden effect changes the measured force by
   more than a tenth of the noise (the case simulated with and without it) to the stamp of the
   first ERROR event; the region and the screen's first effect are reported.
2. **False events per hour**: clean recordings with specimen spread (the same recipe, speeds
   70/150/250/500 mm/min in turn, a new seed each), replayed the same way; events above WARN
   (and WARN events) per hour of recording time. Target: none above WARN in an hour.
3. **Rate, period p99 and latency, watch on against off** in the same run
   (``bench/node_rate.py``'s harness: poses at 1 kHz from the wall clock, the node at 1 kHz on
   the EventsExecutor, its /diagnostics periods), plus a measured wrench at 1 kHz stamped like
   the pose (its force the model's plus 0.5 N noise, so nothing is raised): ``watch.enabled``
   true then false, interleaved ``--repeats`` times. Targets: rate >= 0.99 x, p99 within
   0.1 ms. Latency: pose stamp to wrench receipt, p50/p99.

Run: ``.venv/bin/python bench/live_mismatch.py [--quick]``; prints a table and writes
``bench/results/live_mismatch.json``. ``--quick``: 15 min of clean recording instead of an hour
and 4 s rate windows.
"""

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
import uuid

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
NS = 1_000_000_000
T0 = 1_700_000_000_000_000_000
ONE = {'speed': '250 mm/min', 'depth': '20 mm', 'hold': 2.0, 'pause': 0.5}


def _motion(base, insertion):
    return {**base, 'approach': 0.005, 'repeats': 1, 'insertions': [dict(insertion)]}


def make_cases(folder, seed=11):
    """Write the nine single-effect cases (one insertion each); return their truth dicts."""
    from tissue_force_ros.cases.concealed import CASES, write_case
    out = []
    for case in CASES:
        if len(case.effects) != 1 or case.outsider or case.model != 'three_phase':
            continue
        c = dataclasses.replace(case, motion=_motion(case.motion, ONE), setup=True,
                                axis=(0.0, 0.0, -1.0))
        truth = write_case(c, folder, seed)
        truth['noise_n'] = c.noise_n
        truth['motion'] = c.motion
        out.append(truth)
    return out


def make_clean(folder, hours, seed0=100):
    """Write clean one-insertion recordings totalling ``hours`` of recording time."""
    from tissue_force_ros.cases.concealed import CASES, MOTION, write_case
    clean = [c for c in CASES if c.name == 'clean'][0]
    speeds = ('70 mm/min', '150 mm/min', '250 mm/min', '500 mm/min')
    out, total, k = [], 0.0, 0
    while total < hours * 3600.0:
        ins = {**ONE, 'speed': speeds[k % 4]}
        c = dataclasses.replace(clean, name=f'clean_{k:04d}', motion=_motion(MOTION, ins))
        truth = write_case(c, folder, seed0 + k)
        out.append(truth)
        total += _duration(truth['bag'])
        k += 1
    return out


def _duration(bag):
    from tissue_force_ros.bag import read_bag
    w = read_bag(bag)['/tool/wrench']
    return (w.stamp_ns[-1] - w.stamp_ns[0]) / NS


def acting_from(truth):
    """Return the stamp offset (s) of the first sample where the hidden effect acts."""
    from tissue_force_ros.model import Effects, ThreePhaseModel
    from tissue_force_ros.model.presets import sheep_cof_2019
    from tissue_force_ros.recording import synthesize
    motion = truth['motion']
    kw = {'noise_n': 0.0, 'stiffness_cv': 0.03, 'fracture_cv': 0.01, 'seed': truth['seed'],
          'axis': (0.0, 0.0, -1.0)}
    with_ = synthesize(ThreePhaseModel(sheep_cof_2019(), Effects(truth['effects'])), motion,
                       **kw)
    without = synthesize(ThreePhaseModel(sheep_cof_2019()), motion, **kw)
    diff = np.abs(with_.force[:, 2] - without.force[:, 2])
    idx = np.flatnonzero(diff > 0.1 * truth['noise_n'])
    return float(with_.t[idx[0]]) if idx.size else None


class Player:
    """A force node in its own process (sim time, own namespace) and this process' player."""

    def __init__(self, rate_hz):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock

        from tissue_force_ros import interfaces
        self.ns = '/lm' + uuid.uuid4().hex[:8]
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'tissue_force_ros.nodes.force_node', '--ros-args',
             '-r', f'__ns:={self.ns}', '-r', f'/clock:={self.ns}/clock',
             '-r', f'/diagnostics:={self.ns}/diagnostics',
             '-p', 'use_sim_time:=true', '-p', f'rate_hz:={float(rate_hz)}',
             '-p', 'axis:=[0.0, 0.0, -1.0]', '-p', 'entry_point:=[0.0, 0.0, 0.0]',
             '-p', 'workspace_radius:=1.0', '-p', 'stale_timeout:=0.5'],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node('live_mismatch_player', namespace=self.ns,
                                      context=self.ctx)

        def pub(key):
            e = interfaces.topic('replay', key)
            return self.node.create_publisher(interfaces.msg_type(e), e['name'],
                                              interfaces.qos_profile(e))
        self.pose_pub, self.twist_pub, self.wrench_pub = pub('pose'), pub('twist'), \
            pub('wrench')
        self.clock_pub = self.node.create_publisher(Clock, f'{self.ns}/clock', 10)
        self.clock = Clock()
        self.events, self.diags = [], []
        e = interfaces.topic('force_node', 'mismatch')
        self.node.create_subscription(interfaces.msg_type(e), e['name'], self.events.append,
                                      interfaces.qos_profile(e))
        e = interfaces.topic('force_node', 'diagnostics')
        self.node.create_subscription(interfaces.msg_type(e), f'{self.ns}/diagnostics',
                                      self.diags.append, interfaces.qos_profile(e))
        self.types = {k: interfaces.msg_type(interfaces.topic('replay', k))
                      for k in ('pose', 'twist', 'wrench')}
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 60.0
        while self.node.count_subscribers(f'{self.ns}/tool/wrench') < 1:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError('force node did not come up: '
                                   + self.proc.stderr.read().decode(errors='replace'))
            time.sleep(0.05)
        time.sleep(0.5)

    def _spin(self):
        while not self._stop and self.ctx.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def play(self, bag, pace):
        """Replay ``bag`` (pose, twist, wrench, then /clock per stamp) at ``pace`` x."""
        from tissue_force_ros.bag import read_bag
        data = read_bag(bag)
        p, tw, w = data['/tool/pose'], data['/tool/twist'], data['/tool/wrench']
        pose, twist, wrench = (self.types[k]() for k in ('pose', 'twist', 'wrench'))
        for m in (pose, twist, wrench):
            m.header.frame_id = 'tissue'
        start = time.monotonic()
        t0 = int(w.stamp_ns[0])
        for k in range(w.stamp_ns.size):
            stamp = int(w.stamp_ns[k])
            due = start + (stamp - t0) / NS / pace
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            sec, nsec = stamp // NS, stamp % NS
            for m in (pose, twist, wrench):
                m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
            pp = pose.pose.position
            pp.x, pp.y, pp.z = (float(c) for c in p.position[k])
            q = pose.pose.orientation
            q.x, q.y, q.z, q.w = (float(c) for c in p.orientation[k])
            lin = twist.twist.linear
            lin.x, lin.y, lin.z = (float(c) for c in tw.linear[k])
            f = wrench.wrench.force
            f.x, f.y, f.z = (float(c) for c in w.force[k])
            self.pose_pub.publish(pose)
            self.twist_pub.publish(twist)
            self.wrench_pub.publish(wrench)
            self.clock.clock.sec, self.clock.clock.nanosec = sec, nsec
            self.clock_pub.publish(self.clock)
        time.sleep(0.3)
        return (int(w.stamp_ns[0]), int(w.stamp_ns[-1]))

    def close(self):
        import rclpy
        self._stop = True
        self.thread.join(timeout=5.0)
        self.proc.send_signal(2)
        try:
            self.proc.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _stamp(s):
    return s.sec * NS + s.nanosec


def detection(cases, pace):
    """Replay each case; return one row per effect."""
    player = Player(rate_hz=500.0)
    rows = []
    try:
        player.play(cases[-1]['warmup'], pace)      # compiles the screen's batch kernel
        time.sleep(2.0)
        for truth in cases:
            n0 = len(player.events)
            first, last = player.play(truth['bag'], pace)
            time.sleep(1.5)         # the last screens
            evs = list(player.events[n0:])
            errors = [e for e in evs if e.level == 2]
            acts = acting_from(truth)
            row = {'effect': truth['case'], 'acts_from_s': acts, 'events': len(evs),
                   'errors': len(errors)}
            if errors and acts is not None:
                e = errors[0]
                row.update(delay_s=(_stamp(e.header.stamp) - first) / NS - acts,
                           region=e.region_name, size=e.size,
                           screen=list(e.effects[:3]),
                           named_first=bool(e.effects and e.effects[0] == truth['case']),
                           named_any=any(truth['case'] in list(x.effects) for x in errors))
            rows.append(row)
            print(f'  {truth["case"]:20s} {row.get("delay_s", float("nan")):7.2f} s '
                  f'{row.get("region", "-"):12s} {row.get("screen", "")}', flush=True)
    finally:
        player.close()
    return rows


def false_events(clean, pace):
    """Replay the clean recordings; return the counts and the hours of recording."""
    player = Player(rate_hz=500.0)
    seconds, worst = 0.0, 'OK'
    try:
        for k, truth in enumerate(clean):
            first, last = player.play(truth['bag'], pace)
            seconds += (last - first) / NS
            if k % 20 == 0:
                print(f'  clean {k}/{len(clean)}: {seconds / 60:.1f} min, '
                      f'{len(player.events)} events', flush=True)
        time.sleep(1.5)
        levels = [v.value for d in player.diags for s in d.status for v in s.values
                  if v.key == 'watch_level']
        for lv in ('WARN', 'ERROR'):
            if lv in levels:
                worst = lv
        evs = list(player.events)
    finally:
        player.close()
    hours = seconds / 3600.0
    above = [e for e in evs if e.level >= 2]
    warns = [e for e in evs if e.level == 1]
    return {'recordings': len(clean), 'hours': hours, 'events_above_warn': len(above),
            'warn_events': len(warns), 'above_warn_per_hour': len(above) / hours,
            'warn_per_hour': len(warns) / hours, 'worst_watch_level_on_diagnostics': worst,
            'above_warn_details': [e.detail for e in above][:10]}


def rates(window, repeats):
    """Watch on against off at 1 kHz, interleaved; return the median figures of each."""
    import node_rate as nr
    from tissue_force_ros import interfaces

    class Harness(nr.Harness):
        """node_rate's harness plus a measured wrench with each pose."""

        def _pose_sender(self):
            """Return node_rate's pose sender, also publishing the measured wrench."""
            e = interfaces.topic('replay', 'wrench')
            wpub = self.node.create_publisher(interfaces.msg_type(e), e['name'],
                                              interfaces.qos_profile(e))
            wmsg = interfaces.msg_type(e)()
            wmsg.header.frame_id = 'tissue'
            rng = np.random.default_rng(0)
            send_pose = super()._pose_sender()

            def send(now):
                z = send_pose(now)      # stamped like the pose
                wmsg.header.stamp.sec = now // NS
                wmsg.header.stamp.nanosec = now % NS
                wmsg.wrench.force.z = -nr.A1 * z + 0.5 * float(rng.standard_normal())
                wpub.publish(wmsg)
                return z
            return send

    harness = Harness()
    nr.HARNESS_T0[0] = harness.t0
    out = {'on': [], 'off': []}
    with tempfile.TemporaryDirectory() as tmp:
        params = os.path.join(tmp, 'p.yaml')
        nr.write_node_params(params, 1000.0)
        try:
            for _ in range(repeats):
                for mode in ('on', 'off'):
                    cmd = [sys.executable, '-m', 'tissue_force_ros.nodes.force_node',
                           '--executor', 'events', '--ros-args', '--params-file', params,
                           '-p', f'watch.enabled:={"true" if mode == "on" else "false"}',
                           '-p', 'watch.noise_n:=0.5']
                    fig = harness.measure(cmd, warmup=2.0, window=window)
                    out[mode].append(fig)
                    print(f'  watch {mode:3s}: {fig.get("rate_hz", 0):8.1f} Hz, p99 '
                          f'{fig.get("period_p99_ms", 0):.3f} ms, latency '
                          f'{fig.get("latency_p50_ms", 0):.2f}/{fig.get("latency_p99_ms", 0):.2f}'
                          f' ms, CPU {fig.get("cpu_percent", 0):.0f} %', flush=True)
        finally:
            harness.close()
    return {mode: nr.median_figures(figs) for mode, figs in out.items()}, out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true',
                        help='15 min of clean recording, 4 s rate windows')
    parser.add_argument('--pace', type=float, default=4.0,
                        help="replay speed, times the recording's")
    parser.add_argument('--repeats', type=int, default=3, help='rate windows per mode')
    args = parser.parse_args(argv)
    hours = 0.25 if args.quick else 1.0
    window = 4.0 if args.quick else 8.0
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix='live_mismatch_') as tmp:
        print('detection delay (concealed cases, one insertion each):', flush=True)
        cases = make_cases(os.path.join(tmp, 'cases'))
        cases[-1]['warmup'] = make_clean(os.path.join(tmp, 'warmup'), 1e-6, seed0=99)[0]['bag']
        det = detection(cases, args.pace)
        print(f'false events ({hours:g} h of clean recordings with specimen spread):',
              flush=True)
        clean = make_clean(os.path.join(tmp, 'clean'), hours)
        fal = false_events(clean, args.pace)
    print('rate, watch on vs off (1 kHz, EventsExecutor):', flush=True)
    rate, raw = rates(window, args.repeats)
    on, off = rate['on'], rate['off']
    judge = {'rate_ratio': on['rate_hz'] / off['rate_hz'],
             'p99_excess_ms': on['period_p99_ms'] - off['period_p99_ms']}
    judge['rate_ok'] = judge['rate_ratio'] >= 0.99
    judge['p99_ok'] = judge['p99_excess_ms'] <= 0.1
    judge['false_ok'] = fal['events_above_warn'] == 0
    doc = {'bench': 'live_mismatch', 'quick': args.quick, 'pace': args.pace,
           'host': platform.node(), 'load_1min': os.getloadavg()[0],
           'elapsed_s': time.monotonic() - t_start, 'detection': det, 'false_events': fal,
           'rate': rate, 'rate_runs': raw, 'judge': judge}
    os.makedirs(os.path.join(HERE, 'results'), exist_ok=True)
    with open(os.path.join(HERE, 'results', 'live_mismatch.json'), 'w') as fh:
        json.dump(doc, fh, indent=1, default=str)
    print()
    print('| hidden effect | acts from | ERROR after | region | screen, best first |')
    print('|---|---:|---:|---|---|')
    for r in det:
        delay = f'{r["delay_s"]:.2f} s' if 'delay_s' in r else 'none'
        acts = f'{r["acts_from_s"]:.2f} s' if r['acts_from_s'] is not None else '-'
        print(f'| {r["effect"]} | {acts} | {delay} | {r.get("region", "-")} | '
              f'{", ".join(r.get("screen", []))} |')
    print(f'\nclean: {fal["hours"]:.2f} h, {fal["recordings"]} recordings: '
          f'{fal["events_above_warn"]} events above WARN ({fal["above_warn_per_hour"]:.2f}/h), '
          f'{fal["warn_events"]} WARN ({fal["warn_per_hour"]:.2f}/h); /diagnostics at worst '
          f'{fal["worst_watch_level_on_diagnostics"]}')
    print(f'rate: on {on["rate_hz"]:.1f} Hz / off {off["rate_hz"]:.1f} Hz = '
          f'{judge["rate_ratio"]:.4f}; p99 {on["period_p99_ms"]:.3f} / '
          f'{off["period_p99_ms"]:.3f} ms ({judge["p99_excess_ms"]:+.3f} ms); latency p50/p99 '
          f'on {on.get("latency_p50_ms", 0):.2f}/{on.get("latency_p99_ms", 0):.2f} ms, off '
          f'{off.get("latency_p50_ms", 0):.2f}/{off.get("latency_p99_ms", 0):.2f} ms; '
          f'CPU {on.get("cpu_percent", 0):.0f} / {off.get("cpu_percent", 0):.0f} %')
    print('wrote bench/results/live_mismatch.json')
    return 0


if __name__ == '__main__':
    sys.exit(main())
