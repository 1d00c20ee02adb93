"""Properties of the hysteresis step function over random input (hypothesis, derandomized)."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from itire.health import CLOSED, RuleSpec, hysteresis_step

values = st.lists(st.floats(min_value=0.0, max_value=20.0, allow_nan=False), min_size=1, max_size=300)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(
    values,
    st.integers(min_value=1, max_value=6),
    st.integers(min_value=1, max_value=6),
    st.floats(min_value=0.0, max_value=3.0),
)
def test_alert_lifecycle_invariants(vals, min_revs, clear_revs, min_seconds):
    spec = RuleSpec(
        "x", raise_at=10.0, clear_at=8.0, min_revolutions=min_revs, clear_revolutions=clear_revs,
        min_seconds=min_seconds,
    )  # fmt: skip
    state = CLOSED
    is_open = False
    changes = []
    for i, v in enumerate(vals):
        t = i * 0.5
        state, a = hysteresis_step(spec, state, t, v, "w1")
        if a is None:
            continue
        changes.append((i, a.state))
        if a.state == "open":
            assert not is_open  # one open alert at a time (no re-raise while open)
            is_open = True
            # raised only after min_revs consecutive values > raise, spanning min_seconds
            k = int(round(a.first_seen_s / 0.5))
            assert all(x > 10.0 for x in vals[k : i + 1]) and i + 1 - k >= min_revs
            assert t - a.first_seen_s >= min_seconds
            assert a.count == i + 1 - k and a.value == max(vals[k : i + 1])
        else:
            assert is_open  # a clear always follows a raise
            is_open = False
            assert all(x < 8.0 for x in vals[i + 1 - clear_revs : i + 1])
    assert state.open == is_open
    # every open/clear alternates
    assert [s for _, s in changes] == ["open", "cleared"] * (len(changes) // 2) + ["open"] * (
        len(changes) % 2
    )
