"""
Soak benchmark: 10,000 lanes x 1,000 actuators at 10 Hz through the three executables.

Run as ``python bench/bench_soak.py [--minutes M | --quick] [--keep DIR]`` (not part of the test
suite; ``make bench`` runs its one-minute ``--quick`` form). A 10000 x 1000 model YAML (uniform
centres 10 lanes apart, the paper's response ``vanantwerp2001``, uniform gains, theta 120 s,
tau 31.98 s) and its offline design (``design --offline``) are written to a temporary folder;
then three child processes run: plant_sim (realtime, sample_time 20 s, time_scale 200: 10
samples a wall second), svd_controller (``design_file``) and the recorder (``python -m
cd_control.nodes.record``), each ``python -m ...`` with loopback DDS and a private domain.

Reported, as a markdown table:

- messages: per topic, how many the plant published (from the steps in its ``~/status``: one
  profile, positions and status per step) against how many the bag holds, between the first
  and the last step the bag saw (the recorder, like ``ros2 bag record``, misses what was
  published before it matched); the setpoints and controller statuses against the profiles;
- resident memory (VmRSS of /proc/PID/status) of each process after the warm-up and at the end,
  and its growth (target under 5 %);
- controller latency, median and p99: the recorder's receive time of each profile to that of
  the first setpoints after it (both through the same recorder, so its own delay cancels).
"""

import argparse
import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
import yaml  # noqa: E402

MODEL = {'name': 'soak_10000x1000', 'n_actuators': 1000, 'n_lanes': 10000,
         'actuator_centres': {'rule': 'uniform', 'spacing_lanes': 10.0},
         'response': {'shape': 'vanantwerp2001'},
         'gain_profile': {'shape': 'uniform', 'value': 1.0},
         'dynamics': {'theta_s': 120.0, 'tau_s': 31.98}}
SAMPLE_TIME_S, TIME_SCALE = 20.0, 200.0
TOPICS = ('profile', 'actuator_positions', 'actuator_setpoints', 'plant_sim/status',
          'controller/status')
GROWTH_LIMIT = 0.05


def environment() -> dict:
    """Return the children's environment: loopback DDS, a private domain, logs in build/."""
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=env.get('ROS_DOMAIN_ID', str(101 + os.getpid() % 100)),
               ROS_LOG_DIR=env.get('ROS_LOG_DIR', str(ROOT / 'build' / 'ros_log')),
               RMW_IMPLEMENTATION='rmw_fastrtps_cpp', OPENBLAS_NUM_THREADS='1',
               PYTHONPATH=os.pathsep.join([str(ROOT), env.get('PYTHONPATH', '')]))
    return env


def child(args: list, log: Path, env: dict) -> subprocess.Popen:
    """Start ``python ARGS`` with its output in a log file."""
    with open(log, 'w') as out:
        return subprocess.Popen([sys.executable, *args], cwd=ROOT, env=env, stdout=out,
                                stderr=subprocess.STDOUT)


def wait_for_text(log: Path, text: str, proc: subprocess.Popen, timeout_s: float) -> None:
    """Poll a child's log until it holds a text; fail if the child dies or time runs out."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if text in log.read_text():
            return
        if proc.poll() is not None:
            raise SystemExit(f'soak: {log.name} ended early:\n{log.read_text()[-2000:]}')
        time.sleep(0.2)
    raise SystemExit(f'soak: no {text!r} in {log.name} within {timeout_s:.0f} s')


def rss_kib(pid: int) -> int:
    """Return the resident memory of a process in KiB (VmRSS)."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    raise RuntimeError(f'no VmRSS for {pid}')


def stop(proc: subprocess.Popen, timeout_s: float = 60.0) -> int:
    """SIGINT a child and return its exit code (SIGKILL after timeout_s)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def read_bag(path: Path) -> dict:
    """Return per topic the receive times (s) and, for the statuses, the JSON."""
    out = {t: {'t': [], 'json': []} for t in TOPICS}
    with AnyReader([path]) as reader:
        by_name = {c.topic.lstrip('/'): c for c in reader.connections}
        wanted = [by_name[t] for t in TOPICS if t in by_name]
        for conn, t_ns, raw in reader.messages(connections=wanted):
            topic = conn.topic.lstrip('/')
            out[topic]['t'].append(t_ns * 1e-9)
            if topic.endswith('status'):
                out[topic]['json'].append(json.loads(reader.deserialize(raw, conn.msgtype).data))
    return out


def answers(profile_t: list, times: list) -> np.ndarray:
    """Return the times of a controller topic from the first recorded profile on."""
    t = np.asarray(times)
    return t[t >= profile_t[0]]


def latencies(profile_t: list, setpoint_t: list) -> np.ndarray:
    """
    Return the time from each recorded profile to its setpoints.

    The controller answers every profile once and in order, so the k-th setpoints after the
    first recorded profile answer the k-th profile (an answer may come after the next
    profile: the p99). A small negative difference is the recorder taking a profile (80 KB)
    later than its answer; a large one would be a lost answer. Both are reported.
    """
    p, s = np.asarray(profile_t), answers(profile_t, setpoint_t)
    n = min(p.size, s.size)
    lat = s[:n] - p[:n]
    if np.any(lat < 0):
        print(f'soak: {int(np.sum(lat < 0))} answers stamped by the recorder before their '
              f'profile, by up to {-1e3 * lat.min():.1f} ms', flush=True)
    return lat


def prepare(work: Path, env: dict) -> Path:
    """Write the model and its offline design; return the model path."""
    model_path = work / 'soak_model.yaml'
    model_path.write_text(yaml.safe_dump(MODEL, sort_keys=False))
    params = work / 'design_params.yaml'
    params.write_text(yaml.safe_dump({'/**/design': {'ros__parameters': {
        'model': str(model_path), 'sample_time': SAMPLE_TIME_S}}}))
    started = time.monotonic()
    done = subprocess.run([sys.executable, '-m', 'cd_design.node', '--offline', str(params),
                           '--out', str(work / 'design')], cwd=ROOT, env=env,
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f'soak: design --offline failed: {done.stderr.strip()}')
    print(f'design --offline: {time.monotonic() - started:.0f} s: {done.stdout.strip()}',
          flush=True)
    return model_path


def run(minutes: float, work: Path) -> dict:
    """Run the soak and return its measurements."""
    env = environment()
    model_path = prepare(work, env)
    bag = work / 'bag'
    logs = {name: work / f'{name}.log' for name in ('controller', 'recorder', 'plant')}
    procs = {}
    try:
        procs['recorder'] = child(['-m', 'cd_control.nodes.record', '-o', str(bag), *TOPICS],
                                  logs['recorder'], env)
        procs['controller'] = child(
            ['-m', 'cd_control.nodes.svd_controller', '--ros-args', '-p', f'model:={model_path}',
             '-p', f"design_file:={work / 'design'}"], logs['controller'], env)
        wait_for_text(logs['controller'], 'modes)', procs['controller'], 300.0)
        procs['plant'] = child(
            ['-m', 'cd_plant_sim.node', '--ros-args', '-p', f'model:={model_path}',
             '-p', 'mode:=realtime', '-p', f'time_scale:={TIME_SCALE}'], logs['plant'], env)
        wait_for_text(logs['plant'], 'mode realtime', procs['plant'], 300.0)
        warm_up_s = min(30.0, 0.25 * minutes * 60.0)
        started = time.monotonic()
        time.sleep(warm_up_s)  # a benchmark's clock, not a test's synchronization
        rss_start = {name: rss_kib(p.pid) for name, p in procs.items()}
        time.sleep(max(0.0, minutes * 60.0 - warm_up_s))
        rss_end = {name: rss_kib(p.pid) for name, p in procs.items()}
        wall_s = time.monotonic() - started
        codes = {'plant': stop(procs['plant'])}
        time.sleep(2.0)  # the last answers and statuses reach the recorder
        codes['controller'] = stop(procs['controller'])
        time.sleep(1.0)
        codes['recorder'] = stop(procs['recorder'], 300.0)
    finally:
        for proc in procs.values():
            stop(proc, 10.0)
    data = read_bag(bag)
    steps = [s['step'] for s in data['plant_sim/status']['json']]
    first, last = min(steps), max(steps)
    expected = last - first + 1
    lat = latencies(data['profile']['t'], data['actuator_setpoints']['t'])
    ctrl_status = data['controller/status']['json']
    profile_t = data['profile']['t']
    recorded = {t: len(data[t]['t']) if t in ('profile', 'actuator_positions', 'plant_sim/status')
                else answers(profile_t, data[t]['t']).size for t in TOPICS}
    return {'minutes': minutes, 'wall_s': wall_s, 'codes': codes, 'first_step': first,
            'last_step': last, 'expected': expected, 'recorded': recorded,
            'missing_steps': expected - len(set(steps)),
            'rss_start': rss_start, 'rss_end': rss_end, 'latency_s': lat,
            'rate_hz': (expected - 1) / (data['plant_sim/status']['t'][-1]
                                         - data['plant_sim/status']['t'][0]),
            'rejected': (ctrl_status[-1]['rejected_profiles'] if ctrl_status else None,
                         data['plant_sim/status']['json'][-1]['rejected_setpoints']),
            'final_state': ctrl_status[-1]['state'] if ctrl_status else None,
            'recorder_tail': logs['recorder'].read_text().strip().splitlines()[-7:]}


def table(r: dict) -> str:
    """Return the measurements as markdown."""
    lines = [f"Soak: 10,000 lanes x 1,000 actuators, {r['minutes']:g} min at "
             f"{r['rate_hz']:.2f} Hz (plant steps {r['first_step']}..{r['last_step']} in the "
             f"bag), exit codes {r['codes']}, controller state at the end: "
             f"{r['final_state']!r}, rejected (profiles, setpoints): {r['rejected']}", '',
             '| topic | published | in the bag | missing |', '| --- | ---: | ---: | ---: |']
    for topic in TOPICS:
        got = r['recorded'][topic]
        who = 'plant' if topic in ('profile', 'actuator_positions', 'plant_sim/status') \
            else 'controller'
        published = r['expected'] if who == 'plant' else r['recorded']['profile']
        note = '' if who == 'plant' else ' (one per profile in the bag; counted from the first)'
        lines.append(f'| {topic} | {published}{note} | {got} | {published - got} |')
    lines += ['', f"Plant steps missing from the bag's plant_sim/status: {r['missing_steps']}",
              '', '| process | VmRSS after warm-up (MiB) | at the end (MiB) | growth |',
              '| --- | ---: | ---: | ---: |']
    for name in r['rss_start']:
        a, b = r['rss_start'][name] / 1024, r['rss_end'][name] / 1024
        flag = '' if b / a - 1 < GROWTH_LIMIT else ' (over 5 %)'
        lines.append(f'| {name} | {a:.1f} | {b:.1f} | {100 * (b / a - 1):+.2f} %{flag} |')
    lat = 1e3 * r['latency_s']
    lines += ['', '| controller latency (profile to setpoints, recorder clock) | ms |',
              '| --- | ---: |', f'| median | {np.median(lat):.2f} |',
              f'| p99 | {np.percentile(lat, 99):.2f} |', f'| max | {lat.max():.2f} |',
              f'| profiles paired | {lat.size} of {r["recorded"]["profile"]} |']
    return '\n'.join(lines)


def main(argv=None) -> int:
    """Run the soak benchmark and print its table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--minutes', type=float, default=10.0, help='run time (default 10)')
    parser.add_argument('--quick', action='store_true', help='one minute')
    parser.add_argument('--keep', type=Path, metavar='DIR',
                        help='work in DIR and keep the bag and logs (default: a temporary '
                        'folder, removed)')
    args = parser.parse_args(argv)
    minutes = 1.0 if args.quick else args.minutes
    work = args.keep or Path(tempfile.mkdtemp(prefix='cd_soak_'))
    work.mkdir(parents=True, exist_ok=True)
    try:
        print(table(run(minutes, work)))
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
