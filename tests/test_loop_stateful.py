"""The control loop as a state machine (twin/testing/loop_machine.py): hypothesis injects
what happens on a rig between steps and checks the loop's promises after every one. CI
runs a small budget; ``python bench/loop_stateful.py`` a longer profile."""

from hypothesis import HealthCheck, settings

from twin.testing.loop_machine import loop_machine

TestLoopWithThePapersPlanner = loop_machine("smoke").TestCase
TestLoopWithThePapersPlanner.settings = settings(
    max_examples=4, stateful_step_count=6, deadline=None, database=None,
    suppress_health_check=list(HealthCheck))

# Drawn small scenarios (1-3 OEMs and targets, 0-12 moving obstacles, a drawn seed).
TestLoopOnDrawnScenarios = loop_machine(None, seed=None).TestCase
TestLoopOnDrawnScenarios.settings = settings(
    max_examples=4, stateful_step_count=5, deadline=None, database=None,
    suppress_health_check=list(HealthCheck))


RULES = ("run_on", "obstacle_lands_on_a_path", "a_target_is_removed", "an_oem_fails",
         "the_stage_is_commanded", "planner_queries_time_out")


def test_a_loop_that_moves_the_stage_under_the_field_is_caught_in_a_short_replay() -> None:
    import pytest
    from hypothesis.stateful import run_state_machine_as_test

    machine = loop_machine("smoke", time_limit_s=20.0)

    class FieldStaysOn(machine):  # type: ignore[misc, valid-type]
        """The loop with a broken interlock: a stage move does not switch the field off."""

        def _spy_on_devices(self) -> None:
            super()._spy_on_devices()
            interlock = self.controller.interlock
            switch_off = interlock.switch_off
            interlock.switch_off = lambda reason: None if reason == "stage move" else switch_off(reason)

    with pytest.raises((AssertionError, ExceptionGroup)) as caught:
        run_state_machine_as_test(FieldStaysOn, settings=settings(
            max_examples=10, stateful_step_count=4, deadline=None, database=None,
            suppress_health_check=list(HealthCheck)))
    errors = caught.value.exceptions if isinstance(caught.value, ExceptionGroup) else [caught.value]
    assert any("with the field on" in str(error) for error in errors)
    program = "\n".join(note for error in errors for note in getattr(error, "__notes__", []))
    steps = [line for line in program.splitlines() if any(f"state.{r}(" in line for r in RULES)]
    # shrunk to the loop's own first stage move (in a step or in the final run-out), a
    # program that a person can replay
    assert "state.assemble_the_loop(" in program and len(steps) <= 2, program
