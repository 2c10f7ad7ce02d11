"""The control loop's action queue: one chunk's executed actions, one per step, refilled when empty."""

from __future__ import annotations

import numpy as np
import pytest

from geoprop_fk.exceptions import GeoPropError
from geoprop_fk.policy import ActionQueue


def test_the_queue_hands_out_a_chunk_in_order_and_asks_for_the_next_when_empty() -> None:
    queue = ActionQueue()
    assert queue.empty and len(queue) == 0
    chunk = np.arange(12, dtype=np.float32).reshape(3, 4)  # (n_action_steps, action_dim)
    queue.refill(chunk)
    assert len(queue) == 3 and not queue.empty
    popped = [queue.pop() for _ in range(3)]
    np.testing.assert_array_equal(np.stack(popped), chunk)
    assert popped[0].dtype == np.float32 and queue.empty  # the chunk's dtype is kept
    queue.refill(chunk)
    queue.clear()
    assert queue.empty


def test_the_queue_refuses_what_would_drop_or_invent_actions() -> None:
    queue = ActionQueue()
    with pytest.raises(GeoPropError, match="no action queued"):
        queue.pop()
    queue.refill(np.zeros((2, 7)))
    with pytest.raises(GeoPropError, match="2 actions of the last chunk still queued"):
        queue.refill(np.zeros((2, 7)))
    queue.clear()
    with pytest.raises(GeoPropError, match=r"\(n_action_steps >= 1, action_dim\), got \(7,\)"):
        queue.refill(np.zeros(7))
