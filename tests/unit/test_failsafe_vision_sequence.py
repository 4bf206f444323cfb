"""Vision loss with FH_VIS_LOSS_ACT = 1 (hold, then land) against the dead-reckoning timeout: the
hold ends at the position loss with a level descent and no later "land" (PX4 skips its failsafe
hold when it cannot hold position); a reaction that changes nothing says what the vehicle does.
Driven by synthetic estimates (failsafe.py, commander.py)."""

import numpy as np

from autopilot_sim.firmware.commander import CMD_NAV_LAND, Mode
from autopilot_sim.firmware.failsafe import Action
from tests.unit.test_commander import World
from tests.unit.test_failsafe import DT, Run, actions


def test_position_timeout_during_the_hold_descends_and_drops_the_later_landing():
    # GIVEN a 2 s vision-loss hold; WHEN the dead-reckoned position times out 0.6 s into it
    r = Run(FH_VIS_LOSS_ACT=1, FH_VIS_HOLD_T=2.0)
    r.step(0.5)
    ev = r.step(DT, vision=False)
    assert actions(ev, "vision_lost") == [Action.HOLD]
    r.step(0.6, vision=False)
    ev = r.step(DT, vision=False, pos_ok=False)
    # THEN it descends level at once, and the hold's "land" never comes (it is descending already)
    assert actions(ev, "position_lost") == [Action.DESCEND]
    assert [e.reason for e in ev if e.reason] == ["Position estimate lost: descending level"]
    later = r.step(4.0, vision=False, pos_ok=False)
    assert actions(later, "vision_lost") == []
    assert not [e.reason for e in later if "Vision" in e.reason]


def test_a_full_hold_lands_and_says_so():
    # GIVEN a position that outlives the hold (EKF2_NOAID_TOUT > vision timeout + FH_VIS_HOLD_T)
    r = Run(FH_VIS_LOSS_ACT=1, FH_VIS_HOLD_T=1.0)
    t0 = r.t
    r.step(DT, vision=False)
    ev = r.step(1.05, vision=False)
    land = [e for e in ev if e.action == Action.LAND]
    assert len(land) == 1 and land[0].reason == "Vision still lost after the hold: landing"
    assert abs(r.t - t0 - 1.06) < 0.02


def test_vision_loss_with_no_position_left_starts_no_hold_timer():
    # EKF2_NOAID_TOUT shorter than the vision timeout: the position is gone before vision is declared lost
    r = Run(FH_VIS_LOSS_ACT=1, FH_VIS_HOLD_T=1.0)
    r.step(DT, pos_ok=False)
    r.step(DT, pos_ok=False, vision=False)
    assert actions(r.step(3.0, pos_ok=False, vision=False), "vision_lost") == []


def test_commander_messages_say_what_happens():
    # GIVEN the position timed out first (descending level); WHEN vision is then declared lost
    w = World(FH_VIS_LOSS_ACT=1, FH_VIS_HOLD_T=1.0)
    w.takeoff()
    w.pos_valid = w.v_xy_valid = False
    w.step(DT)
    assert w.c.mode == Mode.DESCEND
    w.vision = False
    w.step(DT)
    # THEN the message is not "holding" (nothing holds without a position) but what it does
    assert w.c.mode == Mode.DESCEND
    assert w.events()[-1] == "Vision lost: already descending level"
    w.step(3.0)
    assert not [t for t in w.events() if t.startswith("Vision still lost")]


def test_hold_end_while_the_operator_lands_keeps_landing():
    w = World(FH_VIS_LOSS_ACT=1, FH_VIS_HOLD_T=1.0)
    w.takeoff()
    w.step(0.5)
    w.vision = False
    w.step(DT)
    assert w.c.mode == Mode.HOLD and w.events()[-1] == "Vision lost: holding"
    assert w.cmd(CMD_NAV_LAND).result == 0  # Land is allowed while vision is lost
    assert w.c.mode == Mode.LAND
    w.step(1.1)
    texts = w.events()
    # the hold's end finds it landing: it says so and the landing goes on (no second mode change)
    assert texts[-1] == "Vision still lost after the hold: landing" and w.c.mode == Mode.LAND
    assert texts.count("Mode: Land") == 1
    assert np.isfinite(w.pos).all()
