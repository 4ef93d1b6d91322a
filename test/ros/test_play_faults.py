"""``hev-ems play`` and ``record`` at their edges: a bag with no step to play, and SIGTERM.

SIGTERM must end them as SIGINT does (an ordered shut-down, no traceback): rclpy's own handler
used to shut the context down under the running thread ("publisher's context is invalid").
"""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from hev_ems.bag.recorder import Recorder
from hev_ems.cli import main
from hev_ems.online.closed_loop import DriveSetup, VirtualClock, drive
from hev_ems.online.simulation import PreviewParams
from hev_ems.online.supervisor import SupervisorParams
from hev_ems.powertrain.config import load_vehicle
from hev_ems.powertrain.cycles import ece15
from hev_ems.ros import faults

pytestmark = pytest.mark.ros
STEPS = 30


def record(path: Path, keep: Callable[[str], bool] = lambda topic: True) -> Path:
    """A short in-process drive, keeping the topics ``keep`` accepts."""
    setup = DriveSetup(vehicle=load_vehicle(), cycle=ece15().window(0, STEPS),
                       params=SupervisorParams(horizon_steps=STEPS),
                       preview=PreviewParams(steps=STEPS))
    with Recorder(path, setup.metadata(transport='none', timing='virtual')) as recorder:
        def tap(topic: str, plain: dict, log_time_ns: int) -> None:  # type: ignore[type-arg]
            if keep(topic):
                recorder.tap(topic, plain, log_time_ns)
        drive(setup, tap=tap, clock=VirtualClock())
    return path


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record(tmp_path_factory.mktemp('play-faults') / 'slice.mcap')


@pytest.mark.parametrize(('keep', 'missing'), [
    (lambda t: t != 'battery_state', 'no /battery_state messages'),
    (lambda t: t == '/clock', 'no /horizon/velocity, /horizon/gear, /horizon/power_request, '
                              '/battery_state messages'),
], ids=['no-battery', 'only-clock'])
@pytest.mark.parametrize('clock', ['recorded', 'none'])
def test_a_bag_without_steps_is_refused_before_publishing(
        keep: Callable[[str], bool], missing: str, clock: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    path = record(tmp_path / 'partial.mcap', keep)
    # No supervisor runs: the old code waited for one, then failed for the wrong reason.
    assert main(['play', str(path), '--rate', '0', '--clock', clock,
                 '--wait-timeout', '1']) == 2
    captured = capsys.readouterr()
    assert captured.out == ''
    assert captured.err == (f"hev-ems: error: bag '{path}' holds no recorded steps ({missing}): "
                            'the supervisor plans only with all four inputs, so there is '
                            'nothing to play\n')


def command(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, '-m', 'hev_ems.cli', *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def finish(proc: subprocess.Popen[bytes], sig: int) -> tuple[int, str, str]:
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60.0)
    return proc.returncode, out.decode(), err.decode()


def test_sigterm_stops_play_as_sigint_does(bag: Path, tmp_path: Path) -> None:
    with faults.harness() as h:
        # Waiting for a supervisor: SIGTERM is the command line's "interrupted" (exit 130).
        play = command('play', str(bag), '--wait-timeout', '120')
        faults.wait_until(lambda: 'hev_ems_bag_player' in h.get_node_names(), faults.WAIT_S,
                          'the player')
        rc, out, err = finish(play, signal.SIGTERM)
        assert (rc, out, err) == (130, '', 'hev-ems: interrupted\n')
        # Playing (2x real time, 15 s of bag): SIGTERM stops it, as SIGINT does.
        sup = faults.supervisor(tmp_path, 'sup', max_input_age_s=60.0)
        faults.wait_until(h.subscribed, faults.WAIT_S, 'the supervisor')
        play = command('play', str(bag), '--rate', '2', '--wait-timeout', str(faults.WAIT_S))
        faults.wait_until(lambda: h.answers() > 0, faults.WAIT_S, 'a first answer')
        rc, out, err = finish(play, signal.SIGTERM)
        assert rc == 0 and out.startswith('stopped; the supervisor answered ')
        assert 'Traceback' not in err and 'RCLError' not in err
        assert sup.stop(signal.SIGINT) == 0


def test_sigterm_stops_record_over_dds_and_keeps_the_older_bag(tmp_path: Path) -> None:
    older = tmp_path / 'drive.mcap'
    older.write_bytes(b'the older bag')
    with faults.harness() as h:
        rec = command('record', '--transport', 'dds', '--cycle', 'nedc', '--out', str(older),
                      '--overwrite')
        faults.wait_until(lambda: h.answers() > 0, faults.WAIT_S, 'the drive to start')
        rc, _, err = finish(rec, signal.SIGTERM)
    assert rc == 130 and err.rstrip().endswith('hev-ems: interrupted')
    assert 'Traceback' not in err
    assert older.read_bytes() == b'the older bag'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['drive.mcap', 'supervisor.log']
