"""Playing a bag as a ROS user would (issue 12): ``hev-ems play`` in its own process against a
supervisor process, with the bag's /clock, a generated one, none, and --loop."""

from __future__ import annotations

import re
import signal
import threading
import time
from pathlib import Path

import pytest

from hev_ems.cli.bags import BagSpec, write_bag
from hev_ems.ros import faults

pytestmark = pytest.mark.ros
STEPS = 30


@pytest.fixture(scope='module')
def short_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp('play')
    cycle = faults.write_cycle(folder / 'slice.csv', STEPS)
    path = folder / 'slice.mcap'
    write_bag(path, BagSpec(name=path.name, description='30 s of the EUDC', cycle=str(cycle)),
              quiet=True)
    return path


def answered(out: str) -> list[tuple[int, int]]:
    """(answered, steps) of each play's summary line."""
    return [(int(a), int(b)) for a, b in re.findall(r'answered (\d+) of (\d+) steps', out)]


def test_play_clock_variants_and_loop(tmp_path: Path, short_bag: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    from hev_ems.ros.play import run

    with faults.harness() as h:
        # At 20x real time steps come 50 ms apart: the step window must be shorter than that
        # (the default 50 ms suits a bus at real time), else a one-message lag on one topic
        # can pair pieces of neighbouring steps, which their lengths then refuse every time.
        # 2 s of sim time (the default input age limit) are 100 ms of wall time, which a loaded
        # machine can exceed; staleness has tests of its own. (At 40x, a 10 ms window and the
        # default age limit, one CI run lost a step of the play with the bag's /clock.)
        # The bag's own car (the paper-style one) answers the bag's steps.
        sup = faults.supervisor(tmp_path, 'sup-play', input_sync_window_s=0.02,
                                max_input_age_s=60.0,
                                vehicle_config=str(faults.bag_vehicle_file(short_bag, tmp_path)))
        faults.wait_until(h.subscribed, faults.WAIT_S, 'the supervisor')
        # Each play is a new DDS participant, which the supervisor discovers 0.2-3 s late on
        # this machine: wait as long as the other fault tests do (returns as soon as matched).
        # Only the four inputs, no clock: sim time stays 0, ages are not checked.
        run(short_bag, rate=20.0, clock='none', wait_timeout_s=faults.WAIT_S)
        # The bag's own /clock (ros2 bag play --topics /clock + the inputs).
        run(short_bag, rate=20.0, wait_timeout_s=faults.WAIT_S)
        # A clock made from the log times (ros2 bag play --clock): starts again at 0.
        run(short_bag, rate=20.0, clock='generated', wait_timeout_s=faults.WAIT_S)
        # --loop 2: the clock jumps back once more between the passes.
        run(short_bag, rate=20.0, loops=2, wait_timeout_s=faults.WAIT_S)
        out = capsys.readouterr().out
        time.sleep(0.3)
        last = h.step_values()[-1]
        total = h.answers()
        assert sup.stop(signal.SIGINT) == 0
    plays = answered(out)
    assert [steps for _, steps in plays] == [STEPS, STEPS, STEPS, 2 * STEPS]
    # Five messages a step (four inputs and the clock), each pass of the loop counted.
    assert re.findall(r'played (\d+) messages', out) == [str(5 * n) for n in (30, 30, 30, 60)]
    # Every step answered, but for at most one per clock jump (a piece of the first step of
    # the new pass that the executor took before the /clock, on a busy machine).
    assert plays[0][0] == plays[1][0] == STEPS
    assert plays[2][0] >= STEPS - 1 and plays[3][0] >= 2 * STEPS - 2
    assert total == sum(a for a, _ in plays)
    # Three jumps back (recorded -> generated, generated -> loop, between the passes), each
    # counted and logged once; the state is reset and the supervisor keeps answering.
    assert last['clock_jumps_total'] == '3'
    assert sup.log().count('clock jumped back') == 3


@pytest.mark.usefixtures('ros')
def test_waiting_for_the_last_answers_ends_when_they_stop_coming() -> None:
    from hev_ems import messages as msgs
    from hev_ems.ros.play import BagPlayer

    node = BagPlayer()
    try:
        # Nothing answers: the wait ends after the quiet time, long before its limit.
        started = time.monotonic()
        assert node.wait_for_answers(3, timeout_s=60.0, quiet_s=0.2) == 0
        assert time.monotonic() - started < 30.0

        # Answers 0.05 s apart keep it waiting until all have come (a quiet time far longer
        # than their spacing: a loaded machine may hold the answering thread back).
        def answer() -> None:
            for k in range(5):
                time.sleep(0.05)
                node._on_diagnostics(msgs.diagnostics(k, 'ok', 'step', {'input_stamp': f'{k}'}))

        worker = threading.Thread(target=answer)
        worker.start()
        assert node.wait_for_answers(5, timeout_s=60.0, quiet_s=5.0) == 5
        worker.join()
    finally:
        node.destroy_node()


@pytest.mark.usefixtures('ros')
def test_a_short_play_names_what_the_supervisor_rejected(
        capsys: pytest.CaptureFixture[str]) -> None:
    from hev_ems import messages as msgs
    from hev_ems.ros.play import BagPlayer, _say_why

    def heartbeat(stale: int) -> dict:
        return msgs.diagnostics(0.0, 'ok', 'inputs arriving', {
            'heartbeat': True, 'rejected[battery_state: stale]': stale,
            'rejected[gear: bad length]': 1})

    node = BagPlayer()
    try:
        node._on_diagnostics(heartbeat(2))
        assert node.play([], rate=0.0) == 0  # a play begins: what was rejected before is not its
        node._on_diagnostics(heartbeat(7))
        assert node.rejections() == {'battery_state: stale': 5}
    finally:
        node.destroy_node()
    _say_why({'battery_state: stale': 5})
    err = capsys.readouterr().err
    assert err.startswith('hev-ems: warning: the supervisor rejected inputs during the play: '
                          'battery_state: stale x5') and 'use_sim_time:=true' in err
    _say_why({})
    assert capsys.readouterr().err == ''
