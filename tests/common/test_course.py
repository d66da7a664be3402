"""The course spec parser (common.course): every valid spec round-trips, every bad one is a
one-line CourseError naming the segment."""

from __future__ import annotations

import math
from types import SimpleNamespace as W

import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.course import (CourseError, SEGMENT_MAX_M, SEGMENT_MIN_M, format_course, parse_course, segment_at,
                           windows_stability)

KNOWN = ("A", "B", "C", "D", "wet-sand")
segments = st.lists(st.tuples(st.sampled_from(KNOWN), st.floats(SEGMENT_MIN_M, SEGMENT_MAX_M)), min_size=1,
                    max_size=12)


@given(segments)
def test_a_valid_spec_parses_into_consecutive_segments_and_round_trips(pairs):
    spec = ",".join(f"{s}:{length!r}" for s, length in pairs)
    course = parse_course(spec, KNOWN)
    assert [(c.surface, c.length_m) for c in course] == pairs
    assert course[0].start_m == 0.0
    for a, b in zip(course, course[1:]):
        assert b.start_m == a.end_m
    assert math.isclose(course[-1].end_m, sum(x for _, x in pairs))
    assert [(c.surface, c.length_m) for c in parse_course(format_course(course), KNOWN)] == [
        (s, float(f"{x:g}")) for s, x in pairs]


@given(segments, st.floats(-10, 1000))
def test_segment_at_finds_the_segment_holding_a_distance(pairs, d):
    course = parse_course(",".join(f"{s}:{x!r}" for s, x in pairs), KNOWN)
    i = segment_at(course, d)
    if d < 0:
        assert i == 0
    elif d >= course[-1].end_m:
        assert i == len(course) - 1
    else:
        assert course[i].start_m <= d < course[i].end_m or (i == 0 and d < course[0].end_m)


@pytest.mark.parametrize("spec,words", [
    ("", "empty"), ("A", "not surface:length"), ("A:3,", "not surface:length"), ("A:x", "not a number"),
    ("Z:3", "unknown surface 'Z'"), ("A:0.01", "outside"), ("A:nan", "outside"), ("A:1e9", "outside"),
    (":3", "not surface:length"), ("A B:3", "not a surface name"), ("A:-1", "outside"),
])
def test_a_bad_spec_is_one_line_naming_what_is_wrong(spec, words):
    with pytest.raises(CourseError) as e:
        parse_course(spec, KNOWN)
    assert words in str(e.value) and "\n" not in str(e.value) and e.value.exit_code == 2


@given(st.text(max_size=60))
def test_any_text_parses_or_is_a_course_error(spec):
    try:
        parse_course(spec, KNOWN)
    except CourseError as e:
        assert "\n" not in str(e)


def test_overlapping_windows_weigh_the_time_each_adds():
    # windows of 2 s decided every second: [0,2] adds 2 s, [1,3] and [2,4] one each
    windows = [W(t0_s=0.0, t1_s=2.0, stability=-0.1), W(t0_s=1.0, t1_s=3.0, stability=-0.3),
               W(t0_s=2.0, t1_s=4.0, stability=-0.5)]
    assert windows_stability(windows) == pytest.approx((2 * -0.1 + -0.3 + -0.5) / 4)
    assert windows_stability([]) == 0.0
