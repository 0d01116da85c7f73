"""Which node stopped a stalled loop (rrsa_msgs_py.contract.stall): the chain of missing inputs."""

from __future__ import annotations

from rrsa_msgs_py import contract as C

#: What each live node waits on when the compensator stopped in a hil run (its watchdog's view).
COMPENSATOR_STOPPED = {
    C.NODE_ROAD_PROFILE: (C.TOPIC_QC_STATE,),
    C.NODE_QUARTER_CAR: (C.TOPIC_LOAD_CELL,),
    C.NODE_BENCH_PLANT: (C.TOPIC_KOLLMORGEN_CURRENT,),
    C.NODE_POWER_MONITOR: (C.TOPIC_MEASURED,),
}


def test_every_waiting_node_of_a_hil_run_follows_its_missing_input_to_the_stopped_compensator() -> None:
    chains = {node: C.stopped_node(node, COMPENSATOR_STOPPED, 'hil') for node in COMPENSATOR_STOPPED}
    assert {s.stopped for s in chains.values()} == {C.NODE_COMPENSATOR}
    assert chains[C.NODE_BENCH_PLANT].chain == (C.NODE_BENCH_PLANT, C.NODE_COMPENSATOR)
    assert chains[C.NODE_ROAD_PROFILE].chain == (
        C.NODE_ROAD_PROFILE,
        C.NODE_QUARTER_CAR,
        C.NODE_BENCH_PLANT,
        C.NODE_COMPENSATOR,
    )
    assert chains[C.NODE_POWER_MONITOR].chain == (C.NODE_POWER_MONITOR, C.NODE_BENCH_PLANT, C.NODE_COMPENSATOR)


def test_the_watchdog_clause_names_the_stopped_node_and_each_link_of_the_chain() -> None:
    text = C.stopped_node(C.NODE_QUARTER_CAR, COMPENSATOR_STOPPED, 'hil').describe()
    assert text == (
        'the node that stopped: compensator '
        '(quarter_car waits on bench_plant, bench_plant waits on compensator, which waits on no input)'
    )


def test_a_node_that_did_not_report_waiting_is_the_one_that_stopped_even_when_it_is_not_the_first_publisher() -> None:
    # The bench plant was killed: the compensator waits on it, the quarter car too.
    waiting = {
        C.NODE_QUARTER_CAR: (C.TOPIC_ROAD, C.TOPIC_LOAD_CELL),
        C.NODE_ROAD_PROFILE: (C.TOPIC_QC_STATE,),
        C.NODE_COMPENSATOR: (C.TOPIC_MEASURED,),
    }
    s = C.stopped_node(C.NODE_COMPENSATOR, waiting, 'hil')
    assert s == C.Stall((C.NODE_COMPENSATOR, C.NODE_BENCH_PLANT), C.NODE_BENCH_PLANT)
    # The road the quarter car misses first comes from the road profile, which waits on the quarter
    # car (that chain closes on itself): the load cell's publisher is the one that stopped.
    s = C.stopped_node(C.NODE_QUARTER_CAR, waiting, 'hil')
    assert s == C.Stall((C.NODE_QUARTER_CAR, C.NODE_BENCH_PLANT), C.NODE_BENCH_PLANT)


def test_a_vehicle_run_follows_the_damper_force_to_the_rrsa_controller() -> None:
    waiting = {C.NODE_QUARTER_CAR: (C.TOPIC_DAMPER_FORCE,), C.NODE_POWER_MONITOR: (C.TOPIC_DAMPER_FORCE,)}
    assert C.stopped_node(C.NODE_POWER_MONITOR, waiting, 'vehicle').stopped == C.NODE_RRSA_CONTROLLER
    # /rrsa/current has a publisher per mode: each mode's own.
    assert C.publishers_of(C.TOPIC_RRSA_CURRENT, 'vehicle') == (C.NODE_RRSA_CONTROLLER,)
    # In hil: the simulated bench or the real one's I/O node (one of them runs, --bench chooses).
    assert C.publishers_of(C.TOPIC_RRSA_CURRENT, 'hil') == (C.NODE_BENCH_PLANT, C.NODE_BENCH_IO)


def test_a_chain_where_every_node_waits_on_the_next_names_no_stopped_node() -> None:
    waiting = {
        C.NODE_QUARTER_CAR: (C.TOPIC_ROAD,),
        C.NODE_ROAD_PROFILE: (C.TOPIC_QC_STATE,),
    }
    s = C.stopped_node(C.NODE_QUARTER_CAR, waiting, 'hil')
    assert s.stopped is None
    assert s.chain == (C.NODE_QUARTER_CAR, C.NODE_ROAD_PROFILE, C.NODE_QUARTER_CAR)
    assert s.describe().startswith('no node stopped that these wait on (quarter_car waits on road_profile, ')


def test_a_waiting_report_reads_back_as_its_topics_and_unknown_topics_have_no_publisher() -> None:
    assert C.missing_topics('/bench/load_cell step 812, /road/profile step 813') == (C.TOPIC_LOAD_CELL, C.TOPIC_ROAD)
    assert C.missing_topics('') == ()
    assert C.publishers_of('/no/such/topic', 'hil') == ()
    assert C.stopped_node(C.NODE_BENCH_PLANT, {}, 'hil') == C.Stall((C.NODE_BENCH_PLANT,), C.NODE_BENCH_PLANT)
    assert C.stopped_node(C.NODE_BENCH_PLANT, {}, 'hil').describe() == ''


def test_in_a_run_against_the_bench_the_chain_names_bench_io_not_the_simulated_bench() -> None:
    # bench_io stopped (the bench link's end): the quarter car waits on the load cell it publishes.
    waiting = {C.NODE_QUARTER_CAR: (C.TOPIC_LOAD_CELL,), C.NODE_POWER_MONITOR: (C.TOPIC_MEASURED,)}
    present = {C.NODE_ROAD_PROFILE, C.NODE_QUARTER_CAR, C.NODE_COMPENSATOR, C.NODE_POWER_MONITOR, C.NODE_BENCH_IO}
    stall = C.stopped_node(C.NODE_QUARTER_CAR, waiting, 'hil', present)
    assert stall.chain == (C.NODE_QUARTER_CAR, C.NODE_BENCH_IO) and stall.stopped == C.NODE_BENCH_IO
    # Without knowing who is there, the topic table's first publisher, as before.
    assert C.stopped_node(C.NODE_QUARTER_CAR, waiting, 'hil').stopped == C.NODE_BENCH_PLANT
