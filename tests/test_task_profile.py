"""task.episode.PhaseClock (where an episode's time goes, by the robot's phase) and the pile
benchmark's table of it, on hand-made ticks."""

import types

from benchmarks.pile import profile_table
from kiip_drake.task import episode


def status(mode, scanning=False):
    return types.SimpleNamespace(mode=mode, scanning=scanning)


def test_each_interval_is_charged_to_the_phase_at_its_start(monkeypatch):
    walls = iter([0.0, 1.0, 4.0, 4.5, 10.0])
    monkeypatch.setattr(episode.time, "perf_counter", lambda: next(walls))
    clock = episode.PhaseClock()
    clock.tick(status("look"), 0.0)
    clock.tick(status("approach"), 0.5)              # look: 1 s wall, 0.5 s robot
    clock.tick(status("approach", scanning=True), 2.5)   # approach: 3 s wall, 2 s robot
    clock.tick(status("carry"), 4.5)                 # a scan: 0.5 s wall, 2 s robot
    clock.tick(status("carry"), 5.0)                 # carry: 5.5 s wall, 0.5 s robot
    assert clock.profile() == {
        "phase.approach.robot_s": 2.0, "phase.approach.wall_s": 3.0,
        "phase.carry.robot_s": 0.5, "phase.carry.wall_s": 5.5,
        "phase.look.robot_s": 0.5, "phase.look.wall_s": 1.0,
        "phase.scan.robot_s": 2.0, "phase.scan.wall_s": 0.5}
    assert episode.PhaseClock().profile() == {}      # no ticks, no phases


def test_the_benchmark_table_has_a_row_per_measure_and_a_column_per_seed():
    rows = [dict(seed=0, doc=dict(profile={"task_s": 10.0, "phase.scan.wall_s": 5.0,
                                           "phase.scan.robot_s": 2.5})),
            dict(seed=7, doc=dict(profile={"task_s": 12.0}))]
    lines = []
    profile_table(rows, lines.append)
    assert "seed 0" in lines[1] and "seed 7" in lines[1]
    assert lines[2].split() == ["task_s", "10.0", "12.0"]
    assert lines[3].split() == ["phase", "scan", "5.0", "/", "2.5", "(2.00x)", "0.0", "/",
                                "0.0", "(-)"]
