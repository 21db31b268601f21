"""The history ring buffer against a plain list-of-frames reference."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.history import STATE_DIM, HistoryBuffer, pack_states


class FramesReference:
    """What a history is, written the slow way: every pushed frame kept in a dict
    `step -> {row: state [5]}`, the window read off it step by step."""

    def __init__(self, num_steps: int) -> None:
        self.num_steps = num_steps
        self.frames: dict[int, dict[int, np.ndarray]] = {}

    def push(self, step: int, rows: np.ndarray, states: np.ndarray) -> None:
        frame = self.frames.setdefault(step, {})
        for r, x in zip(rows.tolist(), states, strict=True):
            frame[r] = x.copy()

    def clear(self) -> None:
        self.frames = {}

    def window(self, step: int, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = self.num_steps
        states = np.full((h, rows.size, STATE_DIM), np.nan)
        valid = np.zeros((h, rows.size), dtype=bool)
        for k in range(h):
            frame = self.frames.get(step - (h - 1 - k), {})
            for j, r in enumerate(rows.tolist()):
                if r in frame:
                    states[k, j] = frame[r]
                    valid[k, j] = True
        return states, valid


# one operation: ("push", steps forward 0..3, rows) or ("clear",)
_rows = st.lists(st.integers(0, 40), max_size=8, unique=True)
_ops = st.lists(
    st.one_of(
        st.tuples(st.just("push"), st.integers(0, 3), _rows),
        st.tuples(st.just("clear"), st.just(0), st.just([])),
    ),
    min_size=1,
    max_size=30,
)


@settings(max_examples=150, deadline=None)
@given(num_steps=st.integers(1, 5), capacity=st.integers(0, 8), ops=_ops,
       seed=st.integers(0, 2**16))
def test_window_equals_list_of_frames(num_steps: int, capacity: int, ops: list, seed: int) -> None:
    """Wrap-around, skipped steps, agents appearing and disappearing, pushing a step twice,
    growth and clear: every window equals the reference's on the valid entries."""
    rng = np.random.default_rng(seed)
    ring = HistoryBuffer(num_steps, capacity, dt=0.1)
    ref = FramesReference(num_steps)
    step = 0
    query_rows = np.arange(41)
    for kind, forward, rows_list in ops:
        if kind == "clear":
            ring.clear()
            ref.clear()
            continue
        step += forward  # forward == 0 pushes the same step again
        rows = np.asarray(rows_list, dtype=np.int64)
        states = rng.normal(size=(rows.size, STATE_DIM))
        ring.reserve(int(rows.max()) + 1 if rows.size else 0)
        ring.push(step, rows, states)
        ref.push(step, rows, states)
        for at in (step, step + int(rng.integers(0, 3))):  # now, and after skipped steps
            seen = query_rows[: ring.capacity]
            got, got_valid = ring.window(at, seen)
            want, want_valid = ref.window(at, seen)
            np.testing.assert_array_equal(got_valid, want_valid)
            np.testing.assert_array_equal(got[got_valid], want[want_valid])


@settings(max_examples=60, deadline=None)
@given(num_steps=st.integers(1, 4), n=st.integers(0, 5), seed=st.integers(0, 2**16))
def test_history_fills_invalid_steps_with_the_current_state(num_steps: int, n: int,
                                                            seed: int) -> None:
    rng = np.random.default_rng(seed)
    ring = HistoryBuffer(num_steps, n, dt=0.25)
    for step in range(num_steps + 2):
        keep = np.flatnonzero(rng.random(n) < 0.6)
        ring.push(step, keep, rng.normal(size=(keep.size, STATE_DIM)))
    rows = np.arange(n)
    pos, vel, head = rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), rng.normal(size=n)
    h = ring.history(num_steps + 1, rows, pos, vel, head)
    past, valid = ring.window(num_steps + 1, rows)
    assert h.position.shape == (n, num_steps, 2) and h.heading.shape == (n, num_steps)
    assert h.dt == 0.25
    np.testing.assert_array_equal(h.valid, valid.T)
    np.testing.assert_array_equal(h.position, np.where(valid.T[..., None],
                                                       past[..., 0:2].transpose(1, 0, 2),
                                                       pos[:, None]))
    np.testing.assert_array_equal(h.velocity, np.where(valid.T[..., None],
                                                       past[..., 2:4].transpose(1, 0, 2),
                                                       vel[:, None]))
    np.testing.assert_array_equal(h.heading, np.where(valid.T, past[..., 4].T, head[:, None]))
    h.validate(n)


def test_a_hand_written_wrap_around() -> None:
    """H = 3: steps 0..4 of one agent, agent 1 only at step 3; at step 4 the window is steps
    2, 3, 4 (0 and 1 were overwritten), at step 6 only step 4 is left."""
    ring = HistoryBuffer(3, 2, dt=1.0)
    for step in range(5):
        rows = np.array([0, 1]) if step == 3 else np.array([0])
        ring.push(step, rows, np.full((rows.size, STATE_DIM), float(step)))
    states, valid = ring.window(4, np.array([0, 1]))
    np.testing.assert_array_equal(valid, [[True, False], [True, True], [True, False]])
    np.testing.assert_array_equal(states[:, 0, 0], [2.0, 3.0, 4.0])
    assert states[1, 1, 0] == 3.0
    _, valid = ring.window(6, np.array([0, 1]))
    np.testing.assert_array_equal(valid[:, 0], [True, False, False])  # steps 4, 5, 6
    assert ring.open_step(5) == 2  # step 5 recorded empty: it overwrites step 2's slot
    states, valid = ring.window(5, np.array([0, 1]))
    np.testing.assert_array_equal(valid[:, 0], [True, True, False])  # steps 3, 4, 5
    np.testing.assert_array_equal(states[:2, 0, 0], [3.0, 4.0])
    ring.clear()
    assert not ring.window(4, np.array([0, 1]))[1].any()


def test_reserve_keeps_states_and_pack_states_orders_fields() -> None:
    ring = HistoryBuffer(2, 1, dt=0.1)
    x = pack_states(np.array([[1.0, 2.0]]), np.array([[3.0, 4.0]]), np.array([5.0]))
    np.testing.assert_array_equal(x, [[1.0, 2.0, 3.0, 4.0, 5.0]])
    ring.push(0, np.array([0]), x)
    ring.reserve(5)
    assert ring.capacity >= 5
    states, valid = ring.window(0, np.arange(5))
    np.testing.assert_array_equal(valid[-1], [True, False, False, False, False])
    np.testing.assert_array_equal(states[-1, 0], x[0])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_steps": 0, "capacity": 1, "dt": 0.1}, "num_steps must be an integer >= 1, got 0"),
        ({"num_steps": 2.5, "capacity": 1, "dt": 0.1}, "num_steps must be an integer"),
        ({"num_steps": 2, "capacity": -1, "dt": 0.1}, "capacity must be an integer >= 0"),
        ({"num_steps": 2, "capacity": 1, "dt": 0.0}, "dt must be a finite number > 0 s, got 0.0"),
        ({"num_steps": 2, "capacity": 1, "dt": float("nan")}, "dt must be a finite number"),
    ],
    ids=["zero-steps", "fractional-steps", "negative-capacity", "zero-dt", "nan-dt"],
)
def test_bad_arguments_name_the_parameter(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        HistoryBuffer(**kwargs)


@settings(max_examples=150, deadline=None)
@given(num_steps=st.integers(1, 5), capacity=st.integers(0, 8), ops=_ops,
       seed=st.integers(0, 2**16))
def test_compiled_history_equals_the_numpy_path(num_steps: int, capacity: int, ops: list,
                                                seed: int) -> None:
    """`history(..., backend="numba")` against the numpy path, bit for bit and stride for
    stride, through wrap-around, skipped steps, pushes of one step twice, growth, clear,
    steps before 0, rows in any order and repeated; rows outside the ring raise alike."""
    rng = np.random.default_rng(seed)
    ring = HistoryBuffer(num_steps, capacity, dt=0.1)
    step = 0
    for kind, forward, rows_list in ops:
        if kind == "clear":
            ring.clear()
            continue
        step += forward
        rows = np.asarray(rows_list, dtype=np.int64)
        ring.reserve(int(rows.max()) + 1 if rows.size else 0)
        ring.push(step, rows, rng.normal(size=(rows.size, STATE_DIM)))
        for at in (step, step + int(rng.integers(0, 3)), -int(rng.integers(1, 4))):
            seen = rng.permutation(ring.capacity)[: int(rng.integers(0, ring.capacity + 1))]
            seen = np.concatenate([seen, seen[:1]])  # a repeated row
            n = seen.size
            pos, vel, head = rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), rng.normal(size=n)
            want = ring.history(at, seen, pos, vel, head, backend="numpy")
            got = ring.history(at, seen, pos, vel, head, backend="numba")
            for field in ("position", "velocity", "heading", "valid"):
                a, b = getattr(got, field), getattr(want, field)
                assert a.dtype == b.dtype and a.shape == b.shape
                assert a.size == 0 or a.strides == b.strides  # (no strides of nothing)
                assert a.tobytes() == b.tobytes(), field
            assert got.dt == want.dt
    outside = np.array([ring.capacity + 1])
    one = (np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1))
    for backend in ("numpy", "numba"):
        with pytest.raises(IndexError):
            ring.history(step, outside, *one, backend=backend)
    with pytest.raises(ValueError, match="backend"):
        ring.history(step, outside, *one, backend="cuda")
