"""benchmarks/generation_profile.py: a phase's time counts once, in the innermost phase called."""
import time


def test_nested_phases_are_exclusive(load_script):
    script = load_script("generation_profile")

    class Work:
        def outer(self):
            spin(0.05)
            self.inner()

        def inner(self):
            spin(0.1)

    def spin(seconds):
        end = time.process_time() + seconds
        while time.process_time() < end:
            pass

    clock = script.PhaseClock()
    clock.wrap(Work, "outer", "physics")
    clock.wrap(Work, "inner", "rendering")
    Work().outer()
    assert 0.09 <= clock.seconds["rendering"] <= 0.2
    assert 0.04 <= clock.seconds["physics"] <= 0.09          # its own 0.05 s, not the inner call's
    assert not clock.stack


def test_the_table_has_a_column_a_run(load_script):
    script = load_script("generation_profile")
    run = {"episodes": 2, "attempts": 3, "cpu": 10.0, "wall": 12.0, "per_episode": 5.0, "machine": "m",
           "phases": {p: (6.0 if p == "rendering" else 4.0 / (len(script.PHASES) - 1)) for p in script.PHASES}}
    text = script.table({"before": run, "after": {**run, "per_episode": 4.0}})
    assert "| phase | before | after |" in text and "| rendering | 3.00 (60%) | 3.00 (60%) |" in text
    assert "| **an episode** | **5.00** | **4.00** |" in text
