"""Metrics over records: time to seat, paired comparisons, and reading records back strictly."""

from __future__ import annotations

import json

import pytest

from swingrl.eval.metrics import (RECORDS_FILE, EpisodeRecord, compare, load_records, paired_difference_interval,
                                  summarize)


def record(episode: int, outcome: str = "strict", steps: int = 50, method: str = "m", level: str = "L1",
           digest: str = "0123456789ab") -> EpisodeRecord:
    """A record whose outcome is "strict", "broad" (seated, not strictly) or "timeout"."""
    seated = outcome != "timeout"
    return EpisodeRecord(method, level, episode, 0, outcome == "strict", seated, None if seated else "timeout",
                         steps, 0.01 * steps, 0.001 * steps, round(0.1 * steps, 9) if seated else None, digest)


def outcomes(method: str, strict: list[bool]) -> list[EpisodeRecord]:
    return [record(i, "strict" if ok else "timeout", method=method) for i, ok in enumerate(strict)]


# ---------------------------------------------------------------------------------------------- time to seat
def test_time_to_seat_quartiles_over_strict_successes_only():
    records = [record(0, steps=10), record(1, steps=20), record(2, steps=30), record(3, steps=40),
               record(4, "broad", steps=5), record(5, "timeout", steps=300)]
    s = summarize(records)
    assert s.time_to_seat == pytest.approx(2.5)  # median of 1, 2, 3, 4 s: neither the broad 0.5 s nor the timeout
    assert s.time_to_seat_iqr == pytest.approx((1.75, 3.25))


def test_summary_counts_how_every_episode_ended():
    resting = EpisodeRecord("m", "L1", 9, 0, False, False, "resting_on_pin", 80, 0.8, 0.08, None, "0123456789ab")
    s = summarize([record(0), record(1), record(2, "broad"), record(3, "timeout"), resting])
    assert s.outcomes["strict"] == 2 and s.outcomes["broad_only"] == 1
    assert s.outcomes["timeout"] == 1 and s.outcomes["resting_on_pin"] == 1 and s.outcomes["excessive_tilt"] == 0
    assert sum(s.outcomes.values()) == s.episodes == 5


def test_time_to_seat_is_none_without_strict_successes():
    s = summarize([record(0, "broad"), record(1, "timeout")])
    assert s.time_to_seat is None and s.time_to_seat_iqr is None


def test_summary_refuses_records_of_two_level_definitions():
    with pytest.raises(ValueError, match="one method on one level definition"):
        summarize([record(0), record(1, digest="ffffffffffff")])


def test_compare_refuses_two_level_definitions():
    with pytest.raises(ValueError, match="cannot pair records of L1"):
        compare([record(0, method="a")], [record(0, method="b", digest="ffffffffffff")])


# ---------------------------------------------------------------------------------------------- paired comparison
def test_paired_interval_matches_published_value():
    """Newcombe's paired square-and-add interval; reference: the `contingencytables` R package's test of
    Newcombe_square_and_add_CI_paired_2x2 on the table [[59, 6], [16, 80]]: −0.0621 (−0.1186 to −0.0046)."""
    lo, hi = paired_difference_interval(both=59, a_only=6, b_only=16, neither=80)
    assert (lo, hi) == pytest.approx((-0.1186, -0.0046), abs=6e-5)


def test_paired_interval_is_informative_without_discordant_pairs():
    """At 100 % vs 100 % a Wald interval on the differences is the point 0; this one is not."""
    lo, hi = paired_difference_interval(both=20, a_only=0, b_only=0, neither=0)
    assert lo < 0.0 < hi and hi - lo > 0.1 and -1.0 <= lo and hi <= 1.0


def test_compare_counts_discordant_pairs_and_exact_mcnemar():
    a = outcomes("a", [True] * 8 + [False] * 2)
    b = outcomes("b", [False] * 6 + [True] * 2 + [True, False])  # only a: episodes 0-5; only b: episode 8
    c = compare(a, b)
    assert (c.level, c.method_a, c.method_b, c.episodes, c.a_only, c.b_only) == ("L1", "a", "b", 10, 6, 1)
    assert c.sr_strict_diff == pytest.approx(0.5)
    assert c.mcnemar_p == pytest.approx(2 * (1 + 7) / 2**7)  # two-sided exact binomial, 1 of 7 discordant pairs
    assert c.sr_strict_diff_ci[0] < 0.5 < c.sr_strict_diff_ci[1]
    flipped = compare(b, a)
    assert (flipped.sr_strict_diff, flipped.a_only, flipped.b_only) == (-0.5, 1, 6)
    assert flipped.mcnemar_p == pytest.approx(c.mcnemar_p)
    assert flipped.sr_strict_diff_ci == pytest.approx((-c.sr_strict_diff_ci[1], -c.sr_strict_diff_ci[0]))


def test_compare_without_discordant_pairs():
    c = compare(outcomes("a", [True, False, True]), outcomes("b", [True, False, True]))
    assert (c.sr_strict_diff, c.a_only, c.b_only, c.mcnemar_p) == (0.0, 0, 0, 1.0)


def test_compare_needs_the_same_episodes():
    with pytest.raises(ValueError, match="same, non-empty set of episodes"):
        compare(outcomes("a", [True, True]), outcomes("b", [True]))


# ---------------------------------------------------------------------------------------------- reading back
def test_records_round_trip(tmp_path):
    records = [record(0), record(1, "broad"), record(2, "timeout")]
    (tmp_path / RECORDS_FILE).write_text("".join(json.dumps(r.to_json()) + "\n" for r in records))
    assert list(load_records(tmp_path / RECORDS_FILE).values()) == records


@pytest.mark.parametrize("change, reason", [
    (lambda obj: dict(obj, colour="red"), "unknown colour"),
    (lambda obj: {k: v for k, v in obj.items() if k != "level_digest"}, "missing level_digest"),
    (lambda obj: dict(obj, steps="50"), "mistyped steps='50'"),
    (lambda obj: dict(obj, success_strict=1), "mistyped success_strict=1"),
    (lambda obj: dict(obj, time_to_seat="5.0"), "mistyped time_to_seat"),
    (lambda obj: [obj], "a JSON list, not an object"),
])
def test_a_json_line_that_is_not_a_record_is_a_corrupt_record(tmp_path, change, reason):
    good = record(0).to_json()
    path = tmp_path / RECORDS_FILE
    path.write_text(json.dumps(good) + "\n" + json.dumps(change(dict(good, episode=1))) + "\n")
    with pytest.raises(ValueError, match=rf"{RECORDS_FILE}:2: corrupt record \(not a EpisodeRecord: .*{reason}"):
        load_records(path)


def test_broken_json_is_a_corrupt_record(tmp_path):
    path = tmp_path / RECORDS_FILE
    path.write_text(json.dumps(record(0).to_json()) + "\n{\"method\": \n" + json.dumps(record(1).to_json()) + "\n")
    with pytest.raises(ValueError, match=rf"{RECORDS_FILE}:2: corrupt record"):
        load_records(path)


def test_stored_means_are_derived_not_read():
    obj = dict(record(0).to_json(), swing_angle_mean=123.0)
    assert EpisodeRecord.from_json(obj) == record(0)
