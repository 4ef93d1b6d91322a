"""The progress bar's estimate of the time left."""

from __future__ import annotations

import io

import pytest

from hev_ems import progress


def test_time_left_counts_from_the_first_item(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = iter([0.0, 50.0, *(50.0 + k for k in range(1, 100))])  # 50 s start-up, 1 s each
    monkeypatch.setattr(progress.time, 'perf_counter', lambda: next(clock))
    out = io.StringIO()
    bar = progress.Progress(100, 'drive', stream=out)
    for _ in range(100):
        bar.update()
    lines = out.getvalue().splitlines()
    assert len(lines) == 11  # a line each 10 % (not a terminal)
    assert '1/100' in lines[0] and '? s left' in lines[0]
    # 9 items in the 9 s since the first: 90 more take 90 s (not 59 s / 10 % - 59 s = 531 s).
    assert '10/100' in lines[1] and ' 90.0 s left' in lines[1]
    assert '100/100' in lines[-1] and '  0.0 s left' in lines[-1]


def test_a_short_run_guesses_from_its_first_item(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = iter([0.0, 2.0, 4.0])
    monkeypatch.setattr(progress.time, 'perf_counter', lambda: next(clock))
    out = io.StringIO()
    bar = progress.Progress(2, 'compare', stream=out)
    bar.update()
    bar.update()
    first, last = out.getvalue().splitlines()
    assert '1/2' in first and '  2.0 s left' in first
    assert '2/2' in last and '  0.0 s left' in last


def test_long_times_read_as_minutes_hours_and_days() -> None:
    from hev_ems.progress import _span, duration

    assert [duration(s) for s in (0.42, 42.0, 210.0, 7560.0, 90000.0, 1e7)] == [
        '0.4 s', '42 s', '3.5 min', '2.1 h', '1.0 days', '116 days']
    assert _span(9.5) == '  9.5 s' and _span(4000.0) == '  1.1 h'
