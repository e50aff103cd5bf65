"""Reading ``handover eval`` result files: loading the three formats, the Wilson interval,
failure grouping, phase durations, comparing two runs, and the HTML report.

All episodes here are made-up test data, not the output of a real run.
"""

from __future__ import annotations

import copy
import json
import re

import pytest

from sim_server.results import (
    FORMAT,
    Results,
    compare,
    failure_group,
    format_comparison,
    load_results,
    phase_durations,
    wilson_interval,
    write_html,
)


def episode(seed: int, *, success: bool = True, sim_time_s: float = 90.0,
            failure: str | None = None, trace_file: str | None = None,
            wall_time_s: float = 60.0) -> dict:
    """A made-up episode (test data), in the shape ``handover eval`` writes."""
    return {
        "seed": seed, "success": success, "sim_time_s": sim_time_s, "wall_time_s": wall_time_s,
        "failure": failure,
        "milestones": {"grasped_by_youbot1": 30.0, "view_sent": 50.0,
                       "grasped_by_youbot2": 70.0 if success else None,
                       "grasped_sent": 71.0 if success else None,
                       "left_sent": 72.0 if success else None,
                       "placed": sim_time_s - 1.0 if success else None},
        "words": [["view", 50.0], ["grasped", 71.0], ["left", 72.0]] if success else [],
        "final_distance_m": 0.004 if success else None,
        "final_tilt_deg": 0.8 if success else None,
        "phases": {"youbot1": [["init", 0.0], ["align_wall", 0.5], ["search_object", 10.0]],
                   "youbot2": [["init", 0.0], ["wait_view", 2.0]]},
        "trace_file": trace_file,
    }


def provenance(**changes) -> dict:
    """Made-up provenance (test data); ``changes`` replace top-level keys."""
    p = {"git_revision": "abc123", "git_dirty": False, "created": "2026-12-16T23:59:00Z",
         "command": "handover eval --seeds 1-4", "machine": {"cores": 2, "python": "3.11.7"},
         "packages": {"numpy": "2.4.6"}, "link": {"loss": 0.0, "delay_s": 0.0},
         "services": {"servo": {"gain_x": 0.5}}, "max_sim_time_s": 300.0, "jobs": 1}
    p.update(changes)
    return p


def write(tmp_path, name: str, data) -> str:
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return str(path)


def run_of(*episodes: dict, prov: dict | None = None) -> Results:
    return Results(provenance=provenance() if prov is None else prov, episodes=list(episodes))


# -- loading ------------------------------------------------------------------------------------
def test_load_current_format(tmp_path):
    path = write(tmp_path, "new.json", {"format": FORMAT, "provenance": provenance(),
                                        "episodes": [episode(1), episode(2, success=False)]})
    r = load_results(path)
    assert r.provenance["git_revision"] == "abc123"
    assert [e["seed"] for e in r.episodes] == [1, 2]
    assert r.episodes[1]["success"] is False


def test_load_old_bare_list_has_no_provenance(tmp_path):
    r = load_results(write(tmp_path, "old.json", [episode(3), episode(4)]))
    assert r.provenance == {}
    assert [e["seed"] for e in r.episodes] == [3, 4]


def test_load_bench_file_needs_a_label(tmp_path):
    path = write(tmp_path, "bench.json", {"clean link": [episode(1)],
                                          "loss 0.3, delay 0.2 s": [episode(1), episode(2)]})
    with pytest.raises(ValueError, match="clean link.*loss 0.3, delay 0.2 s.*pick one"):
        load_results(path)
    r = load_results(path, label="loss 0.3, delay 0.2 s")
    assert [e["seed"] for e in r.episodes] == [1, 2]
    with pytest.raises(ValueError, match="no run labelled 'noisy'"):
        load_results(path, label="noisy")


def test_load_errors(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        load_results(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_results(bad)
    with pytest.raises(ValueError, match="unknown format 'youbot-handover-eval/9'"):
        load_results(write(tmp_path, "v9.json", {"format": "youbot-handover-eval/9",
                                                 "episodes": []}))
    with pytest.raises(ValueError, match="unknown format"):
        load_results(write(tmp_path, "other.json", {"hello": 1}))
    with pytest.raises(ValueError, match="episode 1 has no 'seed'"):
        load_results(write(tmp_path, "noseed.json", [episode(1), {"success": True}]))
    with pytest.raises(ValueError, match="has no labels"):
        load_results(write(tmp_path, "list.json", [episode(1)]), label="clean link")


# -- statistics ---------------------------------------------------------------------------------
def test_wilson_interval_known_values():
    lo, hi = wilson_interval(8, 20)
    assert lo == pytest.approx(0.2188, abs=1e-3)
    assert hi == pytest.approx(0.6134, abs=1e-3)
    lo, hi = wilson_interval(20, 20)
    assert hi == pytest.approx(1.0)
    assert lo == pytest.approx(0.8389, abs=1e-3)
    assert wilson_interval(0, 10)[0] == pytest.approx(0.0)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(5, 4)


@pytest.mark.parametrize(("failure", "group"), [
    ("youbot2 take: timeout after 15 s (kept clear of where it stands)",
     ("youbot2 take", "timeout after N s (kept clear of where it stands)")),
    ("youbot1 search_partner: lost the target: not seen for 2.3 s (timeout after 20 s)",
     ("youbot1 search_partner", "lost the target: not seen for N s (timeout after N s)")),
    ("timeout: 300 s of sim time, waiting for view_sent (youbot1 in search_partner, youbot2 in "
     "wait_view)", ("timeout", "waiting for view_sent")),
    ("object dropped at 55.20 s (touching floor; last gripped by youbot1/finger at 55.10 s)",
     ("object", "dropped")),
    ("object touched youbot2/base_link, wall at 41.00 s (youbot1 in carry)",
     ("object", "touched youbot2/base_link, wall")),
    ("object fell over after the set-down at 90.00 s: lying on the floor since 90.50 s, axis 88 "
     "deg from vertical (youbot2 in release)", ("object", "fell over after the set-down")),
    ("placed at 98.30 s but tilted 20.5 deg from vertical (limit 10 deg)",
     ("placed", "tilted N deg from vertical (limit N deg)")),
    ("view_sent: 'view' sent while youbot1 was not holding the cylinder (centre 0.045 m up, "
     "touching floor)", ("view_sent", "'view' sent while youbot1 was not holding the cylinder")),
    ("'view' said by youbot2 to youbot1 at 12.00 s (it goes youbot1 -> youbot2)",
     ("view_sent", "said by youbot2 to youbot1")),
    ("words out of order: grasped -> view (expected view -> grasped -> left), 'view' at 3.50 s",
     ("other", "words out of order: grasped -> view (expected view -> grasped -> left), "
               "'view' at N s")),
])
def test_failure_group(failure, group):
    assert failure_group(failure) == group


def test_failure_group_merges_different_numbers():
    a = failure_group("youbot2 take: timeout after 15 s")
    b = failure_group("youbot2 take: timeout after 20.5 s")
    assert a == b
    assert a != failure_group("youbot2 approach: timeout after 15 s")


def test_phase_durations():
    e = episode(1, sim_time_s=30.0)
    e["phases"]["youbot2"] = [["init", 0.0], ["wait_view", 2.0], ["init", 5.0]]
    d = phase_durations(e)
    assert d["youbot1"] == pytest.approx({"init": 0.5, "align_wall": 9.5, "search_object": 20.0})
    assert d["youbot2"] == pytest.approx({"init": 2.0 + 25.0, "wait_view": 3.0})
    assert phase_durations({"seed": 1, "sim_time_s": 5.0}) == {}


# -- comparing ----------------------------------------------------------------------------------
def test_compare_identical_ignores_wall_time_and_trace():
    a = run_of(episode(1), episode(2, success=False, failure="object dropped at 5.00 s"))
    b_eps = copy.deepcopy(a.episodes)
    b_eps[0]["wall_time_s"] = 99.0
    b_eps[1]["trace_file"] = "traces/seed-2.jsonl"
    c = compare(a, run_of(*b_eps))
    text = format_comparison(c)
    assert c.identical
    assert text.splitlines()[-1] == "the episodes are identical"
    assert "identical episodes: 2 of 2" in text
    assert "provenance: the same" in text


def test_compare_success_to_failure():
    a = run_of(episode(1), episode(2))
    b = run_of(episode(1), episode(2, success=False, sim_time_s=55.2,
                                   failure="object dropped at 55.20 s (touching floor)"))
    c = compare(a, b)
    text = format_comparison(c)
    assert not c.identical
    assert c.seeds[1].change == "success -> FAILURE"
    line = next(ln for ln in text.splitlines() if ln.strip().startswith("2 "))
    assert "success -> FAILURE" in line
    assert "B failed: object dropped at 55.20 s" in text
    assert "successes: A 2/2, B 1/2" in text
    assert text.splitlines()[-1] == "1 of 2 episodes differ"
    assert compare(b, a).seeds[1].change == "failure -> success"


def test_compare_faster_and_same():
    a = run_of(episode(1, sim_time_s=90.0), episode(2, sim_time_s=80.0))
    faster = episode(1, sim_time_s=86.8)
    faster["milestones"] = a.episodes[0]["milestones"]  # only the sim time differs
    same = episode(2, sim_time_s=80.0)
    same["final_tilt_deg"] = 1.5  # not identical, but the same outcome and time
    c = compare(a, run_of(faster, same))
    assert [s.change for s in c.seeds] == ["faster by 3.2 s", "same"]
    assert compare(run_of(faster), run_of(a.episodes[0])).seeds[0].change == "slower by 3.2 s"
    text = format_comparison(c)
    assert "median sim time of successes: A 85.0 s, B 83.4 s" in text
    assert text.splitlines()[-1] == "2 of 2 episodes differ"


def test_compare_seeds_only_in_one_file():
    c = compare(run_of(episode(1), episode(2)), run_of(episode(2), episode(3)))
    assert [(s.seed, s.change) for s in c.seeds] == [
        (1, "only in A"), (2, "identical"), (3, "only in B")]
    text = format_comparison(c)
    assert not c.identical
    assert re.search(r"^\s*1 .*only in A$", text, re.M)
    assert re.search(r"^\s*3 .*only in B$", text, re.M)
    assert text.splitlines()[-1] == "2 of 3 episodes differ"


def test_compare_provenance_differences():
    a = run_of(episode(1))
    b = run_of(episode(1), prov=provenance(git_revision="def456",
                                           services={"servo": {"gain_x": 0.6}}, extra=1))
    text = format_comparison(compare(a, b))
    assert "provenance.services.servo.gain_x: 0.5 -> 0.6" in text
    assert "provenance.git_revision: abc123 -> def456" in text
    assert "provenance.extra: (absent) -> 1" in text
    assert "provenance.jobs" not in text  # equal values are not listed
    assert text.splitlines()[-1] == "the episodes are identical"


def test_compare_provenance_lines_are_capped():
    many = provenance(**{f"k{i:02d}": i for i in range(30)})
    text = format_comparison(compare(run_of(episode(1)), run_of(episode(1), prov=many)))
    listed = [ln for ln in text.splitlines() if ln.startswith("  provenance.")]
    assert len(listed) == 19
    assert "... and 11 more" in text


def test_compare_old_file_without_provenance():
    text = format_comparison(compare(run_of(episode(1), prov={}), run_of(episode(1))))
    assert "provenance: not recorded in A" in text


# -- the HTML report ----------------------------------------------------------------------------
def test_write_html(tmp_path):
    eps = [episode(1, sim_time_s=90.0), episode(2, sim_time_s=100.0),
           episode(3, success=False, sim_time_s=55.2, trace_file="traces/seed-3.jsonl",
                   failure="object dropped at 55.20 s (touching floor)"),
           episode(4, success=False, sim_time_s=60.0,
                   failure="youbot2 take: timeout after 15 s <script>alert(1)</script>")]
    path = write_html(run_of(*eps), tmp_path / "report", title="made-up run")
    assert path == tmp_path / "report" / "index.html"
    page = path.read_text()
    assert page.startswith("<!DOCTYPE html>")
    assert "2/4 succeeded (50%)" in page
    assert len(re.findall(r'<g class="seed-bars" data-seed="\d+">', page)) == 4
    assert "fell over" not in page
    assert "dropped" in page and "youbot2 take" in page  # the failure groups
    assert 'href="traces/seed-3.jsonl"' in page
    assert page.count("<a href=") == 1  # no link for the failure without a trace
    assert "<script>" not in page
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert "search_object" in page  # the phase legend
    assert "gain_x" in page  # the provenance table
    assert "median 95.0 s, worst 100.0 s" in page


def test_write_html_with_no_successes_and_no_episodes(tmp_path):
    page = write_html(run_of(episode(1, success=False, failure="timeout: 300 s of sim time, "
                                                                "waiting for view_sent (x)")),
                      tmp_path / "a").read_text()
    assert "0/1 succeeded (0%)" in page
    assert "no successes" in page
    assert "waiting for view_sent" in page
    empty = write_html(Results(provenance={}, episodes=[]), tmp_path / "b").read_text()
    assert "0/0 succeeded" in empty
    assert "no episodes" in empty
    assert empty.rstrip().endswith("</html>")
