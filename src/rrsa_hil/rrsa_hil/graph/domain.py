"""The ROS domain lock: one ``ROS_DOMAIN_ID`` per run or test on this machine.

Two graphs on one domain join each other (a second run's nodes would step the first run's
loop). Every run of the run script and every ROS test therefore holds its domain ID through a
lock file, ``/tmp/rrsa-domain-<ID>.lock`` (``flock``, released when the file is closed, also
when the process dies): another checkout, CI job or pytest worker on the same machine picks
another ID, or waits for this one.

Domain IDs: the run script picks from 100..199 (:data:`RUN_DOMAINS`); Fast DDS's default
port mapping refuses IDs above 232 (UDP ports past 65535), so IDs above that need a profile
with another port base (the fault suite has one).

What a run holds (:func:`hold_domain`, taken before anything else of the run looks at the
domain): the file's ``flock`` (exclusive; shared for one host's part of a run across hosts), so a
second run started at the same moment on the same ``--domain`` cannot take it and is refused in one
line naming the first run's pid and ``--out`` (written into the file's first record once the lock is
held). The holder may hand its domain to the processes it starts: a run whose own process or one of
its ancestors holds the flock (the kernel says who does: ``/proc/locks``) runs on it without taking
it, as a test does with the domain it holds for the run script it starts. Among such runs, and among
the parts of a run across hosts, one lock per node decides: an open-file-description record lock
(``F_OFD_SETLK``) on the node's record of the same file, holding the run's pid and ``--out``. A run
locks the records of the nodes it starts (every node of the graph, unless ``--nodes``), so two whole
runs exclude each other, and two parts only when they share a node.

A lock only keeps out runs that take it. Nodes of a run whose launcher was killed before
it could stop them, or a graph started by hand with ``ros2 run``, hold no lock: :func:`nodes_on_domain`
asks the domain itself which nodes are alive (a short graph query in a process of its own, as
``ros2 node list`` does), and the run script refuses a domain where nodes of its graph run.

A graph split across hosts (``run_graph.sh --nodes ...`` on each) needs one domain ID on
every host: a lock here is per machine, so such a run takes its ID from ``--domain`` or
``ROS_DOMAIN_ID`` and never picks one. Discovery stays on this machine unless asked otherwise
(:func:`set_discovery`): ``--peers`` adds named hosts (``ROS_STATIC_PEERS``), ``--discovery subnet``
opens it to the LAN.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import random
import re
import struct
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, MutableMapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from rrsa_hil.errors import HilError
from rrsa_hil.graph.fastdds import PROFILE_VARS
from rrsa_hil.graph.processes import die_with_parent
from rrsa_hil.output import UsageError

#: Domain IDs the run script picks from when the environment names none.
RUN_DOMAINS = range(100, 200)
#: Longest a graph query listens for the nodes of its domain, s. Fast DDS on localhost discovers a
#: live participant and its node names in well under 0.5 s; 1.5 s leaves margin on a loaded machine.
PROBE_S = 1.5
#: Longest a graph query may take in all (interpreter and rclpy start included), s.
PROBE_TIMEOUT_S = 30.0
#: Once a wanted node is seen, the query ends when no new name came for this long, s.
PROBE_SETTLE_S = 0.3


class DomainBusy(HilError):
    """Nodes of another run are alive on the domain (the message names them)."""


def lock_path(domain: int) -> str:
    """The lock file of ``domain`` (shared by every run and test of every checkout)."""
    return f'/tmp/rrsa-domain-{domain}.lock'  # noqa: S108 - machine-wide on purpose: every checkout must see it


def _open_lock(domain: int) -> IO[str]:
    """The lock file of ``domain``, open for reading and writing and never truncated (another run's
    records are in it), readable and writable by every user."""
    path = lock_path(domain)
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    with contextlib.suppress(OSError):  # another user's file: theirs to keep open
        os.fchmod(fd, 0o666)
    return os.fdopen(fd, 'r+')


def _try_lock(domain: int, kind: int = fcntl.LOCK_EX) -> IO[str] | None:
    fh = _open_lock(domain)
    try:
        fcntl.flock(fh, kind | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        return None
    _write_record(fh, 0, _owner_text())
    return fh


#: Bytes of one record of a lock file: record 0 is the flock holder's, record 1 + i that of node i of the
#: graph (:func:`hold_domain`): ``pid <PID> <what>`` (what: ``--out DIR`` of a run, else the program).
RECORD_BYTES = 512
#: ``struct flock`` of Linux x86_64/aarch64 (l_type, l_whence, l_start, l_len, l_pid, padding).
_FLOCK = struct.Struct('hhqqi4x')
#: Longest a refused run waits for the holder's record to name it (written right after its lock), s.
RECORD_WAIT_S = 1.0


def _owner_text(out: str | None = None) -> str:
    what = f'--out {out}' if out is not None else ' '.join(os.path.basename(a) for a in sys.argv[:2])
    return f'pid {os.getpid()} {what}'


def _write_record(fh: IO[str], index: int, text: str) -> None:
    """``text`` (one line, cut to fit) into record ``index`` of the lock file ``fh``."""
    data = text.replace('\n', ' ').encode(errors='replace')[: RECORD_BYTES - 1] + b'\n'
    with contextlib.suppress(OSError):  # a record is what a refusal quotes, never what locks
        os.pwrite(fh.fileno(), data.ljust(RECORD_BYTES, b' '), index * RECORD_BYTES)


def _read_record(fh: IO[str], index: int) -> str:
    try:
        return os.pread(fh.fileno(), RECORD_BYTES, index * RECORD_BYTES).decode(errors='replace').strip('\0 \n')
    except OSError:
        return ''


def _record_pid(text: str) -> int | None:
    m = re.match(r'pid (\d+) ', text + ' ')
    return int(m.group(1)) if m else None


def _ofd_lock(fh: IO[str], index: int) -> bool:
    """Lock record ``index`` of ``fh`` (write lock of this open file description, not blocking)."""
    arg = _FLOCK.pack(fcntl.F_WRLCK, os.SEEK_SET, index * RECORD_BYTES, RECORD_BYTES, 0)
    try:
        fcntl.fcntl(fh.fileno(), fcntl.F_OFD_SETLK, arg)
    except OSError:
        return False
    return True


def _flock_holders(path: str) -> list[int]:
    """Pids holding a ``flock`` on ``path`` (``/proc/locks``: the pid that took each lock)."""
    try:
        st = os.stat(path)
        text = Path('/proc/locks').read_text()
    except OSError:
        return []
    dev = f'{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}'
    pids = []
    for line in text.splitlines():
        f = line.split()
        # "1: FLOCK  ADVISORY  WRITE 1234 fe:00:56789 0 EOF"; a waiter's line has "->" in front of FLOCK.
        if len(f) >= 6 and f[1] == 'FLOCK' and f[5] == dev and f[4].isdigit():
            pids.append(int(f[4]))
    return pids


def flock_holders(path: str) -> list[int]:
    """Pids holding the lock file ``path`` (a run's domain lock), read from ``/proc/locks``: a
    look that takes no lock (``rrsa param`` finding the running graphs)."""
    return _flock_holders(path)


def _ancestors() -> set[int]:
    """This process and every process above it (parent pids up to init)."""
    found = {os.getpid()}
    pid = os.getppid()
    while pid > 1 and pid not in found:
        found.add(pid)
        try:
            stat = Path(f'/proc/{pid}/stat').read_text()
            pid = int(stat[stat.rindex(')') + 2 :].split()[1])
        except (OSError, ValueError, IndexError):
            break
    return found


def _holder_text(fh: IO[str], index: int, pid: int | None) -> str:
    """What record ``index`` says of its holder ``pid`` (None: whoever the record names), waiting up to
    :data:`RECORD_WAIT_S` for a holder that has just taken its lock to write it."""
    deadline = time.monotonic() + RECORD_WAIT_S
    while True:
        text = _read_record(fh, index)
        named = _record_pid(text)
        if named is not None and (pid is None or named == pid):
            return text
        if time.monotonic() >= deadline:
            return f'pid {pid}' if pid is not None else (text or 'another process')
        time.sleep(0.02)


class DomainHold:
    """A run's hold on its domain (:func:`hold_domain`); :meth:`close` (or the process's end) releases it."""

    def __init__(self, domain: int, fh: IO[str], handed_by: int | None) -> None:
        self.domain = domain
        self.fh: IO[str] | None = fh
        #: The pid of the ancestor whose flock the run uses (None: the run holds the flock itself).
        self.handed_by = handed_by

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()  # the flock and the record locks go with the open file description
            self.fh = None


def hold_domain(domain: int, nodes: Sequence[str], graph: Sequence[str], out: str, fh: IO[str] | None = None) -> DomainHold:
    """Hold ``domain`` for a run of ``nodes`` (of all ``graph``'s, in its fixed order: the records' order)
    with output folder ``out``, before anything of the run looks at the domain.

    ``fh``: the domain's lock file already flocked by :func:`pick_domain` (else it is taken here:
    exclusive for a whole run, shared for a part of a run across hosts, none when an ancestor holds it).
    Refused (:class:`DomainBusy`, one line naming the holder's pid and ``--out``) when another run or
    test holds the domain, or another run on it (one started by the same holder, another host part
    on this machine) runs one of ``nodes``."""
    whole = set(graph) <= set(nodes)
    handed_by = None
    if fh is None:
        fh = _open_lock(domain)
        try:
            fcntl.flock(fh, (fcntl.LOCK_EX if whole else fcntl.LOCK_SH) | fcntl.LOCK_NB)
        except OSError:
            holders = _flock_holders(lock_path(domain))
            mine = _ancestors()
            handed_by = next((h for h in holders if h in mine), None)
            if handed_by is None:
                who = _holder_text(fh, 0, holders[0] if len(holders) == 1 else None)
                fh.close()
                msg = (
                    f'ROS domain {domain} is held on this host by {who}: one run per domain; '
                    'pass another --domain (or ROS_DOMAIN_ID), or wait for that run to end'
                )
                raise DomainBusy(msg) from None
        else:
            _write_record(fh, 0, _owner_text(out))
    else:
        _write_record(fh, 0, _owner_text(out))
    me = _owner_text(out)
    for name in sorted(set(nodes), key=list(graph).index):
        index = 1 + list(graph).index(name)
        if not _ofd_lock(fh, index):
            who = _holder_text(fh, index, None)
            fh.close()
            msg = (
                f'ROS domain {domain}: {name} runs there already, in the run of {who}: one run per domain; '
                'pass another --domain (or ROS_DOMAIN_ID), or wait for that run to end'
            )
            raise DomainBusy(msg)
        _write_record(fh, index, me)
    return DomainHold(domain, fh, handed_by)


def pick_domain(ids: Sequence[int] = RUN_DOMAINS, wait: float = 0.0) -> tuple[int, IO[str]]:
    """A domain ID of ``ids`` that no other run or test holds, and the open lock file that
    holds it (close it to release the ID). ``wait``: seconds to keep trying while every ID is
    held (0: fail at once)."""
    order = list(ids)
    if not order:
        msg = 'no ROS domain ID to pick from'
        raise HilError(msg)
    deadline = time.monotonic() + wait
    while True:
        random.shuffle(order)
        for d in order:
            fh = _try_lock(d)
            if fh is not None:
                return d, fh
        if time.monotonic() >= deadline:
            which = str(order[0]) if len(order) == 1 else f'{min(order)}..{max(order)}'
            msg = f'no free ROS domain ID in {which}' + (f' (waited {wait:g} s)' if wait else '')
            raise HilError(msg)
        time.sleep(0.2)


@contextmanager
def held_domain(ids: Sequence[int] = RUN_DOMAINS, wait: float = 0.0) -> Iterator[int]:
    """:func:`pick_domain` for a ``with`` block: the ID is released when the block ends."""
    dom, fh = pick_domain(ids, wait)
    try:
        yield dom
    finally:
        fh.close()


#: ``--discovery`` choices: ``localhost`` (the default: this machine, plus any ``--peers``) or
#: ``subnet`` (Fast DDS's multicast discovery on every interface).
DISCOVERY_RANGES = ('localhost', 'subnet')
#: Highest domain ID Fast DDS's default port mapping accepts (7400 + 250 * ID + ... <= 65535).
MAX_DOMAIN_ID = 232


#: Highest domain ID with a Fast DDS profile of its own port mapping (:data:`PROFILE_VARS`): UDP ports are 16 bit.
MAX_PROFILED_DOMAIN_ID = 65535
#: A domain ID as rcl and this launcher both read it the same: decimal, no sign, no leading zero
#: (rcl parses ``ROS_DOMAIN_ID`` with ``strtoul(..., 0)``: ``010`` is 8 there, ``0x10`` 16, ``-1`` the
#: largest unsigned long, and ``1x`` is 1; each of those would run on another domain than the one shown).
_DOMAIN_ID = re.compile(r'0|[1-9][0-9]*')


def parse_domain_id(text: str | None, what: str = 'ROS_DOMAIN_ID', env: Mapping[str, str] | None = None) -> int | None:
    """The domain ID ``text`` names (``what``: where it came from, for the message), or None when it is
    unset or empty (rcl's default: then the launcher picks a free one and prints it).

    Refused (:class:`UsageError`, one line naming ``what``): anything but a decimal whole number without
    sign or leading zero, and an ID above :data:`MAX_DOMAIN_ID` unless ``env`` (default: this process's
    environment) names a Fast DDS profile (:data:`PROFILE_VARS`), which must then map the ports of such
    an ID (the fault suite's does, up to :data:`MAX_PROFILED_DOMAIN_ID`)."""
    if text is None or text == '':
        return None
    if not _DOMAIN_ID.fullmatch(text):
        msg = (
            f'{what}={text!r} is not a ROS domain ID: give a whole number 0..{MAX_DOMAIN_ID} in decimal, '
            'without sign, spaces or leading zeros'
        )
        raise UsageError(msg)
    value = int(text)
    profiled = any((os.environ if env is None else env).get(v) for v in PROFILE_VARS)
    if value > MAX_PROFILED_DOMAIN_ID or (value > MAX_DOMAIN_ID and not profiled):
        msg = (
            f'{what}={value} is out of range: Fast DDS maps ROS domains 0..{MAX_DOMAIN_ID} to UDP ports '
            f'(7400 + 250 x ID); a higher one needs a Fast DDS profile with another port base ({PROFILE_VARS[0]})'
        )
        raise UsageError(msg)
    return value


class DiscoveryError(HilError):
    """A ``--peers`` or ``--discovery`` value that cannot be used (the message says why)."""


def check_discovery(peers: Sequence[str] = (), discovery: str | None = None) -> None:
    """Refuse (:class:`DiscoveryError`, one line) a ``discovery`` that is not one of :data:`DISCOVERY_RANGES`
    or a ``peers`` entry that is empty or holds a separator (``ROS_STATIC_PEERS`` is ``;``-separated)."""
    if discovery is not None and discovery not in DISCOVERY_RANGES:
        msg = f'--discovery must be one of {", ".join(DISCOVERY_RANGES)}, got {discovery!r}'
        raise DiscoveryError(msg)
    bad = [p for p in peers if not p or any(c in p for c in '; \t,')]
    if bad:
        msg = f'--peers takes addresses or host names separated by commas, got {", ".join(repr(b) for b in bad)}'
        raise DiscoveryError(msg)


def set_discovery(env: MutableMapping[str, str], peers: Sequence[str] = (), discovery: str | None = None) -> str:
    """Set the discovery variables of a run's processes in ``env``; one line for the run's log.

    * no ``peers``, no ``discovery``: ``ROS_AUTOMATIC_DISCOVERY_RANGE`` as the environment has it, else
      ``LOCALHOST`` (the default);
    * ``peers``: ``ROS_STATIC_PEERS=A;B`` and ``LOCALHOST``: rmw_fastrtps (Jazzy, participant.cpp) then
      drops multicast discovery, keeps this machine (127.0.0.1 as a peer, shared memory and UDP) and
      adds each peer to the initial peers, so the named hosts and nothing else are reached;
    * ``discovery='subnet'``: ``SUBNET`` (multicast on the LAN; ``peers`` are added as well).

    Our Fast DDS profile (:mod:`rrsa_hil.graph.fastdds`) does not undo this: rmw_fastrtps loads the
    XML default participant profile first and applies range and peers on top of it. The values are
    taken as given: :func:`check_discovery` checks them (once, with the launcher's other options).
    """
    if discovery == 'subnet':
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
    elif peers or discovery == 'localhost':
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    else:
        env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if peers:
        env['ROS_STATIC_PEERS'] = ';'.join(peers)
    text = f'discovery {env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}'
    if env.get('ROS_STATIC_PEERS'):
        text += f', static peers {env["ROS_STATIC_PEERS"]}'
    return text


def domain_env(domain: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default: this process's environment) on ``domain``, discovery on localhost only."""
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def nodes_on_domain(env: Mapping[str, str], wanted: Sequence[str] = (), listen: float = PROBE_S) -> list[str]:
    """Names of the ROS nodes alive on the domain of ``env`` (its ``ROS_DOMAIN_ID``, discovery
    range and Fast DDS profile), sorted.

    The query runs in a process of its own: a DDS participant in the caller would stay on the
    domain for the caller's lifetime, and Fast DDS reads its profile once per process. It
    listens ``listen`` s at most, less once nodes of ``wanted`` are seen (then until the names
    found have not changed for :data:`PROBE_SETTLE_S`, so that all of them are named). A query that fails
    (no rclpy, a broken RMW) raises :class:`HilError`: the run would fail the same way.
    """
    return sorted(_query(env, 'nodes', str(listen), *wanted))


#: Longest :func:`absent_nodes` listens for nodes that should be there, s: a node on another host
#: (``--peers``) is found well within 0.5 s (participants announce every 100 ms, graph/fastdds.py);
#: 2 s is margin for a slow link. It is asked only once a run failed (its loop stopped: CPU is free),
#: and a node that is absent costs the whole wait, which delays the launcher's end by as much.
ABSENT_LISTEN_S = 2.0


def absent_nodes(env: Mapping[str, str], expected: Sequence[str], listen: float = ABSENT_LISTEN_S) -> list[str]:
    """The nodes of ``expected`` not alive on the domain of ``env``, sorted: the query listens until
    every one of them is seen (then it answers at once, ``[]``) or ``listen`` s have passed.

    Unlike :func:`nodes_on_domain` it waits for all of them, not for the first: a node missing from
    the answer is one that did not announce itself for ``listen`` s (a fresh participant only learns
    of a participant from that participant's own announcements, so a killed process, whose peers
    still hold it until its 20 s lease ends, is not seen). Raises :class:`HilError` as
    :func:`nodes_on_domain` does.
    """
    if not expected:
        return []
    seen = set(_query(env, 'all', str(listen), *expected))
    return sorted(set(expected) - seen)


def _query(env: Mapping[str, str], *args: str) -> Any:
    """``python -m rrsa_hil.graph.domain ARGS`` in ``env``: the JSON of its last stdout line.

    A query that times out or fails raises :class:`HilError` naming the domain.
    """
    cmd = [sys.executable, '-P', '-m', 'rrsa_hil.graph.domain', *args]
    try:
        # die_with_parent: a query of a launcher that is killed must not stay on the domain after it.
        res = subprocess.run(
            cmd,
            env=dict(env),
            capture_output=True,
            text=True,
            timeout=PROBE_TIMEOUT_S,
            check=False,
            preexec_fn=die_with_parent(),
        )
    except subprocess.TimeoutExpired as exc:
        msg = f'the ROS graph query on domain {env.get("ROS_DOMAIN_ID", "0")} did not answer in {PROBE_TIMEOUT_S:g} s'
        raise HilError(msg) from exc
    lines = res.stdout.strip().splitlines()
    if res.returncode != 0 or not lines:
        tail = (res.stderr.strip().splitlines() or ['no output'])[-1]
        msg = f'the ROS graph query on domain {env.get("ROS_DOMAIN_ID", "0")} failed: {tail}'
        raise HilError(msg)
    return json.loads(lines[-1])


def _probe(listen: float, wanted: Sequence[str], every: bool = False) -> list[str]:
    """The query of :func:`nodes_on_domain` (``every``: of :func:`absent_nodes`, until every node of
    ``wanted`` is seen), run in its own process: names of live nodes."""
    # lazy: rclpy only in the probe process; the run script itself never joins a domain
    import rclpy
    from rclpy.signals import SignalHandlerOptions  # lazy: see above

    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node(f'rrsa_domain_probe_{os.getpid()}', start_parameter_services=False, enable_rosout=False)
        me = node.get_name()
        deadline = time.monotonic() + listen
        names: set[str] = set()
        changed = time.monotonic()
        # No spinning needed: the RMW keeps the graph up to date in its own threads.
        while True:
            now = time.monotonic()
            seen = {n for n, _ in node.get_node_names_and_namespaces() if n != me}
            if seen != names:
                names, changed = seen, now
            if now >= deadline or (every and set(wanted) <= names):
                break
            if not every and names & set(wanted) and now - changed >= PROBE_SETTLE_S:
                break
            time.sleep(0.05)
        node.destroy_node()
        return sorted(names)
    finally:
        rclpy.try_shutdown()


#: How long ros2cli's commands spin a fresh node before they read the graph (``ros2 node list``,
#: ``ros2 topic list``/``echo`` without a daemon), s.
ROS2CLI_SPIN_S = 0.5


def what_a_tool_sees(env: Mapping[str, str], spin: float = ROS2CLI_SPIN_S) -> dict[str, Any]:
    """What ``ros2 node list`` / ``ros2 topic list`` would print on the domain of ``env``, done as
    ros2cli does it without a daemon: a fresh process and node, spun ``spin`` s, then
    ``get_node_names_and_namespaces`` and ``get_topic_names_and_types``.

    Returns ``{'nodes': [...], 'topics': {name: [types]}, 'first_seen_s': {name: s}}`` where
    ``first_seen_s`` is when each node or topic first showed up after the node was created
    (polled every 10 ms while spinning), and ``startup_s`` the time from process start to the
    node (not counted: ros2cli pays it too, before its spin starts).
    """
    out: dict[str, Any] = _query(env, 'tool', str(spin))
    return out


def _tool(spin: float) -> dict[str, Any]:
    """The query of :func:`what_a_tool_sees`, in its own process."""
    t_start = time.monotonic()
    # lazy: rclpy only in the probe process; the run script itself never joins a domain
    import rclpy
    from rclpy.executors import SingleThreadedExecutor  # lazy: see above
    from rclpy.signals import SignalHandlerOptions  # lazy: see above

    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node(f'rrsa_tool_probe_{os.getpid()}', start_parameter_services=False)
        me = node.get_name()
        t0 = time.monotonic()
        first: dict[str, float] = {}
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while (now := time.monotonic()) - t0 < spin:
            executor.spin_once(timeout_sec=0.01)
            for n, _ in node.get_node_names_and_namespaces():
                first.setdefault(n, now - t0)
            for t, _ in node.get_topic_names_and_types():
                first.setdefault(t, now - t0)
        nodes = sorted(n for n, _ in node.get_node_names_and_namespaces() if n != me)
        topics = {t: list(types) for t, types in node.get_topic_names_and_types()}
        first.pop(me, None)
        executor.remove_node(node)
        node.destroy_node()
        return {
            'nodes': nodes,
            'topics': topics,
            'first_seen_s': {k: round(v, 3) for k, v in first.items()},
            'startup_s': round(t0 - t_start, 3),
        }
    finally:
        rclpy.try_shutdown()


if __name__ == '__main__':
    if len(sys.argv) >= 3 and sys.argv[1] == 'nodes':
        print(json.dumps(_probe(float(sys.argv[2]), sys.argv[3:])))
        sys.exit(0)
    if len(sys.argv) >= 3 and sys.argv[1] == 'all':
        print(json.dumps(_probe(float(sys.argv[2]), sys.argv[3:], every=True)))
        sys.exit(0)
    if len(sys.argv) == 3 and sys.argv[1] == 'tool':
        print(json.dumps(_tool(float(sys.argv[2]))))
        sys.exit(0)
    sys.stderr.write('usage: python -m rrsa_hil.graph.domain nodes|all LISTEN_S [NODE ...] | tool SPIN_S\n')
    sys.exit(2)
