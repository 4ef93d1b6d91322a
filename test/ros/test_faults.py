"""Faults over loopback DDS, every node in its own process (issue 12).

Each test runs one scenario of :mod:`hev_ems.ros.faults` (bounded: every wait has a timeout)
and checks its properties; bench/faults.py reports the same scenarios' numbers.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from hev_ems.ros import faults

pytestmark = pytest.mark.ros


def test_supervisor_sigkill_and_restart(tmp_path: Path) -> None:
    r = faults.supervisor_restart(tmp_path)
    assert r['bus_exit'] == 1  # documented: the drive completed with missed steps
    assert r['restarted_supervisor_exit'] == 0
    assert r['steps'] == 90
    assert r['outage_missed_steps'] >= 5 and r['missed_steps_total'] >= r['outage_missed_steps']
    assert r['outage']['answered_step'] > r['outage']['first_missed_step']
    # Once the restarted supervisor gets a complete input set it answers within 5 steps (the
    # middleware's own discovery time before that is measured in bench/faults.py).
    assert 0 <= r['steps_from_discovery_to_answer'] <= 5
    assert r['default_steps'] > 0  # the bus's own default covered the outage
    assert r['unmet_energy_j'] < 1.0


def test_bus_restart_resets_the_supervisor(tmp_path: Path) -> None:
    r = faults.bus_restart(tmp_path)
    assert r['bus_exit'] == 0 and r['supervisor_exit'] == 0
    assert r['first_stamp_after_s'] < r['last_stamp_before_s']
    assert r['resets_total'] >= 1 and 'back from' in r['last_reset']
    assert r['answers_after'] >= r['steps'] and r['missed_steps'] == 0
    assert r['fallbacks_after'] == 0
    assert r['unmet_energy_j'] < 1.0


def test_message_loss_skips_incomplete_steps(tmp_path: Path) -> None:
    r = faults.message_loss(tmp_path)
    dropped = set(r['steps_with_a_dropped_input'])
    assert 2 <= len(dropped) <= 30  # 10 % of 4 inputs over 40 steps, seeded
    answered = r['answered_steps']
    assert len(answered) == len(set(answered))  # each step answered at most once
    assert not set(answered) & dropped  # nothing planned from a step with a lost input
    assert set(answered) == set(r['complete_steps'])  # and every complete step planned
    assert 0 < r['incomplete_steps_total'] <= len(dropped)
    assert r['missed_steps'] >= len(dropped) and r['unmet_energy_j'] < 1.0


def test_burst_of_input_sets(tmp_path: Path) -> None:
    r = faults.burst(tmp_path)
    assert r['supervisor_exit'] == 0
    assert r['answered'] > 0 and r['inconsistent_answers'] == 0
    # The newest complete set wins: answers come in order and end with one of the last sets
    # (the very last one unless its four messages were sent too far apart on this busy box).
    assert r['answers_in_order'] and r['last_answer_set'] == r['newest_answered_set']
    assert r['newest_answered_set'] >= 990
    assert r['memory_growth_kb'] < 50_000  # bounded queues: no growth with the backlog


def test_parameter_change_before_every_step_heartbeat_sigterm(tmp_path: Path) -> None:
    r = faults.parameters_every_step(tmp_path)
    assert r['steps'] == 40 and r['supervisor_exit'] == 0 and r['clean_log']  # SIGTERM
    assert r['answers_with_another_horizon'] == 0
    assert r['bad_values_refused'] == r['bad_values_sent'] == 4
    assert 'target_frac = 0.95 is outside' in r['refusal_reason']
    assert r['unmet_energy_j'] < 1.0
    # The heartbeat: STALE (3) before any input, at its rate; STALE again once inputs stop.
    assert r['heartbeat_levels_without_inputs'] == ['3']
    assert r['heartbeat_rate_hz'] > 2.0
    after = r['heartbeat_after_inputs_stopped']
    assert after['_level'] == '3' and float(after['newest_input_age_s']) > 0.5
    assert after['steps_total'] == '40'


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_bus_exits_0_on_a_signal(tmp_path: Path, sig: int) -> None:
    """The bus waiting for a supervisor is stopped by a signal: exit 0, nothing printed."""
    name = f'bus_signal_{int(sig)}'
    with faults.harness() as h:
        sim, _ = faults.bus(tmp_path, name, __node=name)
        faults.wait_until(lambda: name in h.get_node_names(), faults.WAIT_S, 'the bus')
        rc = sim.stop(sig)
    log = sim.log()
    assert rc == 0, log
    assert 'Traceback' not in log and 'terminate called' not in log
