"""results.json's stage entries encoded while planning (StageEncoder): the same bytes as encoding
the whole document at the end, and nothing stale or swallowed."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from kamambare.errors import InputError
from kamambare.output.results import StageEncoder, build_results, write_results


def _plain(stages, scenario, tmp_path) -> bytes:
    return write_results(tmp_path / "plain.json", build_results(stages, scenario)).read_bytes()


def test_encoded_while_planning_is_byte_for_byte_the_plain_document(synthetic_stages, synthetic_scenario, tmp_path):
    enc = StageEncoder(synthetic_scenario)
    for k, s in enumerate(synthetic_stages):
        enc.add(k, s)
    res = build_results(synthetic_stages, synthetic_scenario, encoder=enc)
    assert all(enc.text(d) is not None for d in res["stages"])  # (the spliced path, not the fallback)
    got = write_results(tmp_path / "enc.json", res, enc).read_bytes()
    assert got == _plain(synthetic_stages, synthetic_scenario, tmp_path)
    assert json.loads(got)["stages"][1]["name"] == synthetic_stages[1].name


def test_an_entry_of_a_changed_or_replaced_stage_is_built_again(synthetic_stages, synthetic_scenario, tmp_path):
    enc = StageEncoder(synthetic_scenario)
    for k, s in enumerate(synthetic_stages):
        enc.add(k, s)
    # the first stage planned again (a new result, as after the planner's continuity check),
    # the second changed in place after its entry was made
    again = replace(synthetic_stages[0], t_proc_s=synthetic_stages[0].t_proc_s + 1.0)
    second = synthetic_stages[1]
    old_t = second.t_proc_s
    second.t_proc_s = old_t + 2.0
    try:
        stages = [again, second]
        res = build_results(stages, synthetic_scenario, encoder=enc)
        assert [d["t_proc_s"] for d in res["stages"]] == [again.t_proc_s, second.t_proc_s]
        got = json.loads(write_results(tmp_path / "enc.json", res, enc).read_bytes())
        assert [d["t_proc_s"] for d in got["stages"]] == [again.t_proc_s, second.t_proc_s]
        assert got == json.loads(_plain(stages, synthetic_scenario, tmp_path))
    finally:
        second.t_proc_s = old_t


def test_a_stage_that_cannot_be_written_still_raises_at_the_end(synthetic_stages, synthetic_scenario):
    bad = replace(synthetic_stages[0], q=np.full_like(synthetic_stages[0].q, np.nan))
    enc = StageEncoder(synthetic_scenario)
    enc.add(0, bad)  # (swallowed here: the planner's loop is not the place to fail)
    with pytest.raises(InputError, match="non-finite"):
        build_results([bad, synthetic_stages[1]], synthetic_scenario, encoder=enc)


@pytest.mark.parametrize("change", ["converged", "note", "grid record"])
def test_an_entry_is_not_used_for_a_stage_changed_in_place_after_it(synthetic_stages, synthetic_scenario,
                                                                    tmp_path, change):
    """A planned stage marked not converged, given a note or a grid record after its entry was
    made (its t_proc_s unchanged) is built again: the file says what the stage says now."""
    stages = [replace(s) for s in synthetic_stages]  # (copies: the fixture's stages stay as they are)
    enc = StageEncoder(synthetic_scenario)
    for k, s in enumerate(stages):
        enc.add(k, s)
    st = stages[1]
    if change == "converged":
        st.converged = not st.converged
    elif change == "note":
        st.notes = [*st.notes, "grid: not converged in the grid"]
    else:
        st.grid_error_estimate = {"N": st.N, "relative_change": 0.5, "within_tolerance": False}
    got = json.loads(write_results(tmp_path / "enc.json", build_results(stages, synthetic_scenario, encoder=enc),
                                   enc).read_bytes())
    assert got == json.loads(_plain(stages, synthetic_scenario, tmp_path))
    assert got["stages"][1]["converged"] == st.converged
