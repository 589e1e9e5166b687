"""Experiment runner: start the rig's node processes, watch them, stop them, name any fault.

The runner itself stays off the ROS graph (no DDS participant of its own): it supervises
four processes started with :func:`rcrid_nodes.ros_env.ros_environment`.  Every node sends
an ``RCRID_STATUS {json}`` line about twice a second over a pipe of its own
(:mod:`rcrid_nodes.runner_link`, rawio.Heartbeat; the node's console, its ROS log lines,
goes to ``<node>.log`` in the run's log folder, as do ROS's log files): the
lockstep nodes their sample index and the topic they wait on, the recorder its counts and
last index per topic.  A node whose lines stop (hung, SIGSTOP) is named at once; when all
are alive but nothing moves, the runner names the node the loop waits for:

================================================  ==========================
heartbeats                                        the node that owes
================================================  ==========================
controller waits on /excitation/block             excitation_node
plant waits on /stage/u                           controller_node
controller waits on /stage/y                      plant_node
================================================  ==========================

Progress is counted in samples from the recorder's status: it records the two block
topics (``/stage/block``, ``/excitation/block``), each block counting its samples.

Start order (docs/design.md, "Lockstep protocol"): recorder, wait for its ``RCRID_READY``
line, then controller and excitation, then the plant.  The run is complete when plant,
controller and excitation exited 0 after reporting their run complete (``RCRID_DONE``; a
node stopped by SIGINT / SIGTERM exits 0 without it) and the recorder holds N samples on
every sample topic;
then the recorder gets SIGINT and finalises the bag.  Any other exit, a stall longer than
``stall_timeout`` or an index fault seen by the recorder fails the run with a message that
names the node; the remaining processes are stopped (SIGINT, then SIGTERM, then SIGKILL).
"""

from __future__ import annotations

import ctypes
import json
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from rcrid_nodes.errors import ParameterError
from rcrid_nodes.ros_env import ros_environment
from rcrid_nodes.runner_link import (  # noqa: F401 - NODE_MODULES, RUN_ID_ENV re-exported
    DONE_MARK,
    NODE_MODULES,
    READY_MARK,
    RUN_ID_ENV,
    STATUS_FD_ENV,
    STATUS_MARK,
)
from rcrid_nodes.topics import BLOCKS

#: Nodes in the lockstep loop; each exits 0 by itself after the last sample.
LOCKSTEP_NODES: tuple[str, ...] = ("controller_node", "excitation_node", "plant_node")
#: The recorded topics whose sample counts measure the run's progress (the two blocks).
_SAMPLE_TOPICS = tuple(t.name for t in BLOCKS)
#: Default ``min_subscribers`` of the publishing nodes (the rig's own subscribers): plant
#: on /stage/y (controller), controller on /stage/block (recorder, excitation), excitation
#: on /excitation/block (controller, recorder).
_MIN_SUBSCRIBERS = {"plant_node": 1, "controller_node": 2, "excitation_node": 2}
#: The nodes a listener of the block topics (e.g. a live identification node) subscribes
#: to: ``extra_subscribers`` is added to their ``min_subscribers``.
BLOCK_PUBLISHERS: tuple[str, ...] = ("controller_node", "excitation_node")
#: Bag names the runner refuses: ``logs`` is the node-log folder next to the bags.
RESERVED_BAG_NAMES = frozenset({"logs"})
#: A gap longer than this between two polls of the runner's 0.1 s loop means the runner
#: (with its nodes: Ctrl-Z stops the whole process group) was stopped: not a stall.
SUSPEND_GAP = 1.0

class ExperimentError(ParameterError):
    """The experiment could not be run (a file, a name or a setting of the run is invalid).

    The message names the file or setting and the cause. A run that starts but fails is
    not an exception: :class:`ExperimentRun` ``ok`` is False and ``error`` names the node.
    """


def config_path(name: str) -> Path:
    """Path of a file in the ``rcrid_nodes`` config directory (install share or source).

    Raises
    ------
    FileNotFoundError
        If neither the ament share directory nor the source tree has it.
    """
    candidates = [Path(__file__).resolve().parents[1] / "config" / name]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.insert(0, Path(get_package_share_directory("rcrid_nodes")) / "config" / name)
    except Exception:  # noqa: BLE001 - no ament index (plain venv): use the source tree
        pass
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(f"config file {name!r} not found in {[str(c) for c in candidates]}")


def check_params_file(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """Read a ROS 2 params file for the rig and check its structure.

    Node-level checks (types, ranges, unknown parameters) are done by each node when it
    starts; this catches what would otherwise be silently ignored: unknown node names and
    entries without ``ros__parameters``, and what rcl would refuse in every node: YAML
    anchors, aliases and merge keys (refused here, named with line and column). The file is read with
    :func:`rcrid_nodes.config_io.load_yaml_file` (size and nesting limits; ``2.0e-9`` is a
    float, as rcl reads it).

    Raises
    ------
    ExperimentError
        Naming the file and the offending key (or line and column).
    """
    from rcrid_nodes import schema
    from rcrid_nodes.config_io import load_yaml_file

    p = Path(path)
    data = load_yaml_file(p, ExperimentError, "params file", syntax_label="",
                          allow_aliases=False)
    schema.mapping(data, f"params file {p}: node names", ExperimentError, {*NODE_MODULES, "/**"})
    for node, body in data.items():
        where = f"params file {p}: {node}"
        schema.mapping(body, where, ExperimentError, {"ros__parameters"}, {"ros__parameters"})
        schema.mapping(body["ros__parameters"], f"{where}.ros__parameters", ExperimentError,
                       body["ros__parameters"] if isinstance(body["ros__parameters"], dict) else ())
    return data


@dataclass
class Progress:
    """What the runner knows about a run, passed to the progress callback ~1 Hz.

    ``done`` is the plant's own sample index (lockstep progress), ``rtf`` the real-time
    factor since y[0], ``pids`` the node processes by node name.
    """

    done: int
    total: int | None
    elapsed: float
    rtf: float
    pids: dict[str, int]
    phase: str


@dataclass
class ExperimentRun:
    """Outcome of :func:`run_experiment`."""

    bag_dir: Path
    ok: bool
    error: str
    total_samples: int
    samples_done: int
    wall_time: float  # lockstep time of ``timed_samples`` samples [s]
    exit_codes: dict[str, int | None]
    log_dir: Path
    final_status: dict[str, Any] = field(default_factory=dict)
    timed_samples: int = 0  # samples 1..N-1 on success (u[0] waits for start-up)
    run_id: str = ""  # unique per run: the log folder is logs/<bag name>-<run id>
    bag_created: bool = False  # this run's recorder created bag_dir (else it is not ours)
    sample_time: float = 0.0  # the plan's Ts [s]

    @property
    def rtf(self) -> float:
        """Lockstep real-time factor: samples per second * Ts (start-up excluded)."""
        n = self.timed_samples or self.samples_done
        return n / self.wall_time * self.sample_time if self.wall_time > 0 else 0.0


def _die_with_parent() -> None:  # runs in the child before exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class NodeProcess:
    """One node process; its lines on the runner link are its heartbeat and position.

    The node's stdout and stderr (its ROS log lines) go to ``log_path``; the
    :mod:`rcrid_nodes.runner_link` lines come through a pipe of their own.
    """

    def __init__(self, name: str, cmd: list[str], env: dict[str, str], log_path: Path) -> None:
        self.name = name
        self.log_path = log_path
        self._log: IO[str] = open(log_path, "w")  # noqa: SIM115 - closed in close()
        self.ready = threading.Event()
        self.status: dict[str, Any] | None = None
        self.status_time = 0.0
        self.done = False  # the node reported its run complete (DONE_MARK)
        self._lock = threading.Lock()
        read_fd, write_fd = os.pipe()
        try:
            self.proc = subprocess.Popen(
                cmd, env={**env, STATUS_FD_ENV: str(write_fd)}, stdout=self._log,
                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, pass_fds=(write_fd,),
                preexec_fn=_die_with_parent,  # noqa: PLW1509
            )
        except BaseException:
            os.close(read_fd)
            raise
        finally:
            os.close(write_fd)  # the node holds it now; EOF on ours when it exits
        self._link = os.fdopen(read_fd, "r", encoding="utf-8")
        self.started = time.monotonic()
        self._reader = threading.Thread(target=self._read_link, daemon=True)
        self._reader.start()

    def _read_link(self) -> None:
        with self._link:
            for line in self._link:
                word, _, rest = line.partition(" ")
                try:
                    st = json.loads(rest)
                except json.JSONDecodeError:
                    continue
                with self._lock:
                    if word == DONE_MARK:
                        self.done = True
                        continue
                    self.status, self.status_time = st, time.monotonic()
                if word == READY_MARK:
                    self.ready.set()

    def finished(self) -> bool:
        """True when the node reported its run complete (waits for its last line)."""
        if not self.done and self.proc.poll() is not None:
            self._reader.join(2.0)  # the line precedes the pipe's end of file
        return self.done

    def latest(self) -> tuple[dict[str, Any] | None, float]:
        """Last status and the monotonic time it arrived."""
        with self._lock:
            return self.status, self.status_time

    def poll(self) -> int | None:
        """Exit status or None while running."""
        return self.proc.poll()

    def last_error(self) -> str:
        """The last ``[ERROR]`` / traceback line of the node's log, for messages."""
        self._log.flush()
        try:
            lines = [ln.strip() for ln in self.log_path.read_text().splitlines() if ln.strip()]
        except OSError:
            return ""
        errors = [ln for ln in lines if "ERROR" in ln or "Error" in ln]
        return (errors or lines or [""])[-1][:500]

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL, waiting ``grace`` seconds in between."""
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, grace), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            if sig != signal.SIGKILL:
                self.proc.send_signal(signal.SIGCONT)  # a stopped (stalled) node must wake
            try:
                self.proc.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        self._reader.join(2.0)
        return self.proc.poll()

    def close(self) -> None:
        """Close the log file."""
        self._reader.join(1.0)
        self._log.close()


def _counts(status: dict[str, Any] | None) -> dict[str, dict[str, Any]]:
    return (status or {}).get("topics", {})


def _silent_node(procs: dict[str, NodeProcess], now: float, stall_timeout: float,
                 start_timeout: float, resumed: float = 0.0) -> str:
    """Message naming a running node whose heartbeat stopped (hung or SIGSTOPped), or ''.

    ``resumed`` is when the runner last came back from being stopped itself (Ctrl-Z):
    silence before then is not counted. A node that reported its run complete
    (``RCRID_DONE``) is exiting, not hung: its DDS teardown may take a few seconds with
    readers of another run matched; the run's own progress check still bounds it.
    """
    for name, proc in procs.items():
        if proc.poll() is not None or proc.done:
            continue
        status, t = proc.latest()
        age = now - max(t if status is not None else proc.started, resumed)
        limit = start_timeout if status is None else max(stall_timeout, 1.5)
        if age > limit:
            where = f" (last at sample {status.get('k')})" if status and "k" in status else ""
            return f"{name} stalled: no heartbeat for {age:.1f} s{where}"
    return ""


def _owing_node(procs: dict[str, NodeProcess], recorder_status: dict[str, Any] | None) -> str:
    """Which node the (alive but stuck) lockstep loop waits for, from the heartbeats."""
    def beat(name: str) -> dict[str, Any]:
        return (procs[name].latest()[0] or {}) if name in procs else {}

    plant, ctrl, exc = beat("plant_node"), beat("controller_node"), beat("excitation_node")
    k = plant.get("k", -1)
    for name, st in (("plant_node", plant), ("controller_node", ctrl),
                     ("excitation_node", exc)):
        if st.get("waiting", "start") == "start":
            stale = (f"; rig nodes of another run in this ROS domain, not counted: "
                     f"{st['ignored']}" if st.get("ignored") else "")
            return f"{name} (start-up: waiting for the plan or matched subscribers{stale})"
    if "/excitation/" in str(ctrl.get("waiting", "")):
        return (f"excitation_node (controller_node waits for {ctrl['waiting']} at sample "
                f"{ctrl.get('k')}; excitation_node at y[{exc.get('k')}])")
    if plant.get("waiting") == "/stage/u":
        return f"controller_node (plant_node sent y[{k}], no u[{k}] came back)"
    if "/stage/y" in str(ctrl.get("waiting", "")):
        return f"plant_node (controller_node waits for y[{ctrl.get('k')}])"
    t = _counts(recorder_status)
    return f"an unknown node (plant {plant}, controller {ctrl}, recorder {t})"


def _latched_conflicts(status: dict[str, Any] | None) -> str:
    """The recorder's named conflicts on latched topics (a second, different plan/controller)."""
    return "; ".join(f"{topic}: {v['conflict']}" for topic, v in _counts(status).items()
                     if v.get("conflict"))


def _index_faults(status: dict[str, Any] | None) -> str:
    bad = [f"{topic}: {v['faults']} ({v['first_fault']})" for topic, v in _counts(status).items()
           if v.get("faults")]
    return "; ".join(bad)


def new_run_id() -> str:
    """A run id unique across processes and runs: ``<UTC date>T<time>-<pid>-<random>``."""
    return f"{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}-{os.getpid()}-{secrets.token_hex(2)}"


def ros_string(value: str) -> str:
    """``value`` as a YAML single-quoted scalar, so ``-p name:=value`` is always a string.

    ROS reads a ``-p`` value as YAML: ``bag_name:=2024`` would be an int, ``true`` a bool,
    ``[a]`` a list.  Quoted (quotes doubled inside) it stays the string it was.
    """
    return "'" + str(value).replace("'", "''") + "'"


def run_experiment(
    plan_path: str | os.PathLike[str],
    bag_dir: str | os.PathLike[str],
    domain_id: int | None = None,
    params_file: str | os.PathLike[str] | None = None,
    stall_timeout: float = 5.0,
    start_timeout: float = 60.0,
    progress: Callable[[Progress], None] | None = None,
    log: IO[str] | None = None,
    extra_subscribers: int = 0,
    plant_file: str | os.PathLike[str] | None = None,
    controller_file: str | os.PathLike[str] | None = None,
) -> ExperimentRun:
    """Run one experiment plan on the rig and record it to ``bag_dir``.

    Parameters
    ----------
    plan_path : path
        Plan YAML (docs/design.md, "Plan").
    bag_dir : path
        Bag directory to create (must not exist; its name must not be ``logs``); node logs
        go to ``bag_dir.parent / "logs" / f"{bag_dir.name}-{run_id}"`` (a new folder per
        run, so runs never share or truncate each other's logs).
    domain_id : int, optional
        ``ROS_DOMAIN_ID`` of every node (default: the caller's).
    params_file : path, optional
        ROS 2 params file for the nodes (default: packaged ``config/rig.yaml``).
    stall_timeout : float
        Seconds without progress after which the run fails naming the stalled node; the
        nodes get twice this as their own ``stall_timeout``.
    start_timeout : float
        Seconds allowed for start-up (recorder ready, first sample).
    progress : callable, optional
        Called about once a second with a :class:`Progress`.
    log : file, optional
        Where progress lines go (e.g. ``sys.stderr``); None for silence.
    extra_subscribers : int
        Subscribers of the block topics besides the rig's own (e.g. a live
        identification node): added to the ``min_subscribers`` of the block publishers
        (:data:`BLOCK_PUBLISHERS`) so no block is published before they are matched.
    plant_file : path, optional
        Plant file (``sim_plant.plant_file``) the plant node simulates instead of the
        built-in wafer stage (its parameter ``plant_file``); its sample time and axes
        must be the plan's.
    controller_file : path, optional
        Controller the controller node runs instead of Cexp (its parameter
        ``controller_file``); ``n x n`` at the plan's sample time.

    Returns
    -------
    ExperimentRun
        ``ok`` False with ``error`` naming the node when a node died, stalled or lost
        samples.
    """
    bag_dir = Path(bag_dir).resolve()
    plan_path = Path(plan_path).resolve()
    params = Path(params_file).resolve() if params_file else config_path("rig.yaml")
    if not plan_path.is_file():
        raise ExperimentError(f"plan file not found: {plan_path}")
    if bag_dir.name in RESERVED_BAG_NAMES:
        raise ExperimentError(f"bag name {bag_dir.name!r} is reserved (the node-log folder "
                              f"{bag_dir.parent / 'logs'}); choose another name")
    if bag_dir.exists():
        raise ExperimentError(f"bag directory {bag_dir} already exists; choose another name")
    node_params = check_params_file(params)
    from rcrid_nodes.plan import load_plan

    plan = load_plan(plan_path)  # fail here, not in a node, on a bad plan
    total, ts = plan.total_samples, plan.sample_time
    files = {}
    for what, given in (("plant_file", plant_file), ("controller_file", controller_file)):
        if given:
            files[what] = Path(given).resolve()
            if not files[what].is_file():
                raise ExperimentError(f"{what.replace('_', ' ')} not found: {files[what]}")
    plant_path = files.get("plant_file")
    run_id = new_run_id()
    log_dir = bag_dir.parent / "logs" / f"{bag_dir.name}-{run_id}"
    log_dir.mkdir(parents=True, exist_ok=False)  # unique: never another run's logs
    env = ros_environment(domain_id)
    env[RUN_ID_ENV] = run_id
    env["ROS_LOG_DIR"] = str(log_dir)  # one place for a run's logs: rcl's files too
    node_stall = repr(2.0 * float(stall_timeout))
    overrides = {
        # strings quoted: a bag named 2024, true or [a] must not reach ROS as int/bool/list
        "recorder_node": [f"output_dir:={ros_string(str(bag_dir.parent))}",
                          f"bag_name:={ros_string(bag_dir.name)}"],
        "controller_node": [f"stall_timeout:={node_stall}"]
        + ([f"controller_file:={ros_string(str(files['controller_file']))}"]
           if "controller_file" in files else []),
        "excitation_node": [f"plan_file:={ros_string(str(plan_path))}",
                            f"stall_timeout:={node_stall}"],
        "plant_node": [f"stall_timeout:={node_stall}", f"start_timeout:={float(start_timeout)!r}"]
        + ([f"plant_file:={ros_string(str(plant_path))}"] if plant_path is not None else []),
    }
    if extra_subscribers < 0:
        raise ExperimentError(f"extra_subscribers must be >= 0, got {extra_subscribers}")
    for name, base in _MIN_SUBSCRIBERS.items():
        given = node_params.get(name, {}).get("ros__parameters", {}).get("min_subscribers", base)
        extra = extra_subscribers if name in BLOCK_PUBLISHERS else 0
        overrides[name].append(f"min_subscribers:={int(given) + extra}")
    procs: dict[str, NodeProcess] = {}

    def say(text: str) -> None:
        if log is not None:
            print(f"rcrid experiment: {text}", file=log, flush=True)

    ctrl_params = node_params.get("controller_node", {}).get("ros__parameters", {})
    if plant_path is not None and "controller_file" not in files \
            and not ctrl_params.get("controller_file"):
        from rcrid_nodes.controller import NOMINAL_MASS  # python-control: only here

        say(f"warning: a plant file but no controller: the controller node runs Cexp "
            f"designed for a rigid body of nominal_mass = "
            f"{ctrl_params.get('nominal_mass', NOMINAL_MASS)} kg per axis, not for {plant_path.name}; "
            "give --controller FILE designed for this plant (docs/your_own_stage.md)")

    def start(name: str) -> NodeProcess:
        cmd = [sys.executable, "-m", NODE_MODULES[name], "--ros-args", "--params-file",
               str(params)]
        for item in overrides[name]:
            cmd += ["-p", item]
        procs[name] = NodeProcess(name, cmd, env, log_dir / f"{name}.log")
        return procs[name]

    def stop_all() -> None:
        # lockstep nodes first, the recorder last: it finalises with everything sent
        for name in ("plant_node", "controller_node", "excitation_node", "recorder_node"):
            if name in procs:
                procs[name].stop()
                procs[name].close()

    def result(ok: bool, error: str, done: int, wall: float, timed: int = 0) -> ExperimentRun:
        stop_all()
        codes = {n: p.poll() for n, p in procs.items()}
        rec_ = procs.get("recorder_node")
        status = rec_.latest()[0] if rec_ is not None else None
        return ExperimentRun(bag_dir, ok, error, total, done, wall, codes, log_dir,
                             status or {}, timed, run_id,
                             rec_ is not None and rec_.ready.is_set(), ts)

    def died(name: str, code: int) -> str:
        why = procs[name].last_error()
        sig = f" (signal {signal.Signals(-code).name})" if code < 0 else ""
        return (f"{name} exited with status {code}{sig} before the plan was complete"
                + (f": {why}" if why else "") + f" [log: {procs[name].log_path}]")

    t_first: float | None = None
    running = False
    done = 0
    try:
        say(f"plan {plan_path.name}: {total} samples at {1.0 / ts:g} Hz; bag {bag_dir}; "
            f"run {run_id}" + (f"; plant {plant_path}" if plant_path is not None else ""))
        rec = start("recorder_node")
        t0 = time.monotonic()
        while not rec.ready.wait(0.1):
            code = rec.poll()
            if code is not None:
                return result(False, died("recorder_node", code), 0, 0.0)
            if time.monotonic() - t0 > start_timeout:
                return result(False, f"recorder_node not ready within {start_timeout} s", 0, 0.0)
        for name in ("controller_node", "excitation_node", "plant_node"):
            start(name)
        plant = procs["plant_node"]
        t_start = time.monotonic()
        last_change, last_mark = t_start, None
        next_report = t_start + 1.0
        rate_mark = (t_start, 0)
        last_poll, resumed = t_start, 0.0
        while True:
            time.sleep(0.1)
            now = time.monotonic()
            if now - last_poll > SUSPEND_GAP:
                # the runner did not run (Ctrl-Z of the terminal's process group, SIGSTOP):
                # the pause is nobody's stall; the nodes' heartbeats get time to resume
                say(f"resumed after {now - last_poll:.1f} s stopped; stall timers restart")
                last_change += now - last_poll
                resumed = now
            last_poll = now
            status, status_time = rec.latest()
            counts = _counts(status)
            done = min((counts.get(t, {}).get("count", 0) for t in _SAMPLE_TOPICS), default=0)
            plant_k = int((plant.latest()[0] or {}).get("k", -1))
            if t_first is None and plant_k >= 0:
                t_first = now  # y[0] is out: the lockstep loop runs
            if not running and all((procs[n].latest()[0] or {}).get("waiting", "start") != "start"
                                   for n in LOCKSTEP_NODES):
                running = True  # every lockstep node is past discovery: stalls count now
            elapsed = now - (t_first or now)
            codes = {n: p.poll() for n, p in procs.items()}
            for name, code in codes.items():
                # a node that exits 0 without reporting its run complete was stopped
                # (SIGINT / SIGTERM from outside: nodes exit 0 on them, issue 12 item 3)
                if code is not None and (name == "recorder_node" or code != 0
                                         or not procs[name].finished()):
                    return result(False, died(name, code), done, elapsed)
            conflicts = _latched_conflicts(status)
            if conflicts:
                return result(False, f"recorder_node: {conflicts}", done, elapsed)
            faults = _index_faults(status)
            if faults:
                return result(False, f"recorder_node saw sample index faults (lost, duplicated "
                              f"or reordered messages): {faults}", done, elapsed)
            if all(codes[n] == 0 for n in LOCKSTEP_NODES) and all(
                    counts.get(t, {}).get("count", 0) == total for t in _SAMPLE_TOPICS):
                final = plant.latest()[0] or {}
                # the plant's own clock over samples 1..N-1 (start-up excluded)
                wall = float(final.get("loop_s") or elapsed)
                timed = int(final.get("loop_samples") or done)
                break
            silent = _silent_node(procs, now, stall_timeout, start_timeout, resumed)
            if silent:
                return result(False, silent, done, elapsed)
            mark = (plant_k, sum(counts.get(t, {}).get("count", 0) for t in _SAMPLE_TOPICS))
            if mark != last_mark:
                last_mark, last_change = mark, now
            limit = stall_timeout if running else start_timeout
            if all(counts.get(t, {}).get("count", 0) == total for t in _SAMPLE_TOPICS):
                # every sample recorded; the nodes wait for their acknowledgements (a
                # lagging reader of another run may take up to their own stall timeout)
                limit = 3.0 * float(stall_timeout)
            if now - last_change > limit:
                beats = "; ".join(
                    f"{n} k={st.get('k')} waiting={st.get('waiting') or '-'}"
                    for n in LOCKSTEP_NODES for st in [procs[n].latest()[0] or {}])
                return result(False, f"stall: no progress for {now - last_change:.1f} s at "
                              f"sample {max(plant_k, 0)}/{total}: waiting for "
                              f"{_owing_node(procs, status)} [{beats}]", done, elapsed)
            if now >= next_report:
                k_now = max(plant_k, 0)
                rate = (k_now - rate_mark[1]) / (now - rate_mark[0]) * ts
                rate_mark, next_report = (now, k_now), now + 1.0
                rtf = k_now / elapsed * ts if elapsed > 0 else 0.0
                say(f"{k_now}/{total} samples ({100.0 * k_now / total:.1f} %), recorded {done}, "
                    f"RTF {rtf:.2f} (last second {rate:.2f})")
                if progress is not None:
                    progress(Progress(k_now, total, now - t_start, rtf,
                                      {n: p.proc.pid for n, p in procs.items()}, "running"))
        rec_code = rec.stop()
        status = rec.latest()[0] or {}
        if rec_code != 0 or not status.get("final"):
            return result(False, f"recorder_node did not finalise the bag (status {rec_code}): "
                          f"{rec.last_error()}", done, wall)
        conflicts = _latched_conflicts(status)
        if conflicts:
            return result(False, f"recorder_node: {conflicts}", done, wall)
        say(f"complete: {done} samples, lockstep {timed / wall:.0f} samples/s, RTF "
            f"{timed / wall * ts:.2f}; bag {bag_dir}")
        return result(True, "", done, wall, timed)
    finally:
        stop_all()
