"""The tick order, declared once in auv_plant_sim.sim.tick, is what every engine follows."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from auv_plant_sim.sim.tick import TICK_ORDER, control_due, plant_due, sonar_due

SIM = Path(__file__).resolve().parents[1] / 'src/auv_plant_sim/auv_plant_sim/sim'


@pytest.mark.pure
def test_due_ticks_of_a_hand_worked_run():
    # 10 plant ticks (k = 0 .. 10), sonar every 5, control every 2
    steps = 10
    assert [k for k in range(steps + 1) if sonar_due(k, steps, 5)] == [0, 5]
    assert [k for k in range(steps + 1) if control_due(k, steps, 2)] == [2, 4, 6, 8]
    assert [k for k in range(steps + 1) if plant_due(k, steps)] == list(range(10))
    assert TICK_ORDER == ('events', 'sonar', 'control', 'record', 'plant')


@pytest.mark.pure
@pytest.mark.parametrize('engine', ['numpy_loop.py', 'compiled.py'])
def test_every_engine_calls_the_declared_rules_and_writes_none_of_its_own(engine):
    tree = ast.parse((SIM / engine).read_text())
    called = {n.func.id for n in ast.walk(tree)
              if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
    assert {'sonar_due', 'control_due', 'plant_due'} <= called, engine
    # no engine re-types a due rule: no `k % ..._div == 0` comparison of its own
    own = [ast.unparse(n) for n in ast.walk(tree) if isinstance(n, ast.Compare)
           and isinstance(n.left, ast.BinOp) and isinstance(n.left.op, ast.Mod)
           and 'div' in ast.unparse(n.left.right)]
    assert not own, own
