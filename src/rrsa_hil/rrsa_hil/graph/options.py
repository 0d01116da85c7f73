"""What a run of the graph is asked to do: :class:`GraphOptions`, checked in one pass.

The launcher's command line (:mod:`rrsa_hil.graph.cli`) and a caller of
:class:`~rrsa_hil.graph.run.GraphRun` both end up with one :class:`GraphOptions`; its
:meth:`~GraphOptions.validate` is the only place an option is checked (choices, the pace, ``--nodes``,
``--peers``, a run across hosts without a domain). :class:`~rrsa_hil.graph.run.GraphRun` takes the
options as they are.
"""

from __future__ import annotations

import argparse
import math
import socket
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rrsa_hil.config import scenario
from rrsa_hil.config.run import RunConfig
from rrsa_hil.graph.domain import MAX_DOMAIN_ID, check_discovery, parse_domain_id
from rrsa_hil.graph.plan import COMPOSE_MODES, COMPRESSIONS, bag_compression, check_nodes
from rrsa_hil.netcheck import check_live_port
from rrsa_hil.output import UsageError, parse_sets
from rrsa_msgs_py.envvars import EXECUTORS

#: Bag storages of the recorder (its parameter ``storage``).
STORAGES = ('mcap', 'sqlite3')


def split_names(text: str | None) -> list[str]:
    """``'a, b,,c'`` -> ``['a', 'b', 'c']`` (a comma-separated option; None: [])."""
    return [t.strip() for t in (text or '').split(',') if t.strip()]


def check_peers(peers: Sequence[str]) -> None:
    """Refuse (:class:`UsageError`) a ``--peers`` entry this host cannot resolve: rmw_fastrtps would
    fail every node with 'Unable to resolve peer' instead."""
    for peer in peers:
        try:
            socket.getaddrinfo(peer, None, socket.AF_INET)
        except (OSError, UnicodeError) as exc:
            msg = f'--peers: cannot resolve {peer!r} to an IPv4 address ({exc})'
            raise UsageError(msg) from None


@dataclass(frozen=True)
class GraphOptions:
    """A run's options besides its configuration (the launcher's command line, ``run_graph.sh --help``).

    ``domain``: the ROS domain ID (``--domain`` or ``ROS_DOMAIN_ID``, parsed by
    :func:`~rrsa_hil.graph.domain.parse_domain_id`), None to pick a free one; ``nodes``: the nodes this
    host runs (None: all); ``live``: the live view's port (None: no live view); ``compression`` None: the
    default of :func:`~rrsa_hil.graph.plan.bag_compression`. ``scenario`` .. ``mode``: what the run's
    configuration is loaded from (:meth:`load_config`; the launcher's only)."""

    out: Path | None = None
    force: bool = False
    storage: str = 'mcap'
    stall_timeout: float = 10.0
    start_timeout: float = 60.0
    plots: bool = True
    compose: str | None = None
    executor: str | None = None
    rate: float | None = None
    #: ``--rt``: the paced loop thread asks for SCHED_FIFO, one core, locked memory (``RRSA_RT`` in the nodes).
    rt: bool = False
    compression: str | None = None
    live: int | None = None
    nodes: tuple[str, ...] | None = None
    peers: tuple[str, ...] = ()
    discovery: str | None = None
    domain: int | None = None
    scenario: str = 'iso_b_70'
    params: Path | None = None
    sets: tuple[str, ...] = ()
    duration: float | None = None
    seed: int | None = None
    mode: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace, environ: Mapping[str, str]) -> GraphOptions:
        """The options of the launcher's parsed command line; the domain is ``--domain``, else
        ``environ``'s ``ROS_DOMAIN_ID`` (refused, :class:`UsageError`, when either is not a domain ID)."""
        if args.domain is not None:
            domain = parse_domain_id(args.domain, '--domain', environ)
        else:
            domain = parse_domain_id(environ.get('ROS_DOMAIN_ID'), 'ROS_DOMAIN_ID', environ)
        return cls(
            out=args.out,
            force=args.force,
            storage=args.storage,
            stall_timeout=args.stall_timeout,
            start_timeout=args.start_timeout,
            plots=not args.no_plots,
            compose=args.compose,
            executor=args.executor,
            rate=args.rate,
            rt=bool(getattr(args, 'rt', False)),
            compression=args.compression,
            live=args.live,
            nodes=tuple(split_names(args.nodes)) if args.nodes is not None else None,
            peers=tuple(split_names(args.peers)),
            discovery=args.discovery,
            domain=domain,
            scenario=args.scenario,
            params=args.params,
            sets=tuple(args.set),
            duration=args.duration,
            seed=args.seed,
            mode=args.mode,
        )

    def load_config(self, *, check_files: bool = True) -> RunConfig:
        """The run's configuration: the scenario, then ``params`` (a parameter file, e.g. rrsa identify's
        bench_params.yaml), then ``sets``, then ``duration``, ``seed``, ``mode``; ``check_files``: the
        road file read and checked too (:func:`~rrsa_hil.config.run.build_config`)."""
        overrides: dict[str, Any] = scenario.load_params_file(self.params) if self.params else {}
        overrides.update(parse_sets(list(self.sets)))
        for key in ('duration', 'seed', 'mode'):
            if getattr(self, key) is not None:
                overrides[key] = getattr(self, key)
        return scenario.load(self.scenario, overrides, check_files=check_files)

    @property
    def across_hosts(self) -> bool:
        """Whether the run is (part of) a graph across hosts: ``--nodes`` or ``--peers`` given."""
        return self.nodes is not None or bool(self.peers)

    @property
    def bag_compression(self) -> str:
        """The bag's chunk compression (the default resolved: zstd, none when paced)."""
        return bag_compression(self.compression, self.rate)

    def validate(self, mode: str) -> None:
        """Refuse (:class:`UsageError`, one line naming the option) what a ``mode`` run cannot do; the
        one check of every option (``--peers`` is resolved here too)."""
        if self.force and self.out is None:
            msg = '--force needs --out (the default output folder is always new)'
            raise UsageError(msg)
        for name, value, choices in (
            ('storage', self.storage, STORAGES),
            ('compose', self.compose, COMPOSE_MODES),
            ('executor', self.executor, EXECUTORS),
            ('compression', self.compression, COMPRESSIONS),
        ):
            if value is not None and value not in choices:
                msg = f'--{name} must be one of {", ".join(choices)}, got {value!r}'
                raise UsageError(msg)
        if self.rate is not None and not (self.rate > 0.0 and math.isfinite(self.rate)):
            msg = f'--rate must be a positive factor of real time (1.0: real time), got {self.rate}'
            raise UsageError(msg)
        if self.rt and self.rate is None:
            msg = '--rt needs --rate: only a paced loop has releases to keep'
            raise UsageError(msg)
        check_nodes(self.nodes, mode, self.compose)
        check_discovery(self.peers, self.discovery)
        if self.live is not None:
            check_live_port(self.live)  # before anything starts: a busy port is one line, not a dead live view
        if self.across_hosts:
            if self.domain is None:
                msg = (
                    f'{"--nodes" if self.nodes is not None else "--peers"}: a run across hosts needs the same ROS '
                    f'domain on every host: pass --domain N (0..{MAX_DOMAIN_ID}) or set ROS_DOMAIN_ID, the same on each host'
                )
                raise UsageError(msg)
            check_peers(self.peers)
