#!/usr/bin/env python3
"""A flexlink driver in Python, on the iceoryx2 0.10 bindings from PyPI.

It keeps every duty of docs/protocol.md (v4) by itself — the payloads as
ctypes structures with type_name(), the services with the contract's QoS,
the dead-node clean-up and the single-instance check, lockstep and
real-time pacing, the watchdog (< 10 ms) with its cumulative trip count,
the status flags, and safe outputs on SIGINT/SIGTERM — around fake
hardware: a rigid joint that a torque drives onto a damped spring surface.
Replace FakeBench by your amplifiers, drive and sensors.

    python3 fake_driver.py --prefix demo --lockstep &
    flexlinkd --prefix demo --lockstep --duration 3

See README.md beside this file. SI units throughout.
"""

import argparse
import ctypes
import os
import secrets
import signal
import stat
import sys
import time

import iceoryx2 as iox2

# ---------------------------------------------------------------- the wire

MAX_CHANNELS = 8
PROTOCOL_VERSION = 4
MAX_WATCHDOG_TIMEOUT_S = 0.010  # exclusive: the protocol's bound

# Measurement.status (§5)
ACTUATORS_ENABLED = 1 << 0
WATCHDOG_TRIPPED = 1 << 1
SIMULATED = 1 << 2
TRUTH_VALID = 1 << 3
LOCKSTEP = 1 << 4
FINISHED = 1 << 5
READBACK_VALID = 1 << 6  # v4: readback_* hold what the drive/amplifiers report applying


class PlantTruth(ctypes.Structure):
    """Simulator ground truth (§3); a hardware driver leaves it all zero."""

    _fields_ = [
        ("tip_y", ctypes.c_double),
        ("tip_y_dot", ctypes.c_double),
        ("surface_y", ctypes.c_double),
        ("contact_force", ctypes.c_double),
        ("energy", ctypes.c_double),
        ("piezo_energy_removed", ctypes.c_double),
        ("applied_torque", ctypes.c_double),
        ("applied_v_pa", ctypes.c_double * MAX_CHANNELS),
        ("contact_onsets", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("last_onset_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "flexlink/plant-truth/v4"


class Measurement(ctypes.Structure):
    """Plant -> controller, one per control period (§3): 336 bytes, align 8."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("command_seq", ctypes.c_uint64),
        ("theta", ctypes.c_double),
        ("theta_dot", ctypes.c_double),
        ("force", ctypes.c_double),
        ("v_ps", ctypes.c_double * MAX_CHANNELS),
        ("channels", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("watchdog_trips", ctypes.c_uint64),
        ("truth", PlantTruth),
        # v4: what the drive and the amplifiers report applying (READBACK_VALID)
        ("readback_torque", ctypes.c_double),
        ("readback_v_pa", ctypes.c_double * MAX_CHANNELS),
    ]

    @staticmethod
    def type_name() -> str:
        return "flexlink/measurement/v4"


class Command(ctypes.Structure):
    """Controller -> plant, one per control cycle (§3): 112 bytes, align 8."""

    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("measurement_seq", ctypes.c_uint64),
        ("torque", ctypes.c_double),
        ("v_pa", ctypes.c_double * MAX_CHANNELS),
        ("channels", ctypes.c_uint32),
        ("enable", ctypes.c_uint32),
        ("mode", ctypes.c_uint32),
        ("faults", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "flexlink/command/v4"


# iceoryx2 matches type name, size and alignment: a drift here is a protocol bug.
assert ctypes.sizeof(PlantTruth) == 136 and ctypes.alignment(PlantTruth) == 8
assert ctypes.sizeof(Measurement) == 336 and ctypes.alignment(Measurement) == 8
assert ctypes.sizeof(Command) == 112 and ctypes.alignment(Command) == 8

# ---------------------------------------------------------- fake hardware

INERTIA = 0.185  # joint + link + tip, J [kg m^2]
DAMPING = 0.1  # joint damping B [N m s/rad]
LEVER = 0.5  # joint axis to tip, r_h + L [m]
SURFACE = 0.05  # surface position as tip displacement [m]
STIFFNESS = 2000.0  # fake surface stiffness [N/m]
SURFACE_DAMPING = 50.0  # fake surface damping [N s/m]
TORQUE_LIMIT = 5.0  # the drive's limit [N m]
VOLTAGE_LIMIT = 200.0  # the amplifiers' limit [V]


class FakeBench:
    """A rigid joint on a damped spring surface. Replace with real I/O."""

    def __init__(self, channels: int):
        self.channels = channels
        self.theta = 0.0
        self.theta_dot = 0.0
        self.torque = 0.0
        self.v_pa = [0.0] * MAX_CHANNELS

    def force(self) -> float:
        y = LEVER * self.theta
        if y <= SURFACE:
            return 0.0
        return max(0.0, STIFFNESS * (y - SURFACE) + SURFACE_DAMPING * LEVER * self.theta_dot)

    def apply(self, cmd: Command) -> None:
        self.torque = max(-TORQUE_LIMIT, min(TORQUE_LIMIT, cmd.torque))
        n = min(cmd.channels, self.channels)
        self.v_pa = [
            max(-VOLTAGE_LIMIT, min(VOLTAGE_LIMIT, cmd.v_pa[i])) if i < n else 0.0
            for i in range(MAX_CHANNELS)
        ]

    def safe_state(self) -> None:
        self.torque = 0.0
        self.v_pa = [0.0] * MAX_CHANNELS

    def read(self, periods: int, period_s: float, m: Measurement) -> None:
        # Real hardware moves on its own; the fake one is integrated over
        # the periods since the last read (semi-implicit Euler).
        for _ in range(periods):
            accel = (self.torque - DAMPING * self.theta_dot - LEVER * self.force()) / INERTIA
            self.theta_dot += accel * period_s
            self.theta += self.theta_dot * period_s
        m.theta = self.theta
        m.theta_dot = self.theta_dot
        m.force = self.force()
        for i in range(self.channels):
            m.v_ps[i] = 1e-3 * m.force  # a sensor plate that sees a little bending
        # What the drive and the amplifiers report applying (here what the fake
        # bench applies; on hardware the drive's current and the amplifiers'
        # monitor outputs, never the command).
        m.readback_torque = self.torque
        for i in range(self.channels):
            m.readback_v_pa[i] = self.v_pa[i]
        m.status = SIMULATED | READBACK_VALID  # fake, no ground truth, a readback


# ---------------------------------------------- the iceoryx2 domain (§1)


def private_config_file() -> str:
    """The config every flexlink process of this user loads by default
    (flexlink-protocol's domain.rs; `flexlink ipc-config` prints it)."""
    uid = os.geteuid()

    def fits(path: str) -> bool:
        try:
            st = os.lstat(path)
        except OSError:
            return False
        return stat.S_ISDIR(st.st_mode) and st.st_uid == uid and st.st_mode & 0o022 == 0

    xdg = os.environ.get("XDG_RUNTIME_DIR", "")
    if xdg.startswith("/") and fits(xdg):
        directory = os.path.join(xdg, "flexlink")
    elif fits("/run/flexlink"):
        directory = "/run/flexlink"
    else:
        tmp = os.environ.get("TMPDIR", "/tmp") or "/tmp"
        directory = os.path.join(tmp, f"flexlink-{uid}")
    try:
        os.mkdir(directory, 0o700)
    except FileExistsError:
        pass
    if not fits(directory):
        sys.exit(f"fake_driver: error: {directory}: expected a directory of uid {uid} "
                 "that group and others cannot write; pass --iceoryx-config")
    path = os.path.join(directory, "iceoryx2.toml")
    if not os.path.exists(path):
        token = secrets.token_hex(8)
        tmp = os.path.join(directory, f".iceoryx2.toml.{os.getpid()}.{token}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(
                f"# The private iceoryx2 domain of uid {uid}, written by flexlink on first use.\n"
                "[global]\n"
                f'root-path = "{os.path.join(directory, "iceoryx2")}/"\n'
                f'prefix = "flexlink_{token}_"\n'
            )
        try:
            os.link(tmp, path)  # never replaces: a racing process may have won
        except FileExistsError:
            pass
        os.unlink(tmp)
    return path


def private_prefix(path: str) -> str:
    """The file prefix of the private domain, from its config file."""
    try:
        import tomllib  # Python >= 3.11

        with open(path, "rb") as f:
            return tomllib.load(f)["global"]["prefix"]
    except (ImportError, OSError, KeyError, ValueError):
        return ""


def harden(prefix: str) -> None:
    """Makes the domain's global management segment owner-only (iceoryx2
    creates it world-writable), as flexlink's own processes do."""
    if not prefix:
        return
    for name in os.listdir("/dev/shm"):
        path = os.path.join("/dev/shm", name)
        if name.startswith(prefix) and name.endswith("global_mgmt"):
            try:
                if os.lstat(path).st_uid == os.geteuid():
                    os.chmod(path, 0o600)
            except OSError:
                pass


# ------------------------------------------------------------- the driver


class Refused(Exception):
    """Another live driver holds the measurement publisher."""


class Driver:
    def __init__(self, args):
        self.args = args
        explicit = args.iceoryx_config or os.environ.get("FLEXLINK_ICEORYX_CONFIG")
        self.config_path = explicit or private_config_file()
        # The global config too: iceoryx2 0.10 cleans a dead node whose
        # details are gone with the global config, not with the one it was
        # listed under (flexlink-protocol's domain::load says more).
        config = iox2.config.setup_global_config_from_file(iox2.FilePath.new(self.config_path))
        # §1: remove the resources of dead nodes (a driver killed with -9).
        # Another process may be cleaning the same node at the same time,
        # or have just finished: that is not an error of this driver.
        try:
            nodes = iox2.Node.list(iox2.ServiceType.Ipc, config)
        except iox2.NodeListFailure as e:
            print(f"fake_driver: cannot list iceoryx2 nodes to clean dead ones: {e}",
                  file=sys.stderr)
            nodes = []
        for state in nodes:
            if isinstance(state, iox2.NodeState.Dead):
                try:
                    state[0].try_remove_stale_resources()
                except iox2.NodeCleanupFailure as e:
                    print(f"fake_driver: a dead iceoryx2 node was not cleaned: {e}",
                          file=sys.stderr)
        self.node = (
            iox2.NodeBuilder.new()
            .config(config)
            .name(iox2.NodeName.new("python-driver"))
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        if not explicit:
            harden(private_prefix(self.config_path))
        p = args.prefix

        def open_service(suffix, payload):
            return (
                self.node.service_builder(iox2.ServiceName.new(f"{p}/{suffix}"))
                .publish_subscribe(payload)
                .max_publishers(1)
                .max_subscribers(8)
                .subscriber_max_buffer_size(2)
                .history_size(0)
                .enable_safe_overflow(True)
                .open_or_create()
            )

        self.measurement_service = open_service("measurement", Measurement)
        self.command_service = open_service("command", Command)
        # §10.2: the command subscriber first, then the one measurement publisher.
        self.commands = self.command_service.subscriber_builder().buffer_size(2).create()
        if self.measurement_service.dynamic_config.number_of_publishers > 0:
            raise Refused(p)
        self.measurements = (
            self.measurement_service.publisher_builder()
            .max_loaned_samples(1)
            .backpressure_strategy(iox2.BackpressureStrategy.DiscardData)
            .create()
        )
        if self.measurement_service.dynamic_config.number_of_publishers > 1:
            raise Refused(p)
        self.period_ns = round(1e9 / args.rate)
        self.timeout_ns = round(args.watchdog_timeout * 1e9)
        self.bench = FakeBench(args.channels)
        self.stop = False
        self.seq = 0
        self.last_stamp = 0
        self.command_seq = 0  # the last command applied
        self.last_received = None  # its seq, to tell a new one
        self.outputs_on = False
        self.fed_ns = None  # the watchdog, armed by the first command
        self.tripped = False
        self.trips = 0

    def controller_connected(self) -> bool:
        return self.command_service.dynamic_config.number_of_publishers > 0

    def newest_command(self):
        newest = None
        for _ in range(16):
            sample = self.commands.receive()
            if sample is None:
                break
            newest = Command.from_buffer_copy(sample.payload().contents)
        return newest

    def safe(self) -> None:
        self.outputs_on = False
        self.bench.safe_state()

    def command(self, cmd: Command, now_ns: int) -> None:
        if cmd.seq == self.last_received:
            return  # not new
        self.last_received = cmd.seq
        self.command_seq = cmd.seq
        self.fed_ns = now_ns
        self.tripped = False
        if cmd.enable == 1:
            self.outputs_on = True
            self.bench.apply(cmd)
        else:
            self.safe()  # §6: enable != 1 is the safe state

    def check_watchdog(self, now_ns: int) -> None:
        if self.fed_ns is not None and not self.tripped and now_ns - self.fed_ns >= self.timeout_ns:
            self.tripped = True
            self.trips += 1
            self.safe()

    def publish(self, periods: int, stamp_ns: int) -> None:
        m = Measurement()
        self.bench.read(periods, self.period_ns * 1e-9, m)
        self.seq += 1
        m.seq = self.seq
        m.stamp_ns = stamp_ns if self.seq == 1 else max(stamp_ns, self.last_stamp + 1)
        self.last_stamp = m.stamp_ns
        m.command_seq = self.command_seq
        m.channels = self.bench.channels
        status = m.status & (SIMULATED | TRUTH_VALID | FINISHED | READBACK_VALID)
        if self.outputs_on:
            status |= ACTUATORS_ENABLED
        if self.tripped:
            status |= WATCHDOG_TRIPPED
        if self.args.lockstep:
            status |= LOCKSTEP
        m.status = status
        m.watchdog_trips = self.trips
        self.measurements.send_copy(m)

    def run_lockstep(self) -> None:
        while not self.controller_connected() and not self.stop:
            time.sleep(0.001)
        if self.stop:
            return
        self.publish(0, 0)  # seq 1 at plant time 0, once a controller listens
        while not self.stop:
            cmd = self.newest_command()
            if cmd is None or cmd.seq == self.last_received:
                time.sleep(0.00002)
                continue
            self.command(cmd, time.monotonic_ns())
            self.publish(1, (self.seq) * self.period_ns)
        self.safe()
        self.publish(1, self.seq * self.period_ns)

    def run_realtime(self) -> None:
        period = self.period_ns
        origin = time.monotonic_ns()
        self.publish(0, origin)
        done = 0
        while not self.stop:
            deadline = origin + (done + 1) * period
            # Sleep to the deadline, or to the watchdog's expiry if it comes first.
            while True:
                expiry = None
                if self.fed_ns is not None and not self.tripped:
                    expiry = self.fed_ns + self.timeout_ns
                wake = expiry if expiry is not None and expiry < deadline else deadline
                delay = wake - time.monotonic_ns()
                if delay > 0:
                    time.sleep(delay * 1e-9)
                if wake >= deadline:
                    break
                self.check_watchdog(time.monotonic_ns())
            now = time.monotonic_ns()
            due = max(1, (now - origin) // period - done)
            cmd = self.newest_command()
            if cmd is not None:
                self.command(cmd, now)
            else:
                self.check_watchdog(now)
            done += due
            self.publish(due, origin + done * period)
        self.safe()
        self.publish(1, origin + (done + 1) * period)


def main() -> int:
    ap = argparse.ArgumentParser(description="A flexlink driver on fake hardware (Python).")
    ap.add_argument("--prefix", default="flexlink", help="the controller's ipc.prefix")
    pacing = ap.add_mutually_exclusive_group()
    pacing.add_argument("--lockstep", action="store_true", help="one period per command")
    pacing.add_argument("--realtime", action="store_true", help="wall-clock paced (default)")
    ap.add_argument("--rate", type=float, default=10000.0, help="control.rate_hz [Hz]")
    ap.add_argument("--channels", type=int, default=4, help="piezo channels (0..8)")
    ap.add_argument("--watchdog-timeout", type=float, default=0.005, help="[s], < 0.01")
    ap.add_argument("--iceoryx-config", help="an iceoryx2 config file (as flexlinkd's)")
    ap.add_argument("--priority", type=int, default=79,
                    help="SCHED_FIFO priority in real time, one below flexlinkd's (0: none)")
    args = ap.parse_args()
    if not 100.0 <= args.rate <= 20000.0:
        print(f"fake_driver: error: --rate {args.rate}: expected 100 to 20000 Hz", file=sys.stderr)
        return 2
    if not 0.0 < args.watchdog_timeout < MAX_WATCHDOG_TIMEOUT_S:
        print(f"fake_driver: error: --watchdog-timeout {args.watchdog_timeout}: "
              f"expected more than 0 and less than {MAX_WATCHDOG_TIMEOUT_S} s", file=sys.stderr)
        return 2
    if not 0 <= args.channels <= MAX_CHANNELS:
        print(f"fake_driver: error: --channels {args.channels}: expected 0..8", file=sys.stderr)
        return 2
    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    try:
        driver = Driver(args)
    except Refused as p:
        print(f"fake_driver: error: another live driver already publishes on {p}/measurement; "
              "only one may run per prefix", file=sys.stderr)
        return 1

    def on_signal(_sig, _frame):
        driver.stop = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(f"fake_driver: prefix {args.prefix!r}, {'lockstep' if args.lockstep else 'realtime'} "
          f"at {args.rate} Hz, {args.channels} channels, iceoryx2 config {driver.config_path}",
          file=sys.stderr, flush=True)
    if args.lockstep:
        driver.run_lockstep()
    else:
        if args.priority > 0:
            # A real amplifier keeps its own hard clock; a driver process gets
            # as close as the machine allows. A refusal is a warning.
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
            except OSError as e:
                print(f"fake_driver: warning: SCHED_FIFO {args.priority} refused ({e}); "
                      "running as a normal thread", file=sys.stderr)
        driver.run_realtime()
    print(f"fake_driver: stopped, outputs safe; {driver.seq} samples, {driver.trips} watchdog trips",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
