"""The claims report says what was measured where a claim fails (issue #20.3): its notes
explain only the failures that occurred (at three sections PD+FL does chatter most, and
study 4's analysis finds no operating point), and on an arm of several sections a failing
claim quotes every controller's largest stable communication step."""

import csv

import pytest

from cosim.analysis.stability import analyse
from cosim.runtime.outputs import write_json
from cosim.studies.paper import METRIC_COLUMNS, RUNS_FILE
from cosim.studies.report import NOTE_CHATTER, NOTE_SIGMA, _study4_notes, claims

HOLDS = {"ideal best": True, "sigma < adaptive": True, "sigma < passivity": True,
         "PD+FL chatters most": True}


def test_no_note_where_pdfl_chatters_most_and_the_analysis_gave_no_limit():
    assert _study4_notes(HOLDS, None) == []


def test_the_chattering_note_only_where_pdfl_does_not_chatter_most():
    assert _study4_notes(dict(HOLDS, **{"PD+FL chatters most": False}), None) == [NOTE_CHATTER]
    assert _study4_notes(dict(HOLDS, **{"sigma < adaptive": False}), None) == []


def test_the_limit_cycle_note_only_where_1_ms_is_beyond_the_stable_step():
    assert _study4_notes(HOLDS, 0.38e-3) == [NOTE_SIGMA]
    assert _study4_notes(HOLDS, 1.2e-3) == []
    assert _study4_notes(HOLDS, 0.0) == []  # the continuous loop unstable: no sampling limit
    assert _study4_notes(dict(HOLDS, **{"PD+FL chatters most": False}), 0.38e-3) == [
        NOTE_CHATTER, NOTE_SIGMA]


def _study2_folder(folder, sections: int, steady_mm: dict[str, float]):
    """A study folder holding only study 2's metrics (the claim reads no run CSV)."""
    write_json(folder / RUNS_FILE, {"sections": sections})
    with open(folder / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(METRIC_COLUMNS)
        for c, mm in steady_mm.items():
            w.writerow([2, c, 0.05, mm * 1e-3, 500.0, 0.0, 1.0, 1.0])
    return folder


@pytest.mark.slow  # three linearisations of the two-section loop
def test_a_claim_that_fails_on_several_sections_quotes_each_controllers_stable_step(tmp_path):
    worst_first = {"pdfl": 1.0, "passivity": 2.0, "adaptive": 3.0}  # the paper's order reversed
    (_, verdict, _, evidence, _), = claims(_study2_folder(tmp_path, 2, worst_first))
    assert verdict == "**does not hold**"
    quoted = [e for e in evidence if e.startswith("linear sampled-data analysis")]
    assert [e.split("--controller ")[1].split(" ")[0] for e in quoted] == list(worst_first)
    limit = analyse(2, "adaptive", sections=2).max_stable_step()
    assert f"largest stable communication step {1e3 * limit:.2f} ms" in quoted[2]


def test_a_claim_that_holds_or_a_one_section_arm_quotes_no_extra_analysis(tmp_path):
    paper_order = {"pdfl": 3.0, "passivity": 2.0, "adaptive": 1.0}
    (_, verdict, _, evidence, _), = claims(_study2_folder(_mkdir(tmp_path / "a"), 2, paper_order))
    assert verdict == "**holds**" and not any("sampled-data" in e for e in evidence)
    worst_first = dict(zip(paper_order, (1.0, 2.0, 3.0)))
    (_, verdict, _, evidence, _), = claims(_study2_folder(_mkdir(tmp_path / "b"), 1, worst_first))
    assert verdict == "**does not hold**" and not any("sampled-data" in e for e in evidence)


def _mkdir(path):
    path.mkdir()
    return path
