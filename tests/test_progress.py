"""Progress bars: count, rate, time left, and how often a line is written away from a terminal."""

import re

import pytest

from d2gslam_warp import progress
from d2gslam_warp.progress import Bar, single_step, track


class Clock:
    """A ``time.perf_counter`` that moves only when told to."""

    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch):
    fake = Clock()
    monkeypatch.setattr(progress.time, "perf_counter", fake)
    return fake


def lines_of(capsys) -> list[str]:
    return capsys.readouterr().err.splitlines()


def test_a_line_at_the_start_the_first_step_every_tenth_and_the_end(clock, capsys):
    for _ in track(range(20), 20, "work", unit="frame"):
        clock.now += 1.0
    lines = lines_of(capsys)
    counts = [re.search(r" (\d+/\d+) ", line).group(1) for line in lines]
    assert counts == ["0/20", "1/20", "2/20", "4/20", "6/20", "8/20", "10/20", "12/20", "14/20", "16/20", "18/20",
                      "20/20"]
    assert all(line.startswith("work: ") for line in lines)


def test_rate_and_time_left_follow_the_clock(clock, capsys):
    """After 5 of 10 steps of 2 s each: 2 s per step (tqdm turns rates below 1/s around), 10 s spent, 10 s
    left."""
    with Bar(10, "mapping", unit="keyframe") as bar:
        for _ in range(5):
            clock.now += 2.0
            bar.step("loss 0.5")
    last = lines_of(capsys)[-1]
    assert " 5/10 [00:10<00:10," in last
    assert "2.00s/keyframe" in last and last.endswith("loss 0.5]")


def test_a_line_at_least_every_30_seconds(clock, capsys):
    """With 100 steps, a tenth is 10 steps; steps of 31 s each still get a line each."""
    bar = Bar(100, "slow")
    for _ in range(3):
        clock.now += progress.LINE_EVERY_S + 1.0
        bar.step()
    assert len(lines_of(capsys)) == 1 + 3


def test_quick_work_writes_its_start_and_its_end(clock, capsys):
    for _ in track(range(50), 50, "quick"):
        clock.now += 0.01
    first, last = lines_of(capsys)
    assert " 0/50 " in first and " 50/50 " in last


def test_status_is_asked_after_each_step(clock, capsys):
    done = []
    for i in track(range(3), 3, "frames", status=lambda: f"{len(done)} done"):
        done.append(i)
    assert lines_of(capsys)[-1].endswith("3 done]")


def test_quiet_when_disabled(capsys):
    assert list(track(range(4), 4, "quiet", enabled=False)) == [0, 1, 2, 3]
    assert capsys.readouterr().err == ""


def test_a_single_step_says_it_started_and_how_long_it_took(clock, capsys):
    def work():
        clock.now += 5.0
        return "result"

    assert single_step(work, "adjusting") == "result"
    first, last = lines_of(capsys)
    assert " 0/1 [00:00<?" in first and " 1/1 [00:05<00:00," in last
    assert single_step(work, "quiet", enabled=False) == "result" and capsys.readouterr().err == ""
