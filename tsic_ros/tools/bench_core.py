"""CPU figures of `tsic-bench`: calibration, controller step, plant step, simulation, lockstep.

Every figure is measured in blocks after a warm-up and reported as its median and its
99th-percentile *worst* block (`spread`): for a cost (µs, ns) that is the 99th percentile,
for a rate (Hz, real-time factor) the rate of the 99th-percentile slowest block. The
controller and the plant are fed realistic inputs: the encoder angles, commands and
torques of a closed-loop run recorded with :func:`~tsic_ros.sim.simulate.simulate`
(a periodic move into an aluminium-like wall and back, gravity on), replayed exactly.
"""

import cProfile
import gc
import math
import os
import pstats
import time

from tsic_ros.sim.simulate import simulate
from tsic_ros.control.joint_controller import JointController
from tsic_ros.control.params import ControllerParams
from tsic_ros.control.trajectory import Trajectory
from tsic_ros.plant.actuator import Actuator
from tsic_ros.plant.params import PlantParams, Scenario

TWO_PI = 2.0 * math.pi
# The controller with every feature on: DOB, MEDOB with friction, ATE in the Kf schedule
# and in the impedance input, Kf schedule, impedance, saturation.
FULL_FEATURES = {'ate_compensation': True, 'ate_in_impedance': True}
# One period of the benchmark's move: rest, quintic into the wall at 0.6 rad (command to
# 0.8 rad, peak speed ~1.9 rad/s as the paper's 2 rad/s), push, back, rest.
MOVE_TIMES_S = (0.0, 0.2, 1.0, 1.2, 2.0)
MOVE_POSITIONS_RAD = (0.0, 0.0, 0.8, 0.8, 0.0)
WALL_RAD = 0.6
BLOCK = 100  # calls timed together: the clock's own cost stays below 1 % of a block


def controller_params(ts_s=100e-6):
    return ControllerParams(ts_s=ts_s, **FULL_FEATURES)


def scenario():
    return Scenario(gravity=True, wall=True, wall_angle_rad=WALL_RAD)


class PeriodicMove:
    """The benchmark's command, repeated for ever (anything with `sample(t)`)."""

    def __init__(self):
        self._trajectory = Trajectory(list(MOVE_TIMES_S), list(MOVE_POSITIONS_RAD))
        self._period = MOVE_TIMES_S[-1]

    def sample(self, t_s):
        return self._trajectory.sample(t_s % self._period)


# -- statistics ---------------------------------------------------------------------------

def percentile(values, q):
    """Nearest-rank percentile (q in 0..1) of a non-empty sequence."""
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))
    return ordered[index]


def spread(values, rate=False):
    """{'median', 'p99'} of block figures; for a rate, p99 is the slow tail (1st pct)."""
    values = [float(v) for v in values]
    return {'median': percentile(values, 0.5),
            'p99': percentile(values, 0.01 if rate else 0.99)}


def per_call(samples_ns, overhead_ns):
    """Per-call distribution in µs of individually timed calls, clock cost removed."""
    us = [max(0.0, (s - overhead_ns) * 1e-3) for s in samples_ns]
    return {'p50': percentile(us, 0.5), 'p99': percentile(us, 0.99),
            'p999': percentile(us, 0.999), 'max': max(us), 'calls': len(us)}


def _clock_overhead_ns(n=20000):
    clock = time.perf_counter_ns
    samples = []
    for _ in range(n):
        t0 = clock()
        samples.append(clock() - t0)
    return percentile(samples, 0.5)


# -- calibration --------------------------------------------------------------------------

def _float_loop(n):
    x = 1.0
    t0 = time.perf_counter_ns()
    for _ in range(n):
        x = x * 0.999 + 1.0
    return (time.perf_counter_ns() - t0) / n


def calibration_samples(reps, n=200_000):
    """ns per iteration of `x = x*0.999 + 1.0` (locals), one sample per repetition."""
    _float_loop(n // 4)  # warm-up
    return [_float_loop(n) for _ in range(reps)]


# -- realistic inputs ---------------------------------------------------------------------

class Recording:
    """A closed-loop run at Ts: what the controller read and the torque it sent, per step."""

    def __init__(self, duration_s, ts_s=100e-6):
        self.ts_s = ts_s
        self.params = controller_params(ts_s)
        self.plant_params = PlantParams()
        self.scenario = scenario()
        move = PeriodicMove()
        run = simulate(self.params, self.plant_params, self.scenario, move, duration_s, 1)
        # The controller read the encoders: quantise exactly as Actuator.motor_counts does.
        pp = self.plant_params
        per_rad_m, per_rad_l = pp.counts_per_rev_m / TWO_PI, pp.counts_per_rev_l / TWO_PI
        rad_m, rad_l = TWO_PI / pp.counts_per_rev_m, TWO_PI / pp.counts_per_rev_l
        floor = math.floor
        self.inputs = []
        for t, th_m, th_l in zip(run['t_s'].tolist(), run['theta_m_rad'].tolist(),
                                 run['theta_l_rad'].tolist()):
            p, v, a = move.sample(t)
            self.inputs.append((floor(th_m * per_rad_m) * rad_m, floor(th_l * per_rad_l) * rad_l,
                                p, v, a))
        self.torques = run['tau_m_nm'].tolist()
        rest = Actuator(pp, self.scenario, ts_s)
        self._rest = (rest.motor_counts() * rad_m, rest.load_counts() * rad_l)
        self.peak_contact_nm = float(run['tau_contact_nm'].max()) if len(run['t_s']) else 0.0
        limit = self.params.tau_m_max_nm
        self.saturated_fraction = (sum(1 for x in self.torques if abs(x) >= limit)
                                   / max(1, len(self.torques)))

    def fresh_controller(self):
        """A controller primed as `simulate` primes it (at the plant's resting angles)."""
        ctrl = JointController(self.params)
        ctrl.reset(*self._rest)
        return ctrl

    def fresh_plant(self):
        return Actuator(self.plant_params, self.scenario, self.ts_s)

    def replay_matches(self):
        """True when replaying the inputs reproduces the recorded torques bit for bit."""
        ctrl = self.fresh_controller()
        step = ctrl.step
        return all(step(*x) == tau for x, tau in zip(self.inputs, self.torques))


# -- controller and plant steps -----------------------------------------------------------

def _blocks(call_rows, rows, passes, fresh, block=BLOCK):
    """Time `call_rows(obj, chunk)` over `rows` in blocks.

    :returns: (wall µs per call, CPU µs per call) of every block. The thread's CPU time
        leaves out what the hypervisor stole and other processes' turns: shown beside the
        wall figure, it tells a slow machine from a loaded one.
    """
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    chunks = [rows[i:i + block] for i in range(0, len(rows) - block + 1, block)]
    wall, used = [], []
    for _ in range(passes):
        obj = fresh()
        for chunk in chunks:
            c0 = cpu()
            t0 = clock()
            call_rows(obj, chunk)
            t1 = clock()
            c1 = cpu()
            wall.append((t1 - t0) / (1000.0 * len(chunk)))
            used.append((c1 - c0) / (1000.0 * len(chunk)))
    return wall, used


def _run_steps(ctrl, chunk):
    step = ctrl.step
    for tm, tl, p, v, a in chunk:
        step(tm, tl, p, v, a)


def _run_plant(plant, chunk):
    step = plant.step
    for tau in chunk:
        step(tau)


def _empty_rows(_, chunk):
    for tm, tl, p, v, a in chunk:
        pass


def step_figures(rec, passes):
    """Controller step: block figures, per-call distribution, loop overhead."""
    _blocks(_run_steps, rec.inputs, 1, rec.fresh_controller)  # warm-up
    blocks, cpu = _blocks(_run_steps, rec.inputs, passes, rec.fresh_controller)
    overhead_us = percentile(_blocks(_empty_rows, rec.inputs, 1, lambda: None)[0], 0.5)
    clock = time.perf_counter_ns
    ctrl = rec.fresh_controller()
    step = ctrl.step
    samples = []
    for tm, tl, p, v, a in rec.inputs:
        t0 = clock()
        step(tm, tl, p, v, a)
        samples.append(clock() - t0)
    return {'step_us': spread(blocks), 'blocks': len(blocks), 'cpu_us': spread(cpu),
            'per_call_us': per_call(samples, _clock_overhead_ns()),
            'loop_overhead_us': overhead_us}


def plant_figures(rec, passes):
    """Actuator.step (one control period, its sub-steps): as :func:`step_figures`."""
    _blocks(_run_plant, rec.torques, 1, rec.fresh_plant)
    blocks, cpu = _blocks(_run_plant, rec.torques, passes, rec.fresh_plant)
    clock = time.perf_counter_ns
    plant = rec.fresh_plant()
    step = plant.step
    samples = []
    for tau in rec.torques:
        t0 = clock()
        step(tau)
        samples.append(clock() - t0)
    return {'plant_step_us': spread(blocks), 'blocks': len(blocks), 'cpu_us': spread(cpu),
            'per_call_us': per_call(samples, _clock_overhead_ns()),
            'substeps': rec.plant_params.substeps}


def _top(profile, calls, n=10):
    """The functions with the most own time, per profiled call of the measured thing."""
    rows = []
    for (path, line, name), (_, nc, tt, ct, _) in pstats.Stats(profile).stats.items():
        if os.path.basename(path) == 'bench_core.py' or '_lsprof' in name:
            continue  # the benchmark's own driver loop and the profiler itself
        rows.append((tt, ct, nc, f'{os.path.basename(path)}:{line}({name})' if line else name))
    rows.sort(reverse=True)
    total = sum(r[0] for r in rows) or 1e-30
    by_cum = sorted(rows, key=lambda r: r[1], reverse=True)
    return {'profiled_us_per_call': 1e6 * total / calls, 'calls_profiled': calls,
            'top': [{'function': fn, 'ncalls_per_call': nc / calls,
                     'tottime_pct': 100.0 * tt / total,
                     'tottime_us_per_call': 1e6 * tt / calls,
                     'cumtime_us_per_call': 1e6 * ct / calls}
                    for tt, ct, nc, fn in rows[:n]],
            'top_cumulative': [{'function': fn, 'ncalls_per_call': nc / calls,
                                'cumtime_pct': 100.0 * ct / total}
                               for _, ct, nc, fn in by_cum[:n]]}


def _profiler():
    """cProfile on the thread's CPU time, so that hypervisor stalls do not land on
    whichever function happened to run."""
    return cProfile.Profile(time.thread_time_ns, 1e-9)


def profiles(rec, max_steps=20000):
    """cProfile of the controller step and of the plant step (times are profiler-inflated:
    read them as shares, not as costs)."""
    inputs = rec.inputs[:max_steps]
    ctrl = rec.fresh_controller()
    prof = _profiler()
    prof.enable()
    _run_steps(ctrl, inputs)
    prof.disable()
    out = {'controller_step': _top(prof, len(inputs))}
    torques = rec.torques[:max(1, max_steps // 4)]
    plant = rec.fresh_plant()
    prof = _profiler()
    prof.enable()
    _run_plant(plant, torques)
    prof.disable()
    out['plant_step'] = _top(prof, len(torques))
    rig = ServedLoop()
    try:
        rig.run(200)
        cycles = max(1, max_steps // 10)
        prof = _profiler()
        prof.enable()
        rig.run(cycles)
        prof.disable()
        out['lockstep_cycle'] = _top(prof, cycles, n=12)
    finally:
        rig.close()
    return out


# -- closed-loop simulation ---------------------------------------------------------------

def sim_figures(duration_s, runs, decimate=10):
    """Real-time factor of `simulate` (controller + plant at 100 µs), one per run."""
    params, pp, sc, move = controller_params(), PlantParams(), scenario(), PeriodicMove()
    simulate(params, pp, sc, move, min(duration_s, 0.05), decimate)  # warm-up
    rtf, rtf_cpu = [], []
    for _ in range(runs):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        simulate(params, pp, sc, move, duration_s, decimate)
        rtf.append(duration_s / (time.perf_counter() - t0))
        rtf_cpu.append(duration_s / max(1e-9, time.thread_time() - c0))
    return {'sim_rtf': spread(rtf, rate=True), 'cpu_rtf': spread(rtf_cpu, rate=True),
            'runs': runs, 'sim_s_per_run': duration_s,
            'decimate': decimate}


# -- lockstep over python-can's virtual bus -----------------------------------------------

class _Offset:
    """The periodic move, started at loop time t0."""

    def __init__(self, t0_s):
        self._t0 = t0_s
        self._move = PeriodicMove()

    def sample(self, t_s):
        return self._move.sample(t_s - self._t0)


class ServedLoop:
    """The controller's ControlLoop and a VirtualDrive on one `virtual` bus, the drive
    answering each frame in the loop's thread (`DriveLink(on_sent=...)`), as the
    in-process rig runs them: one thread, no hand-off.

    :param period_s: control period, s
    :param mode: the loop's mode (`free_run` for lockstep, `timer` for deadlines)
    :param publish: the loop's publish callback (None: nothing published)
    :param inline_drive: the drive answers in the loop's thread (False: whoever uses the
        rig serves `drive` from elsewhere)
    """

    def __init__(self, period_s=100e-6, mode='free_run', publish=None, node_id=1,
                 inline_drive=True):
        from tsic_ros.hal.can_config import CanConfig
        from tsic_ros.hal.device import DeviceEndpoint
        from tsic_ros.hal.encoder import Encoder
        from tsic_ros.hal.transport import CanTransport
        from tsic_ros.hal.virtual_drive import DriveConfig, VirtualDrive
        from tsic_ros.runtime.control_loop import ControlLoop, Follow, LoopConfig
        from tsic_ros.runtime.sections import JointParameters

        channel = f'tsic_bench_{os.getpid()}_{time.monotonic_ns()}'
        self.config = config = LoopConfig(mode=mode, rate_hz=1.0 / period_s)
        self._transports = [CanTransport('virtual', channel), CanTransport('virtual', channel)]
        pp = PlantParams()
        self.drive = VirtualDrive(DeviceEndpoint(self._transports[1], node_id),
                                  Actuator(pp, scenario(), period_s), DriveConfig())
        params = controller_params(period_s)
        # The node's wiring of the link (sections.JointParameters), the heartbeat aside.
        self.link = JointParameters(control=params, loop=config,
                                    can=CanConfig(channel=channel, node_id=node_id)).drive_link(
            self._transports[0], supervise_heartbeat=False,
            on_sent=self.drive.serve_pending if inline_drive else None)
        self.loop = ControlLoop(self.link, JointController(params),
                                Encoder(pp.counts_per_rev_m), Encoder(pp.counts_per_rev_l),
                                config, publish, 0.0)
        self.loop.submit(Follow(lambda t_now, current: _Offset(t_now)))
        self.k = 0

    def run(self, cycles):
        """Run `cycles` cycles back to back (loop time continues from the last run)."""
        run_cycle, k = self.loop.run_cycle, self.k
        for _ in range(cycles):
            run_cycle(k)
            k += 1
        self.k = k

    def close(self):
        for transport in self._transports:
            transport.close()


def lockstep_figures(cycles, block=BLOCK):
    rig = ServedLoop()
    try:
        rig.run(min(500, cycles))  # warm-up
        clock, cpu = time.perf_counter_ns, time.thread_time_ns
        rates, cpu_rates = [], []
        for _ in range(max(1, cycles // block)):
            c0 = cpu()
            t0 = clock()
            rig.run(block)
            t1 = clock()
            c1 = cpu()
            rates.append(block * 1e9 / (t1 - t0))
            cpu_rates.append(block * 1e9 / max(1, c1 - c0))
        info = {'lockstep_hz': spread(rates, rate=True), 'blocks': len(rates),
                'cpu_hz': spread(cpu_rates, rate=True),
                'cycles': rig.k, 'missed_feedback': rig.loop.stats.missed_feedback,
                'drive_state': getattr(rig.drive.state, 'name', str(rig.drive.state)),
                'controller_fault': rig.loop.faulted,
                'link_counters': rig.link.counters.as_dict()}
    finally:
        rig.close()
    return info


def collect_garbage():
    """Between sections: start each from a clean heap (not inside a measurement)."""
    gc.collect()
